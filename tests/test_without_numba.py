"""The runtime path without numba (an optional speed-up): every module imports and a
short NNWarp run steps, in a fresh interpreter where ``import numba`` fails."""

from __future__ import annotations

import subprocess
import sys

SCRIPT = """
import sys
sys.modules["numba"] = None  # import numba raises ImportError
import importlib, pkgutil
import numpy as np
import nnwarp
for info in pkgutil.walk_packages(nnwarp.__path__, "nnwarp."):
    importlib.import_module(info.name)
from nnwarp import compiled
assert compiled.numba is None
from nnwarp.mesh.generate import box_beam
from nnwarp.mesh.anchors import anchors_where
from nnwarp.nn.nets import load_shipped_net
from nnwarp.sim.nnwarp import NNWarpSimulator
from nnwarp.sim.run import run_simulation
mesh = box_beam(size=(6.0, 1.0, 1.0), resolution=(12, 2, 2))
anchors = anchors_where(mesh, "x > 2.9")
net = load_shipped_net("neo-hookean")
sim = NNWarpSimulator(mesh, anchors, net, young=300.0, refine=2)
from nnwarp.fem.loads import Gravity
f = Gravity().nodal_forces(mesh.X, mesh.node_volumes)  # bends the soft beam far
result = run_simulation(sim, f, frames=3)
assert sim.last_refine is not None and sim.last_refine.iterations > 0
print("ok")
"""


def test_every_module_imports_and_a_refined_run_steps_without_numba():
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert "ok" in out.stdout

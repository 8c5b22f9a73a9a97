"""Linear elasticity of the box beam under gravity, written as a VTU series.

One pre-factorized linear simulator (the engine under NNWarp) steps the beam anchored
at its x = +3 end; every frame goes to ``<out>/linear_beam_00000.vtu`` ... with a PVD
index that ParaView opens as an animation.

Run: ``python examples/01_linear_beam.py`` (``--quick`` for a small, fast version).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from nnwarp.fem.loads import Gravity
from nnwarp.mesh.anchors import anchors_where
from nnwarp.mesh.generate import box_beam
from nnwarp.sim.integrators import ImplicitEuler
from nnwarp.sim.linear import LinearSimulator
from nnwarp.sim.recording import FrameWriter


def main(quick: bool = False, out: str | Path = "out/examples/01_linear_beam") -> float:
    """Simulate and write the frames; return the tip's final vertical displacement."""
    resolution = (12, 2, 2) if quick else (24, 4, 4)
    frames = 10 if quick else 100
    mesh = box_beam(size=(6.0, 1.0, 1.0), resolution=resolution, name="beam")
    anchors = anchors_where(mesh, "x > 2.9")
    sim = LinearSimulator(
        mesh, anchors, young=5e3, poisson=0.3, integrator=ImplicitEuler(0.01), rayleigh=(4, 0.01)
    )
    forces = Gravity().nodal_forces(mesh.X, sim.body.node_volume)
    writer = FrameWriter(mesh, Path(out), name="linear_beam")
    state = sim.init_state()
    for _ in range(frames):
        state = sim.step(state, forces)
        writer.write(state.time, state.u)
    tip = int(np.argmin(mesh.X[:, 0]))
    print(f"wrote {writer.pvd_path}: {frames} frames, tip u_y = {state.u[tip, 1]:.4f}")
    return float(state.u[tip, 1])


if __name__ == "__main__":
    main(quick="--quick" in sys.argv)

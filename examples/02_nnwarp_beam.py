"""NNWarp with the shipped Neo-Hookean net against full nonlinear FEM on the beam.

NNWarp (one linear solve plus one tiny MLP call per step), plain linear elasticity and
full Neo-Hookean FEM (Newton per step) hang the beam under gravity side by side; the
relative L2 error of NNWarp and of linear elasticity against full FEM is printed.

Run: ``python examples/02_nnwarp_beam.py`` (``--quick`` for a small, fast version).
"""

from __future__ import annotations

import sys

import numpy as np

from nnwarp.evaluate.metrics import relative_l2
from nnwarp.fem.loads import Gravity
from nnwarp.fem.materials import NeoHookean
from nnwarp.mesh.anchors import anchors_where
from nnwarp.mesh.generate import box_beam
from nnwarp.nn.nets import load_shipped_net
from nnwarp.sim.full import FullSimulator
from nnwarp.sim.integrators import ImplicitEuler
from nnwarp.sim.linear import LinearSimulator
from nnwarp.sim.nnwarp import NNWarpSimulator


def main(quick: bool = False) -> dict[str, float]:
    """Run the three simulators; return the mean relative errors against full FEM."""
    resolution = (12, 2, 2) if quick else (24, 4, 4)
    frames = 15 if quick else 100
    mesh = box_beam(size=(6.0, 1.0, 1.0), resolution=resolution, name="beam")
    anchors = anchors_where(mesh, "x > 2.9")
    young, poisson = 5e3, 0.3
    common = dict(integrator=ImplicitEuler(0.01), rayleigh=(4.0, 0.01))
    nnwarp = NNWarpSimulator(
        mesh, anchors, load_shipped_net("neo-hookean"), young=young, poisson=poisson, **common
    )
    linear = LinearSimulator(mesh, anchors, young, poisson, **common)
    full = FullSimulator(
        mesh, anchors, NeoHookean.from_young_poisson(young, poisson), 1.0, **common
    )
    forces = Gravity().nodal_forces(mesh.X, linear.body.node_volume)
    sims = {"nnwarp": nnwarp, "linear": linear, "full": full}
    states = {k: s.init_state() for k, s in sims.items()}
    errors: dict[str, list[float]] = {"nnwarp": [], "linear": []}
    for _ in range(frames):
        states = {k: sims[k].step(states[k], forces) for k in sims}
        for k in errors:
            errors[k].append(relative_l2(states[k].u, states["full"].u))
    result = {k: float(np.mean(v)) for k, v in errors.items()}
    print(
        f"mean relative L2 error against full FEM over {frames} frames:"
        f" NNWarp {100 * result['nnwarp']:.2f}%, linear {100 * result['linear']:.2f}%"
    )
    return result


if __name__ == "__main__":
    main(quick="--quick" in sys.argv)

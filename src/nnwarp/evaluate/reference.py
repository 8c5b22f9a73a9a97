"""The material of the accuracy studies' ground truth.

The studies of `nnwarp.evaluate` (held-out accuracy, trajectories, extrapolation,
isomorphism) compare NNWarp with full FEM at the set-up the shipped nets were trained
at: E = `TRAINING_YOUNG`, density 1, and the Poisson's ratio of each case.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nnwarp.data.poses import TRAINING_YOUNG
from nnwarp.fem.loads import ForceField
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.nn.mlp import MLP
from nnwarp.sim.registry import build
from nnwarp.sim.setup import DAMPING, DENSITY, DT, INTEGRATOR, MATERIAL, Body, Setup, Stepping
from nnwarp.sim.simulator import BuildOptions, Simulator

__all__ = ["UNDAMPED", "ReferenceMaterial", "build_exact"]

UNDAMPED = (0.0, 0.0)
"""The studies' default Rayleigh coefficients: no damping."""


@dataclass(frozen=True)
class ReferenceMaterial:
    """Nonlinear material of the ground truth and the linear model's constants.

    Parameters
    ----------
    name : nonlinear material ("neo-hookean", "stvk", "corotational").
    young : Young's modulus (Pa); default the training set-up's.
    density : mass density (kg/m^3).
    """

    name: str = MATERIAL
    young: float = TRAINING_YOUNG
    density: float = DENSITY

    def setup(
        self,
        mesh: TetMesh,
        anchors: np.ndarray,
        poisson: float,
        load: ForceField | None = None,
        integrator: str = INTEGRATOR,
        dt: float = DT,
        rayleigh: tuple[float, float] = UNDAMPED,
        damping: str = DAMPING,
    ) -> Setup:
        """The study's set-up of one case: this material at Poisson's ratio ``poisson``,
        under ``load`` (its direction also sets NNWarp's static features), damped with
        the stiffness ``damping`` ("rest" or "tangent", `nnwarp.sim.setup.Stepping`)."""
        body = Body(mesh, anchors, self.name, self.young, poisson, self.density)
        loads = () if load is None else (load,)
        return Setup(body, Stepping(integrator, dt, rayleigh, damping), loads)


def build_exact(
    name: str, setup: Setup, net: MLP | None = None, dynamics_fix: str = "none"
) -> Simulator:
    """A method of `nnwarp.sim.registry` for a study: NNWarp's net evaluated in float64,
    its linear dynamics corrected by ``dynamics_fix`` (`nnwarp.sim.dynamics_fix`)."""
    options = BuildOptions(net=net, net_dtype="float64", dynamics_fix=dynamics_fix)
    return build(name, setup, options)

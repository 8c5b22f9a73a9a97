"""The material of the accuracy studies' ground truth.

The studies of `nnwarp.evaluate` (held-out accuracy, trajectories, extrapolation,
isomorphism) compare NNWarp with full FEM at the set-up the shipped nets were trained
at: E = `TRAINING_YOUNG`, density 1, and the Poisson's ratio of each case.

Damping of the reference (`nnwarp.sim.setup.REFERENCE_DAMPING`, "tangent"). Full FEM's
Rayleigh damping alpha M + beta K is taken with the tangent stiffness K(u) of the step,
not the rest stiffness K0. Rayleigh damping with K0 is not rotation invariant: a finite
rigid rotation moves the nodes with a velocity that K0 sees as strain rate (K0 annihilates
only the infinitesimal rigid motions about the rest shape), so a body that turns far, such
as a beam swinging under gravity, is damped as if it were stretched and settles in about
one swing. Measured on the `nnwarp isomorphism` T, Y and box over 3 s: NNWarp, with any
of the energy fixes or none, is 35-44% off the rest-damped full FEM, and 4.4-9.2% off the
tangent-damped one by default (docs/results.md, Dynamics). The tangent damping does not
resist a rigid turn at any pose, as the body's internal friction would not. VegaFEM, the
toolkit of NNWarp's authors (the formats of ``nnwarp/meshes/nnwarp-authors``), damps its
implicit Newmark integrator with the tangent stiffness of the step as well. So the
accuracy studies (`nnwarp compare`, `nnwarp evaluate`, `nnwarp isomorphism`, the
trajectory suite of `nnwarp.evaluate.dynamics`) damp their reference with it by default;
"rest" remains an option. The simulators' own default (`nnwarp.sim.setup.DAMPING`,
``nnwarp simulate``, scenes, the timing benchmarks) stays "rest": it is one tangent
assembly a step cheaper in full and co-rotational FEM, and the linear-based methods damp
with K0 in either case.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nnwarp.data.poses import TRAINING_YOUNG
from nnwarp.fem.loads import ForceField
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.nn.mlp import MLP
from nnwarp.sim.dynamics_fix import AUTO
from nnwarp.sim.registry import build
from nnwarp.sim.setup import (
    DENSITY,
    DT,
    INTEGRATOR,
    MATERIAL,
    REFERENCE_DAMPING,
    Body,
    Setup,
    Stepping,
)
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
        damping: str = REFERENCE_DAMPING,
    ) -> Setup:
        """The study's set-up of one case: this material at Poisson's ratio ``poisson``,
        under ``load`` (its direction also sets NNWarp's static features), damped with
        the stiffness ``damping`` ("rest" or "tangent", `nnwarp.sim.setup.Stepping`)."""
        body = Body(mesh, anchors, self.name, self.young, poisson, self.density)
        loads = () if load is None else (load,)
        return Setup(body, Stepping(integrator, dt, rayleigh, damping), loads)


def build_exact(
    name: str, setup: Setup, net: MLP | None = None, dynamics_fix: str = AUTO
) -> Simulator:
    """A method of `nnwarp.sim.registry` for a study: NNWarp's net evaluated in float64,
    its linear dynamics corrected by ``dynamics_fix`` (`nnwarp.sim.dynamics_fix`; default
    "auto", NNWarp's default fix)."""
    options = BuildOptions(net=net, net_dtype="float64", dynamics_fix=dynamics_fix)
    return build(name, setup, options)

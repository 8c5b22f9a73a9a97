"""The material of the accuracy studies' ground truth.

The studies of `nnwarp.evaluate` (held-out accuracy, trajectories, extrapolation,
isomorphism) compare NNWarp with full FEM at the set-up the shipped nets were trained
at: E = `TRAINING_YOUNG`, density 1, and the Poisson's ratio of each case.
"""

from __future__ import annotations

from dataclasses import dataclass

from nnwarp.data.poses import TRAINING_YOUNG
from nnwarp.sim.setup import DENSITY, MATERIAL

__all__ = ["ReferenceMaterial"]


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

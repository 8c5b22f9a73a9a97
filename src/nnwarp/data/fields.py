"""Sampling the external force fields that training poses are generated under.

Directional fields follow the paper (Sec. 3): e = [sin b cos a, cos b, sin b sin a] with
a, b uniform in [0, pi/2]. Circular fields are tangent to circles about an axis through
the anchors' centroid, the axis direction drawn the same way (an axis along the beam
twists it; an axis across it swirls it). Each field also draws its Poisson's ratio.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from nnwarp.errors import ParameterError
from nnwarp.sim.forces import CircularField, DirectionalField


@dataclass(frozen=True)
class FieldSpec:
    """One sampled force field (unit magnitude) and the material's Poisson ratio.

    Parameters
    ----------
    kind : "directional" or "circular".
    direction : (3,) unit force direction (directional) or axis direction (circular).
    center : (3,) a point on the circular field's axis (unused for directional).
    poisson : Poisson's ratio of this field's poses.
    """

    kind: str
    direction: tuple[float, float, float]
    center: tuple[float, float, float]
    poisson: float

    def field(self, magnitude: float) -> DirectionalField | CircularField:
        """The force field at a given magnitude (force per unit volume)."""
        if self.kind == "directional":
            return DirectionalField(self.direction, magnitude)
        if self.kind == "circular":
            return CircularField(self.center, self.direction, magnitude)
        raise ParameterError(f"unknown force-field kind {self.kind!r}")

    def as_dict(self) -> dict:
        return asdict(self)


def angles_to_direction(alpha: float, beta: float) -> tuple[float, float, float]:
    """e = [sin b cos a, cos b, sin b sin a] (paper, Sec. 3)."""
    return (
        float(np.sin(beta) * np.cos(alpha)),
        float(np.cos(beta)),
        float(np.sin(beta) * np.sin(alpha)),
    )


def sample_fields(
    n: int,
    rng: np.random.Generator,
    anchor_centroid: np.ndarray,
    poisson_range: tuple[float, float] = (0.2, 0.45),
    circular_fraction: float = 0.2,
) -> list[FieldSpec]:
    """Draw n force fields.

    Parameters
    ----------
    n : number of fields.
    rng : random generator (the only source of randomness, so a seed fixes the set).
    anchor_centroid : (3,) centre used for circular fields' axes.
    poisson_range : (lo, hi) of the uniformly drawn Poisson ratio, inside (-1, 0.5).
    circular_fraction : expected fraction of circular fields.
    """
    lo, hi = poisson_range
    if not (-1.0 < lo <= hi < 0.5):
        raise ParameterError(f"Poisson range must lie inside (-1, 0.5), got {poisson_range}")
    if not 0.0 <= circular_fraction <= 1.0:
        raise ParameterError(f"circular fraction must be in [0, 1], got {circular_fraction}")
    center = tuple(float(c) for c in np.asarray(anchor_centroid).reshape(3))
    specs = []
    for _ in range(n):
        circular = rng.random() < circular_fraction
        alpha, beta = rng.uniform(0.0, np.pi / 2, size=2)
        nu = float(rng.uniform(lo, hi))
        kind = "circular" if circular else "directional"
        specs.append(FieldSpec(kind, angles_to_direction(alpha, beta), center, nu))
    return specs

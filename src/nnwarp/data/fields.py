"""Sampling the external force fields that training poses are generated under.

Directional fields follow the paper (Sec. 3): e = [sin b cos a, cos b, sin b sin a] with
a, b uniform in [0, pi/2] (``directions="octant"``, the default), or uniform over the
whole sphere (``directions="sphere"``): the octant never pulls a body away from an
anchor at +x, nor pushes along -y, so a body anchored otherwise than the training beam
meets loads its net never saw. Circular fields are tangent to circles about an axis through
the anchors' centroid, the axis direction drawn the same way (an axis along the beam
twists it; an axis across it swirls it). Each field also draws its Poisson's ratio.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from nnwarp.errors import ParameterError
from nnwarp.fem.loads import CircularField, DirectionalField

DIRECTIONS = ("octant", "sphere")
"""Where sampled force directions (and circular fields' axes) lie."""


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
    directions: str = "octant",
) -> list[FieldSpec]:
    """Draw n force fields.

    Parameters
    ----------
    n : number of fields.
    rng : random generator (the only source of randomness, so a seed fixes the set).
    anchor_centroid : (3,) centre used for circular fields' axes.
    poisson_range : (lo, hi) of the uniformly drawn Poisson ratio, inside (-1, 0.5).
    circular_fraction : expected fraction of circular fields.
    directions : "octant" (the paper's) or "sphere" (uniform over all directions).
    """
    lo, hi = poisson_range
    if not (-1.0 < lo <= hi < 0.5):
        raise ParameterError(f"Poisson range must lie inside (-1, 0.5), got {poisson_range}")
    if not 0.0 <= circular_fraction <= 1.0:
        raise ParameterError(f"circular fraction must be in [0, 1], got {circular_fraction}")
    if directions not in DIRECTIONS:
        raise ParameterError(
            f"directions must be one of {', '.join(DIRECTIONS)}, got {directions!r}"
        )
    center = tuple(float(c) for c in np.asarray(anchor_centroid).reshape(3))
    specs = []
    for _ in range(n):
        circular = rng.random() < circular_fraction
        if directions == "octant":
            alpha, beta = rng.uniform(0.0, np.pi / 2, size=2)
            direction = angles_to_direction(alpha, beta)
        else:  # uniform on the sphere: a normalized Gaussian vector
            d = rng.standard_normal(3)
            direction = tuple(float(c) for c in d / np.linalg.norm(d))
        nu = float(rng.uniform(lo, hi))
        kind = "circular" if circular else "directional"
        specs.append(FieldSpec(kind, direction, center, nu))
    return specs

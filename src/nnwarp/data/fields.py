"""Sampling the external force fields that training poses are generated under.

Directional fields follow the paper (Sec. 3): e = [sin b cos a, cos b, sin b sin a] with
a, b uniform in [0, pi/2] (``directions="octant"``, the default), or uniform over the
whole sphere (``directions="sphere"``): the octant never pulls a body away from an
anchor at +x, nor pushes along -y, so a body anchored otherwise than the training beam
meets loads its net never saw. ``directions="tension"`` draws them within `TENSION_CONE`
of the direction away from the anchors (`away_from_anchors`), the tilt's tangent
log-uniform down to `TENSION_MIN_TILT`: a body pulled along its axis, or a little off it,
stretches and rotates little for its displacement, poses that the sphere's directions
barely reach (docs/results.md, "Generalization"). Circular fields are tangent to circles
about an axis through the anchors' centroid, the axis direction drawn the same way (an
axis along the beam twists it; an axis across it swirls it). Each field also draws its
Poisson's ratio.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from nnwarp.errors import ParameterError
from nnwarp.fem.loads import CircularField, DirectionalField

DIRECTIONS = ("octant", "sphere", "tension")
"""Where sampled force directions (and circular fields' axes) lie."""

TENSION_CONE = np.pi / 6
"""Half-angle (rad) of the cone about the direction away from the anchors that
``directions="tension"`` draws from: along the axis, and obliquely."""

TENSION_MIN_TILT = 1e-3
"""Smallest tangent of a tension field's tilt off the direction away from the anchors.
The tangent is drawn log-uniform down to it: a slender body is far softer in bending than
in stretching (a 6 x 1 x 1 beam about 100 times), so a tilt of a few degrees already
bends it more than it stretches it, and only nearly axial pulls give the stretched poses
that rotate little for their displacement."""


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


def away_from_anchors(X: np.ndarray, anchors: np.ndarray) -> np.ndarray:
    """(3,) unit direction from the anchors' centroid to the free nodes' centroid.

    Parameters
    ----------
    X : (n,3) rest positions.
    anchors : (k,) anchored node indices.

    Raises ParameterError where the two centroids (nearly) coincide, as on a body held at
    a band around its middle: no single direction pulls it away from its anchors.
    """
    X = np.asarray(X, dtype=np.float64)
    free = np.ones(len(X), dtype=bool)
    free[np.asarray(anchors)] = False
    if not free.any() or len(anchors) == 0:
        raise ParameterError("tension directions need both anchored and free nodes")
    d = X[free].mean(axis=0) - X[anchors].mean(axis=0)
    size = np.linalg.norm(X.max(axis=0) - X.min(axis=0))
    norm = np.linalg.norm(d)
    if not norm > 1e-3 * size:
        raise ParameterError(
            "the anchors' centroid is the free nodes' centroid (a body held in its middle):"
            " no direction pulls it away from its anchors; use --directions sphere"
        )
    return d / norm


def _tilted(axis: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """`axis` (unit) tilted by an angle whose tangent is log-uniform in
    [`TENSION_MIN_TILT`, tan `TENSION_CONE`], towards a uniformly drawn side."""
    lo, hi = np.log(TENSION_MIN_TILT), np.log(np.tan(TENSION_CONE))
    tilt = np.arctan(np.exp(rng.uniform(lo, hi)))
    phi = rng.uniform(0.0, 2 * np.pi)
    helper = np.eye(3)[np.argmin(np.abs(axis))]
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    d = np.cos(tilt) * axis + np.sin(tilt) * (np.cos(phi) * e1 + np.sin(phi) * e2)
    return d / np.linalg.norm(d)


def check_poisson_range(poisson_range: tuple[float, float]) -> tuple[float, float]:
    """Check the range Poisson's ratio is drawn from: lo <= hi, both inside (-1, 0.5).

    Parameters
    ----------
    poisson_range : (lo, hi), as ``--poisson-min`` and ``--poisson-max``.

    Returns
    -------
    (lo, hi) as floats.

    Raises
    ------
    ParameterError
        If the minimum is above the maximum, or either lies outside (-1, 0.5) (or is
        not a number); the message says which.
    """
    try:
        lo, hi = (float(v) for v in poisson_range)
    except (TypeError, ValueError):
        raise ParameterError(
            f"Poisson range must be two numbers (min, max), got {poisson_range!r}"
        ) from None
    if lo > hi:
        raise ParameterError(
            f"Poisson range: the minimum {lo:g} is above the maximum {hi:g}"
            " (--poisson-min must not exceed --poisson-max)"
        )
    for what, v in (("minimum", lo), ("maximum", hi)):
        if not -1.0 < v < 0.5:
            raise ParameterError(
                f"Poisson range: the {what} {v:g} is outside (-1, 0.5), the ratios of a"
                " stable isotropic material"
            )
    return lo, hi


def check_circular_fraction(fraction: float) -> float:
    """Check the expected fraction of circular force fields lies in [0, 1].

    Raises
    ------
    ParameterError
        If it does not (or is not a number).
    """
    if not 0.0 <= fraction <= 1.0:
        raise ParameterError(
            f"circular fraction (--circular-fraction) must be in [0, 1], got {fraction}"
        )
    return float(fraction)


def sample_fields(
    n: int,
    rng: np.random.Generator,
    anchor_centroid: np.ndarray,
    poisson_range: tuple[float, float] = (0.2, 0.45),
    circular_fraction: float = 0.2,
    directions: str = "octant",
    away: np.ndarray | None = None,
) -> list[FieldSpec]:
    """Draw n force fields.

    Parameters
    ----------
    n : number of fields.
    rng : random generator (the only source of randomness, so a seed fixes the set).
    anchor_centroid : (3,) centre used for circular fields' axes.
    poisson_range : (lo, hi) of the uniformly drawn Poisson ratio, inside (-1, 0.5).
    circular_fraction : expected fraction of circular fields.
    directions : "octant" (the paper's), "sphere" (uniform over all directions) or
        "tension" (within `TENSION_CONE` of `away`, nearly axial more often).
    away : (3,) unit direction away from the anchors (`away_from_anchors`); needed by
        "tension" only.
    """
    lo, hi = check_poisson_range(poisson_range)
    check_circular_fraction(circular_fraction)
    if directions not in DIRECTIONS:
        raise ParameterError(
            f"directions must be one of {', '.join(DIRECTIONS)}, got {directions!r}"
        )
    if directions == "tension":
        if away is None:
            raise ParameterError("tension directions need the direction away from the anchors")
        away = np.asarray(away, dtype=np.float64).reshape(3)
        away = away / np.linalg.norm(away)
    center = tuple(float(c) for c in np.asarray(anchor_centroid).reshape(3))
    specs = []
    for _ in range(n):
        circular = rng.random() < circular_fraction
        if directions == "octant":
            alpha, beta = rng.uniform(0.0, np.pi / 2, size=2)
            direction = angles_to_direction(alpha, beta)
        elif directions == "sphere":  # a normalized Gaussian vector
            d = rng.standard_normal(3)
            direction = tuple(float(c) for c in d / np.linalg.norm(d))
        else:
            direction = tuple(float(c) for c in _tilted(away, rng))
        nu = float(rng.uniform(lo, hi))
        kind = "circular" if circular else "directional"
        specs.append(FieldSpec(kind, direction, center, nu))
    return specs

"""The 7 per-node network inputs and the rotation alignment (paper Sec. 5 and 3.3).

Kinematic features (per step). Each node's linear displacement ``a_i`` and curl ``w_i``
are expressed in an aligned frame ``Q_i`` (a proper rotation): first the minimal
rotation taking ``a_i`` onto +y, then a rotation about y taking the component of ``w_i``
perpendicular to y onto -x. In that frame ``Q a = (0, |a|, 0)`` and
``Q w = (-|w_perp|, w . a/|a|, 0)``, so only three numbers remain: ``|a|``, ``|w|`` and the
angle between a and w. The network's output is produced in the aligned frame and brought
back with ``Q^T`` (`from_aligned`).

Static features (per mesh, anchors, force field and material), all in [0, 1] except the
digression under a circular field:

- geodesic: Dijkstra distance over edges (weighted by length) to the nearest anchor on the
  model scaled into the unit sphere, divided by its maximum;
- potential: directional field, the rest position projected on the force direction,
  min/max-remapped; circular field, the distance to the axis divided by its maximum;
- digression: ``arccos(e . (X_i - X_a) / |X_i - X_a|) / pi`` with ``X_a`` the nearest anchor,
  ``-1`` for every node under a circular field;
- Poisson's ratio.

`MeshFeatureCache` holds the field-independent part (geodesic, nearest anchors), so one
mesh serves many sampled fields.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from nnwarp.errors import MeshError, ParameterError
from nnwarp.fem.assembly import indices
from nnwarp.fem.loads import CircularField, DirectionalField, Gravity
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.nn.rotation import rotate_nodal

FEATURE_NAMES: tuple[str, ...] = (
    "disp_norm",
    "curl_norm",
    "disp_curl_angle",
    "geodesic",
    "potential",
    "digression",
    "poisson",
)
"""Column names of `node_features`, in order."""

N_FEATURES = len(FEATURE_NAMES)

# Digression of a node sitting on its nearest anchor (direction undefined): the value of
# a direction perpendicular to the force, the middle of the range.
ANCHOR_DIGRESSION = 0.5

# Vectors shorter than this are treated as zero by the alignment and the angle feature.
ZERO_TOL = 1e-12

StaticField = DirectionalField | CircularField | Gravity


@dataclass(frozen=True)
class StaticFeatures:
    """Per-node features that do not change during a simulation.

    Attributes
    ----------
    geodesic : (n,) normalized geodesic distance to the anchors, in [0, 1].
    potential : (n,) potential in the force field, in [0, 1].
    digression : (n,) normalized angle to the force direction, in [0, 1]; -1 under a
        circular field.
    poisson : (n,) Poisson's ratio (constant).
    """

    geodesic: np.ndarray
    potential: np.ndarray
    digression: np.ndarray
    poisson: np.ndarray

    @property
    def n_nodes(self) -> int:
        return len(self.geodesic)

    @cached_property
    def array(self) -> np.ndarray:
        """(n,4) columns [geodesic, potential, digression, poisson], built once."""
        out = np.column_stack([self.geodesic, self.potential, self.digression, self.poisson])
        out.setflags(write=False)
        return out

    def as_array(self) -> np.ndarray:
        """(n,4) columns [geodesic, potential, digression, poisson] (a copy)."""
        return self.array.copy()


def _check_anchors(anchors: np.ndarray, n: int, name: str) -> np.ndarray:
    anchors = np.asarray(anchors)
    if anchors.dtype == bool:
        if anchors.shape != (n,):
            raise ParameterError(f"{name}: boolean anchor mask must have shape ({n},)")
        anchors = np.flatnonzero(anchors)
    # (floats were truncated; "anchor indices must lie in [0, n - 1]" named no anchor)
    anchors = np.unique(indices(anchors, n, f"{name}: anchor node"))
    if anchors.size == 0:
        raise ParameterError(f"{name}: the anchor set is empty")
    anchors.setflags(write=False)
    return anchors


@dataclass(frozen=True)
class MeshFeatureCache:
    """The field-independent part of the static features of one mesh and anchor set.

    Build with `MeshFeatureCache.from_mesh`, then call `static` once per force field.

    Attributes
    ----------
    X : (n,3) rest positions.
    anchors : (k,) sorted anchor node indices.
    geodesic : (n,) normalized geodesic distance to the nearest anchor, in [0, 1].
    nearest_anchor : (n,) index (into the mesh) of each node's nearest anchor.
    """

    X: np.ndarray
    anchors: np.ndarray
    geodesic: np.ndarray
    nearest_anchor: np.ndarray

    @classmethod
    def from_mesh(
        cls,
        mesh: TetMesh,
        anchors: np.ndarray,
        nearest: Literal["euclidean", "geodesic"] = "euclidean",
    ) -> MeshFeatureCache:
        """Compute geodesics and nearest anchors.

        Parameters
        ----------
        mesh : the rest mesh.
        anchors : (k,) anchor node indices, or an (n,) boolean mask.
        nearest : which anchor is "nearest" for the digression: the closest in straight-line
            (rest) distance, the paper's reading and the default, or the one the geodesic
            path reaches.

        Returns
        -------
        MeshFeatureCache

        Raises
        ------
        ParameterError
            On an empty or out-of-range anchor set, anchors that are not integers (or
            a mask) or an unknown ``nearest``.
        MeshError
            When some node is not connected to any anchor.
        """
        n = mesh.n_nodes
        anchors = _check_anchors(anchors, n, mesh.name)
        if nearest not in ("euclidean", "geodesic"):
            raise ParameterError(f"nearest must be 'euclidean' or 'geodesic', got {nearest!r}")
        # Geodesic on the unit-sphere-scaled model; the final normalization makes the
        # scale immaterial, but the raw lengths then match the paper's pre-processing.
        _, radius = mesh.bounding_sphere
        e = mesh.edges
        length = np.linalg.norm(mesh.X[e[:, 1]] - mesh.X[e[:, 0]], axis=1) / radius
        graph = sp.csr_matrix((length, (e[:, 0], e[:, 1])), shape=(n, n))
        dist, _, source = dijkstra(
            graph, directed=False, indices=anchors, min_only=True, return_predecessors=True
        )
        unreached = np.flatnonzero(~np.isfinite(dist))
        if unreached.size:
            raise MeshError(
                f"{mesh.name}: node {unreached[0]} is not connected to any anchor"
                f" ({unreached.size} such nodes)"
            )
        top = dist.max()
        geodesic = dist / top if top > 0 else np.zeros(n)
        if nearest == "geodesic":
            nearest_anchor = source.astype(np.int64)
        else:
            _, k = cKDTree(mesh.X[anchors]).query(mesh.X)
            nearest_anchor = anchors[k]
        for arr in (geodesic, nearest_anchor):
            arr.setflags(write=False)
        return cls(X=mesh.X, anchors=anchors, geodesic=geodesic, nearest_anchor=nearest_anchor)

    def static(self, field: StaticField, poisson: float) -> StaticFeatures:
        """Static features for one force field and material.

        Parameters
        ----------
        field : a `DirectionalField`, a `CircularField`, or `Gravity` (treated as the
            directional field along g).
        poisson : Poisson's ratio, in (-1, 0.5).

        Returns
        -------
        StaticFeatures
        """
        nu = float(poisson)
        if not (-1.0 < nu < 0.5):
            raise ParameterError(f"Poisson's ratio must lie in (-1, 0.5), got {poisson}")
        n = len(self.X)
        if isinstance(field, CircularField):
            r = np.linalg.norm(field.radial(self.X), axis=1)
            top = r.max()
            potential = r / top if top > 0 else np.zeros(n)
            digression = np.full(n, -1.0)
        elif isinstance(field, DirectionalField | Gravity):
            e = field.load_direction
            proj = self.X @ e
            lo, hi = proj.min(), proj.max()
            potential = (proj - lo) / (hi - lo) if hi > lo else np.zeros(n)
            digression = _digression(self.X, self.X[self.nearest_anchor], e)
        else:
            raise ParameterError(
                "static features need a DirectionalField, CircularField or Gravity,"
                f" got {type(field).__name__}"
            )
        return StaticFeatures(
            geodesic=self.geodesic.copy(),
            potential=potential,
            digression=digression,
            poisson=np.full(n, nu),
        )


def _digression(X: np.ndarray, Xa: np.ndarray, e: np.ndarray) -> np.ndarray:
    """(n,) arccos of the angle between X - Xa (n,3) and the unit direction e, over pi."""
    d = X - Xa
    norm = np.linalg.norm(d, axis=1)
    scale = np.abs(X).max() + 1.0
    on_anchor = norm <= 1e-12 * scale
    cos = (d @ e) / np.where(on_anchor, 1.0, norm)
    out = np.arccos(np.clip(cos, -1.0, 1.0)) / np.pi
    return np.where(on_anchor, ANCHOR_DIGRESSION, out)


def static_features(
    mesh: TetMesh, anchors: np.ndarray, field: StaticField, poisson: float
) -> StaticFeatures:
    """Static features of one mesh, anchor set, force field and Poisson's ratio.

    Shorthand for ``MeshFeatureCache.from_mesh(mesh, anchors).static(field, poisson)``;
    build the cache yourself to reuse it across fields.

    Parameters
    ----------
    mesh : the rest mesh (n nodes).
    anchors : (k,) anchor node indices, or an (n,) boolean mask.
    field : the external force field.
    poisson : Poisson's ratio.

    Returns
    -------
    StaticFeatures
    """
    return MeshFeatureCache.from_mesh(mesh, anchors).static(field, poisson)


def _check_pair(a: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(a, dtype=np.float64)
    w = np.asarray(w, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or w.shape != a.shape:
        raise ParameterError(
            f"displacement a and curl w must both have shape (n, 3), got {a.shape}, {w.shape}"
        )
    return a, w


def _rotation_onto_y(d: np.ndarray) -> np.ndarray:
    """(n,3,3) minimal rotations taking unit vectors d (n,3) onto +y.

    With ``v = d x y`` and ``c = d . y``: ``R = c I + [v]_x + v v^T / (1 + c)`` (Rodrigues
    about v, written without trigonometry); within 0.1 of d = -y, where ``1 + c`` loses
    digits, the axis-angle form (axis d x y, angle atan2(|d x y|, d_y)); exactly
    antiparallel d turns by pi about z.
    """
    n = len(d)
    c = d[:, 1]
    R = np.empty((n, 3, 3))
    vx, vz = -d[:, 2], d[:, 0]  # v = d x e_y = (-d_z, 0, d_x)
    inv = 1.0 / np.maximum(1.0 + c, 1e-300)
    R[:, 0, 0] = c + vx * vx * inv
    R[:, 0, 1] = -vz
    R[:, 0, 2] = vx * vz * inv
    R[:, 1, 0] = vz
    R[:, 1, 1] = c
    R[:, 1, 2] = -vx
    R[:, 2, 0] = vx * vz * inv
    R[:, 2, 1] = vx
    R[:, 2, 2] = c + vz * vz * inv
    near = c < -0.9
    if near.any():
        R[near] = _rotation_onto_y_axis_angle(d[near])
    return R


def _rotation_onto_y_axis_angle(d: np.ndarray) -> np.ndarray:
    """`_rotation_onto_y` by axis and angle (stays orthonormal near d = -y)."""
    k = np.column_stack([-d[:, 2], np.zeros(len(d)), d[:, 0]])  # d x e_y
    s = np.linalg.norm(k, axis=1)
    c = d[:, 1]
    angle = np.arctan2(s, c)
    straight = s <= 1e-15
    axis = np.where(straight[:, None], [0.0, 0.0, 1.0], k / np.where(straight, 1.0, s)[:, None])
    angle = np.where(straight, np.where(c > 0, 0.0, np.pi), angle)
    # Rodrigues with unit axis: R = I + sin K + (1 - cos) K^2.
    K = np.zeros((len(d), 3, 3))
    K[:, 0, 1], K[:, 0, 2] = -axis[:, 2], axis[:, 1]
    K[:, 1, 0], K[:, 1, 2] = axis[:, 2], -axis[:, 0]
    K[:, 2, 0], K[:, 2, 1] = -axis[:, 1], axis[:, 0]
    R = np.sin(angle)[:, None, None] * K + (1.0 - np.cos(angle))[:, None, None] * (K @ K)
    R[:, [0, 1, 2], [0, 1, 2]] += 1.0
    return R


def alignment_rotations(a: np.ndarray, w: np.ndarray, tol: float = ZERO_TOL) -> np.ndarray:
    """Per-node rotations into the aligned frame.

    ``Q_i = R2_i R1_i``: ``R1`` is the minimal rotation taking ``a_i`` onto +y; ``R2`` turns
    about y so that ``R1 w_i``'s component perpendicular to y lands on **-x**. Hence
    ``Q a = (0, |a|, 0)`` and ``Q w = (x, y, 0)`` with ``x = -|w_perp| <= 0``.

    Degenerate cases (never NaN):

    - ``|a_i| <= tol``: a has no direction, so ``w_i``'s direction takes its place
      (consistent with the angle feature being 0 there); ``Q w = (0, |w|, 0)``. If
      ``|w_i| <= tol`` too, ``Q = I``.
    - ``w_i`` parallel to ``a_i`` (perpendicular part ``<= tol * max(|w_i|, 1)``) or
      ``w_i = 0``: ``R2 = I``, so ``Q = R1``.

    Parameters
    ----------
    a : (n,3) linear displacements.
    w : (n,3) curls.
    tol : length below which a vector counts as zero.

    Returns
    -------
    (n,3,3) proper rotations Q.
    """
    a, w = _check_pair(a, w)
    na = np.sqrt(np.einsum("ni,ni->n", a, a))
    nw = np.sqrt(np.einsum("ni,ni->n", w, w))
    use_a = na > tol
    use_w = ~use_a & (nw > tol)
    d = np.where(use_a[:, None], a / np.where(use_a, na, 1.0)[:, None], 0.0)
    if use_w.any():
        d[use_w] = w[use_w] / nw[use_w, None]
    lost = ~(use_a | use_w)
    if lost.any():
        d[lost] = (0.0, 1.0, 0.0)
    # Component of w perpendicular to d; its length equals that of R1 w's xz part. Taken
    # twice (Gram-Schmidt's "twice is enough"): once, a w nearly along d left w_perp off
    # perpendicular by eps |w| / |w_perp|, and Q off orthonormal by up to 1.5e-4.
    w_perp = w - np.einsum("ni,ni->n", w, d)[:, None] * d
    w_perp -= np.einsum("ni,ni->n", w_perp, d)[:, None] * d
    r = np.sqrt(np.einsum("ni,ni->n", w_perp, w_perp))
    turn = r > tol * np.maximum(nw, 1.0)
    # Where w has a perpendicular part, Q is the proper rotation with Q d = +y and
    # Q w_perp along -x, i.e. its rows are (-w_perp/|w_perp|, d, row0 x d): R2 R1
    # written directly. Elsewhere Q = R1, the minimal rotation onto +y.
    Q = np.empty((len(a), 3, 3))
    e0 = Q[:, 0]
    np.divide(w_perp, -np.where(turn, r, 1.0)[:, None], out=e0)
    Q[:, 1] = d
    Q[:, 2, 0] = e0[:, 1] * d[:, 2] - e0[:, 2] * d[:, 1]
    Q[:, 2, 1] = e0[:, 2] * d[:, 0] - e0[:, 0] * d[:, 2]
    Q[:, 2, 2] = e0[:, 0] * d[:, 1] - e0[:, 1] * d[:, 0]
    if not turn.all():
        # Nodes with no direction at all (anchors at rest: a = w = 0) keep Q = I.
        minimal = ~turn & ~lost
        Q[lost] = np.eye(3)
        if minimal.any():
            Q[minimal] = _rotation_onto_y(d[minimal])
    return Q


def kinematic_features(a: np.ndarray, w: np.ndarray, tol: float = ZERO_TOL) -> np.ndarray:
    """Rotation-invariant kinematic features.

    Parameters
    ----------
    a : (n,3) linear displacements.
    w : (n,3) curls.
    tol : a vector shorter than this counts as zero.

    Returns
    -------
    (n,3) columns ``|a|``, ``|w|`` and the angle between a and w in [0, pi] (computed as
    ``atan2(|a x w|, a . w)``); the angle is 0 where ``|a| <= tol`` or ``|w| <= tol``.
    """
    a, w = _check_pair(a, w)
    out = np.empty((len(a), 3))
    na, nw, angle = out[:, 0], out[:, 1], out[:, 2]
    np.sqrt(np.einsum("ni,ni->n", a, a), out=na)
    np.sqrt(np.einsum("ni,ni->n", w, w), out=nw)
    # |a x w| written out: np.cross and np.linalg.norm are slow on (n,3) arrays.
    cx = a[:, 1] * w[:, 2] - a[:, 2] * w[:, 1]
    cy = a[:, 2] * w[:, 0] - a[:, 0] * w[:, 2]
    cz = a[:, 0] * w[:, 1] - a[:, 1] * w[:, 0]
    np.arctan2(np.sqrt(cx * cx + cy * cy + cz * cz), np.einsum("ni,ni->n", a, w), out=angle)
    angle[~((na > tol) & (nw > tol))] = 0.0
    return out


def node_features(
    a: np.ndarray, w: np.ndarray, static: StaticFeatures, tol: float = ZERO_TOL
) -> tuple[np.ndarray, np.ndarray]:
    """The network input of every node and its alignment rotation.

    Parameters
    ----------
    a : (n,3) linear displacements.
    w : (n,3) curls (`GradientOperator.curl` of a).
    static : the static features of the same n nodes.
    tol : zero-length tolerance of `kinematic_features` and `alignment_rotations`.

    Returns
    -------
    features : (n,7) array, columns in the order of `FEATURE_NAMES`:
        [|a|, |w|, angle(a, w), geodesic, potential, digression, poisson].
    Q : (n,3,3) alignment rotations (`alignment_rotations`).
    """
    a, w = _check_pair(a, w)
    if static.n_nodes != len(a):
        raise ParameterError(
            f"static features are for {static.n_nodes} nodes, displacements for {len(a)}"
        )
    feats = np.empty((len(a), N_FEATURES))
    feats[:, :3] = kinematic_features(a, w, tol)
    feats[:, 3:] = static.array
    return feats, alignment_rotations(a, w, tol)


def to_aligned(Q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(n,3) vectors v (n,3) expressed in the aligned frames Q (n,3,3): ``Q_i v_i``."""
    return rotate_nodal(Q, v)


def from_aligned(Q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(n,3) aligned-frame vectors v (n,3) brought back by Q (n,3,3): ``Q_i^T v_i``."""
    return rotate_nodal(Q, v, transpose=True)

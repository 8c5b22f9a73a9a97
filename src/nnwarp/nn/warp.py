"""The per-node warp shared by training-data generation and the NNWarp runtime.

One `WarpFrame` per mesh and anchor set precomputes the Eq. 6 gradient operator and the
field-independent features. It then gives, for a linear displacement a:
the per-node rotations R_i = exp([w_i]_x) (used to rotate forces), the 7 network inputs
with the alignment rotations Q_i, and the two maps between world-space corrections and
the network's aligned, scale-free outputs.

Scale convention (the paper trains on a model scaled into the unit sphere): lengths fed
to or produced by the network are divided by the mesh's bounding-sphere radius r, so a
net trained on the beam serves meshes of any size. Hence |a| enters as |a|/r, and the
correction is dx_i = r Q_i^T y_i for the network output y_i. The curl w is a
displacement gradient and needs no scaling.

Zero-displacement consistency: a zero linear displacement must give a zero correction
(the paper: "a zero strain yields a zero" warp), but a regression net is only
approximately zero there, and the error is large relative to small displacements
(the first frames of a dynamic run). The correction is therefore taken as
y = g(x) - g(x_0), with x_0 the same node's inputs with |a| = |w| = 0: exactly zero at
rest, and on the beam's held-out test poses it also lowers the mean error (3.1% to
2.6% measured). Inputs are clamped into the training coverage (the per-feature range
stored with the net) before evaluation.

Relative outputs: nets trained by `nnwarp.data.training.train_dataset` predict the correction
divided by s = max(|a|/r, RELATIVE_FLOOR) (metadata "output_scaling": "relative"), and
the runtime multiplies back. The correction of a near-rest pose is then O(|a|^2) as the
physics demands (g(x) - g(x_0) is O(|a|), times s), instead of O(|a|): on the dragon's
first frames under gravity, the error against full FEM drops from 32% to 0.1%, and on
the beam's held-out static poses from 2.7% to 2.4% (measured).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.nn.features import (
    MeshFeatureCache,
    StaticFeatures,
    from_aligned,
    node_features,
    to_aligned,
)
from nnwarp.nn.rotation import GradientOperator, rotations_from_curl

RELATIVE_FLOOR = 1e-3
"""Floor of |a|/r in the relative output scaling (avoids dividing by ~0 near anchors)."""


def relative_scale(x: np.ndarray) -> np.ndarray:
    """(N,1) output scale max(|a|/r, RELATIVE_FLOOR) from network inputs x (N,7)."""
    return np.maximum(x[:, 0], RELATIVE_FLOOR)[:, None]


def relative_outputs(net: object) -> bool:
    """Whether a net predicts corrections relative to `relative_scale` (its metadata's
    "output_scaling" is "relative")."""
    meta = getattr(net, "metadata", None) or {}
    return meta.get("output_scaling") == "relative"


class WarpFrame:
    """Precomputed per-mesh operators for the NNWarp correction.

    Parameters
    ----------
    mesh : rest mesh.
    anchors : (k,) anchored node indices, or an (n,) boolean mask of them (as
        `MeshFeatureCache` takes; cast to int64 it was nodes 0 and 1).
    """

    def __init__(self, mesh: TetMesh, anchors: np.ndarray) -> None:
        self.mesh = mesh
        self.cache = MeshFeatureCache.from_mesh(mesh, anchors)  # checks them
        self.anchors = self.cache.anchors  # sorted, unique
        self.gradient = GradientOperator.from_mesh(mesh)
        self.radius = float(mesh.bounding_sphere[1])

    def curl(self, a: np.ndarray) -> np.ndarray:
        """(n,3) per-node curl w_i of the displacement a (n,3) (paper Eq. 6)."""
        return self.gradient.curl(a)

    def rotations(self, a: np.ndarray) -> np.ndarray:
        """(n,3,3) per-node rotations R_i = exp([w_i]_x) of the displacement a (n,3)."""
        return rotations_from_curl(self.curl(a))

    def static(self, field: object, poisson: float) -> StaticFeatures:
        """Geodesic, potential, digression and Poisson features for one force field."""
        return self.cache.static(field, poisson)

    def inputs(
        self, a: np.ndarray, static: StaticFeatures, w: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Network inputs (n,7) and alignment rotations Q (n,3,3) for linear displacement a."""
        if w is None:
            w = self.curl(a)
        return node_features(a / self.radius, w, static)

    def correction(
        self,
        net: Callable[[np.ndarray], np.ndarray],
        x: np.ndarray,
        coverage: tuple[np.ndarray, np.ndarray] | None = None,
        dtype: type | None = None,
    ) -> np.ndarray:
        """Aligned corrections y (n,3) = s (g(x) - g(x_0)), s = `relative_scale(x)` for nets
        with relative outputs, else 1. (Which nodes were clamped is the coverage guard's
        business: `nnwarp.sim.guard.CoverageGuard.record`.)

        Parameters
        ----------
        net : the network g, (N,7) -> (N,3).
        x : (n,7) inputs from `inputs`.
        coverage : (lo (7,), hi (7,)) feature range seen in training; inputs outside are
            clamped into it (None: no clamping).
        dtype : evaluate the net in this precision (e.g. np.float32, about twice as fast
            as float64 for relative differences near 1e-7); None: the net's default.
        """
        scale = relative_scale(x) if relative_outputs(net) else None
        n = len(x)
        # One (2n,7) batch: x, then x_0 (x with |a| = |w| = 0), clamped in one call.
        stacked = np.empty((2 * n, x.shape[1]))
        stacked[:n] = x
        stacked[n:] = x
        stacked[n:, :2] = 0.0
        if coverage is not None:
            lo, hi = coverage
            np.clip(stacked, lo, hi, out=stacked)
        both = net(stacked) if dtype is None else net(stacked, dtype=dtype)
        y = both[:n] - both[n:]
        # a node whose (clamped) inputs are its rest inputs gets exactly none: in float32
        # the batch's rows i and n + i need not round alike (a body at rest moved 7e-10)
        y[(stacked[:n, :2] == stacked[n:, :2]).all(axis=1)] = 0.0
        if scale is not None:
            y *= scale
        return y

    def aligned_target(self, Q: np.ndarray, a: np.ndarray, u: np.ndarray) -> np.ndarray:
        """(n,3) training target Q_i (u_i - a_i) / r for the nonlinear displacement u."""
        return to_aligned(Q, (u - a) / self.radius)

    def warp(self, Q: np.ndarray, a: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(n,3) warped displacement a_i + r Q_i^T y_i for network outputs y (n,3)."""
        return a + self.radius * from_aligned(Q, y)

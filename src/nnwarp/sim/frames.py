"""Moving frames of substructuring domains and the inertial forces they cause.

Each non-root domain is simulated in the frame of its parent interface (Luo et al. 2020,
Sec. 4). The frame is fitted to the interface patch: with the rest
positions P (k,3) and the deformed positions Q (k,3), both centred on their centroids p
and q, the affine fit ``A = (P^T P)^+ P^T Q`` (rows: ``Q ≈ P A``) maps a rest offset
``x - p`` to ``A^T (x - p)``; its polar decomposition ``A^T = R S`` gives the frame's
rotation R (the pseudo-inverse and the determinant-corrected SVD make a planar patch,
whose normal direction ``P^T P`` cannot see, still give a proper rotation). A point at
local (rest-frame) position ``x`` is at ``q + R (x - p)`` in the world.

In a frame with origin acceleration ``a_0`` (world), angular velocity ``omega`` and
angular acceleration ``alpha`` (both in frame coordinates), Newton's law for a node of
mass m at frame position r with frame velocity v gains the fictitious forces
(Barbic and Zhao 2011, "Real-time large-deformation substructuring", Sec. 4; any
mechanics text)::

    f = -m [ R^T a_0 + alpha x r + 2 omega x v + omega x (omega x r) ]

(translation, Euler, Coriolis and centrifugal terms). They vanish for a frame at rest.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nnwarp.errors import ParameterError
from nnwarp.nn.rotation import skew

__all__ = [
    "FrameMotion",
    "InterfaceFit",
    "fit_interface_frame",
    "inertial_forces",
    "polar_rotation",
    "rotation_log",
]


def polar_rotation(F: np.ndarray) -> np.ndarray:
    """Rotation factors R (...,3,3) of the polar decompositions F = R S of (...,3,3)
    matrices (one SVD call for a whole batch).

    By the SVD ``F = U diag(s) V^T``, ``R = U diag(1, 1, det(U V^T)) V^T``: proper (det +1)
    also for a rank-deficient F (a planar interface patch).
    """
    U, _, Vt = np.linalg.svd(F)
    D = np.ones(U.shape[:-1])
    sign = np.sign(np.linalg.det(U @ Vt))
    D[..., 2] = np.where(sign == 0, 1.0, sign)
    return (U * D[..., None, :]) @ Vt


def fit_interface_frame(P: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frame of an interface patch from its rest and deformed node positions.

    Parameters
    ----------
    P : (k,3) rest positions, k >= 3 and not collinear.
    Q : (k,3) deformed positions of the same nodes.

    Returns
    -------
    R : (3,3) rotation, world from rest.
    p : (3,) rest centroid.
    q : (3,) deformed centroid; rest point x maps to ``q + R (x - p)``.
    """
    Q = np.asarray(Q, dtype=np.float64)
    fit = InterfaceFit(P)
    if Q.shape != fit.P.shape:
        raise ParameterError(
            f"deformed positions must match the rest ones {fit.P.shape}, got {Q.shape}"
        )
    R, q = fit(Q)
    return R, fit.p, q


class InterfaceFit:
    """`fit_interface_frame` with the rest-shape part precomputed, for many deformed poses.

    Parameters
    ----------
    P : (k,3) rest positions, k >= 3 and not collinear.

    Attributes
    ----------
    P : (k,3) rest positions; p : (3,) their centroid.
    G : (3,k) the fit's weights: ``A = (G Q)^T`` (`affine`), so that fits of many
        patches can be batched (`nnwarp.substructure.simulate`).
    """

    def __init__(self, P: np.ndarray) -> None:
        P = np.asarray(P, dtype=np.float64)
        if P.ndim != 2 or P.shape[1] != 3 or len(P) < 3:
            raise ParameterError(
                f"an interface frame needs (k,3) rest positions with k >= 3, got {P.shape}"
            )
        self.P = P
        self.p = P.mean(axis=0)
        Pc = P - self.p
        # A = (Pc^T Pc)^+ Pc^T Qc = G Qc, and Pc^T 1 = 0 lets Q go uncentred.
        self.G = np.linalg.pinv(Pc.T @ Pc, rcond=1e-8, hermitian=True) @ Pc.T

    def affine(self, Q: np.ndarray) -> np.ndarray:
        """(3,3) the least-squares linear map A of the rest patch onto Q (k,3)."""
        return (self.G @ Q).T

    def __call__(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(R (3,3), q (3,)) of deformed positions Q (k,3)."""
        return polar_rotation(self.affine(Q)), Q.mean(axis=0)


def rotation_log(R: np.ndarray) -> np.ndarray:
    """Rotation vectors w (..., 3) with exp([w]_x) = R for rotations R (..., 3, 3).

    Angle from the trace, axis from the skew part; near pi the axis comes from the
    symmetric part (the skew part vanishes there).
    """
    R = np.asarray(R, dtype=np.float64)
    skew = 0.5 * np.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]],
        axis=-1,
    )
    s = np.linalg.norm(skew, axis=-1)
    c = np.clip(0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0), -1.0, 1.0)
    angle = np.arctan2(s, c)
    # angle / sin(angle), with its series near 0.
    small = s < 1e-8
    factor = np.where(small, 1.0 + angle**2 / 6.0, angle / np.where(small, 1.0, s))
    w = skew * factor[..., None]
    near_pi = c < -0.99
    if np.any(near_pi):
        B = 0.5 * (R[near_pi] + np.swapaxes(R[near_pi], -1, -2))
        B[..., [0, 1, 2], [0, 1, 2]] -= c[near_pi][:, None]
        # (R + R^T)/2 - cos(angle) I = (1 - cos(angle)) axis axis^T.
        col = np.argmax(np.diagonal(B, axis1=-2, axis2=-1), axis=-1)
        axis = np.take_along_axis(B, col[:, None, None], axis=-1)[..., 0]
        axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
        sign = np.sign(np.sum(axis * skew[near_pi], axis=-1))
        sign[sign == 0] = 1.0
        w[near_pi] = axis * (sign * angle[near_pi])[:, None]
    return w


@dataclass(frozen=True)
class FrameMotion:
    """Kinematics of a set of d moving frames, by finite differences of their poses.

    Attributes
    ----------
    rotation : (d,3,3) world from frame.
    origin : (d,3) world position of each frame's origin.
    velocity : (d,3) origin velocity (world).
    acceleration : (d,3) origin acceleration (world).
    omega : (d,3) angular velocity in frame coordinates.
    alpha : (d,3) angular acceleration in frame coordinates.
    """

    rotation: np.ndarray
    origin: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    omega: np.ndarray
    alpha: np.ndarray

    @classmethod
    def at_rest(cls, origin: np.ndarray) -> FrameMotion:
        """Frames with identity rotation at the given (d,3) origins, not moving."""
        origin = np.array(origin, dtype=np.float64)
        d = len(origin)
        z = np.zeros((d, 3))
        return cls(np.tile(np.eye(3), (d, 1, 1)), origin, z, z.copy(), z.copy(), z.copy())

    def advanced(self, rotation: np.ndarray, origin: np.ndarray, dt: float) -> FrameMotion:
        """The motion after one step of dt to new poses (backward differences).

        ``omega`` from ``R_old^T R_new = exp([omega dt]_x)`` (body frame), the velocity
        from the origins, and both accelerations from the change of those.
        """
        if not dt > 0:
            raise ParameterError(f"time step must be positive, got {dt}")
        rel = np.swapaxes(self.rotation, -1, -2) @ rotation
        omega = rotation_log(rel) / dt
        velocity = (origin - self.origin) / dt
        return FrameMotion(
            rotation=rotation,
            origin=origin,
            velocity=velocity,
            acceleration=(velocity - self.velocity) / dt,
            omega=omega,
            alpha=(omega - self.omega) / dt,
        )

    def point_acceleration(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Each frame's acceleration of its points as ``a + A r + B v`` (frame coordinates;
        r and v a point's position and velocity in the frame): the fictitious force on a
        node of mass m is ``-m (a + A r + B v)`` (`inertial_forces`), and many nodes of
        many frames take it in one pass.

        Returns
        -------
        a : (d,3) the origin's acceleration in frame coordinates, ``R^T a_0``.
        A : (d,3,3) ``[alpha]_x + [omega]_x^2`` (Euler and centrifugal terms).
        B : (d,3,3) ``2 [omega]_x`` (Coriolis).
        """
        W = skew(self.omega)
        a = np.einsum("dji,dj->di", self.rotation, self.acceleration)
        return a, skew(self.alpha) + W @ W, 2.0 * W

    def as_arrays(self, prefix: str = "frame_") -> dict[str, np.ndarray]:
        """Flat dict of the arrays (to carry in `State.aux`)."""
        return {f"{prefix}{k}": getattr(self, k) for k in _FIELDS}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], prefix: str = "frame_") -> FrameMotion:
        try:
            return cls(**{k: arrays[f"{prefix}{k}"] for k in _FIELDS})
        except KeyError as e:
            raise ParameterError(f"state lacks the frame array {e.args[0]!r}") from None


_FIELDS = ("rotation", "origin", "velocity", "acceleration", "omega", "alpha")


def inertial_forces(
    mass: np.ndarray,
    r: np.ndarray,
    v: np.ndarray,
    origin_acceleration: np.ndarray,
    omega: np.ndarray,
    alpha: np.ndarray,
) -> np.ndarray:
    """Fictitious forces on nodes in moving frames (module docstring).

    Parameters
    ----------
    mass : (n,) nodal masses.
    r : (n,3) node positions relative to the frame origin, frame coordinates.
    v : (n,3) node velocities relative to the frame, frame coordinates.
    origin_acceleration : (n,3) or (3,) the origin's acceleration in frame coordinates
        (R^T a_0).
    omega, alpha : (n,3) or (3,) angular velocity and acceleration, frame coordinates.

    Returns
    -------
    (n,3) forces in frame coordinates.
    """
    omega, alpha = np.asarray(omega, dtype=np.float64), np.asarray(alpha, dtype=np.float64)
    if omega.shape == (3,) and alpha.shape == (3,):
        # One frame: alpha x r + omega x (omega x r) = r A^T, 2 omega x v = v (2 W)^T.
        W = skew(omega)
        acc = origin_acceleration + r @ (skew(alpha) + W @ W).T + v @ (2.0 * W.T)
    else:
        omega = np.broadcast_to(omega, r.shape)
        acc = (
            origin_acceleration
            + np.cross(np.broadcast_to(alpha, r.shape), r)
            + 2.0 * np.cross(omega, v)
            + np.cross(omega, np.cross(omega, r))
        )
    return -np.asarray(mass)[:, None] * acc

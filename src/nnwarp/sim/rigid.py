"""A small rigid-body simulator: mass properties, Newton-Euler steps, a ground plane.

A free-floating deformable body runs NNWarp in the frame of a rigid body; this module
moves that frame. Units are SI throughout (m, kg, s, N, N m).

Mass properties
    For a tet with vertices ``x_0..x_3`` and volume ``V`` the second moment is exact in
    closed form, ``C = int x x^T dV = V/20 (sum_i x_i x_i^T + s s^T)`` with
    ``s = sum_i x_i``. Summing ``rho C`` over tets, moving it to the mass centre
    (``C_c = C - m c c^T``) and taking ``I = tr(C_c) Id - C_c`` gives the inertia tensor.

Body frame
    Body coordinates have their origin at the mass centre and the axes of the mesh's rest
    frame (not principal axes), so body points are ``mesh.X - centre``. ``R`` maps body
    to world: a body point ``p`` is at ``c + R p``. The world inertia is
    ``I_w = R I_b R^T``; the angular momentum about the centre is ``L = I_w w``.

Time step (`RigidBody.step`)
    Translation, symplectic Euler: ``v' = v + dt (F/m + g)``, ``c' = c + dt v'``.
    Rotation: first the torque kick ``L' = L + dt tau``; then the rotation
    ``R' = R exp(dt [W]_x)`` with the body angular velocity ``W`` taken at the midpoint
    rotation, ``W = I_b^-1 exp(-dt/2 [W]_x) R^T L'`` (an implicit equation, solved by
    fixed-point iteration). The gyroscopic term enters through this rotation of the body
    angular momentum ``R^T L'``; no ``w x I w`` term is integrated explicitly. Then
    ``R'`` is re-orthonormalized (polar factor) and ``w' = R' I_b^-1 R'^T L'``.
    Torque-free, ``L`` is conserved to round-off; the map is time-reversible and
    second-order in the rotation, so kinetic energy oscillates without secular drift.

Ground contact (`GroundPlane.resolve`)
    A simple impulse model, one contact point per call, no resting-contact solver: see
    `GroundPlane`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from nnwarp.errors import ConvergenceError, ParameterError, real_number
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.nn.rotation import rotate_by_curl, rotations_from_curl

# Fixed-point iteration of the midpoint body angular velocity: relative tolerance, cap.
_MIDPOINT_TOL = 1e-14
_MIDPOINT_MAX_ITER = 100
# A rotation given to RigidState must be orthonormal to this tolerance.
_ORTHO_TOL = 1e-6


def _vector(v: object, what: str) -> np.ndarray:
    """A finite float (3,) copy of v, or ParameterError naming ``what``."""
    a = np.array(v, dtype=np.float64)
    if a.shape != (3,):
        raise ParameterError(f"{what} must be a 3-vector, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ParameterError(f"{what} must be finite, got {a.tolist()}")
    return a


def _positive(x: float, what: str) -> float:
    x = float(x)
    if not (np.isfinite(x) and x > 0.0):
        raise ParameterError(f"{what} must be finite and positive, got {x}")
    return x


def _points(p: object, what: str) -> np.ndarray:
    a = np.asarray(p, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] == 0:
        raise ParameterError(f"{what} must have shape (k,3) with k >= 1, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ParameterError(f"{what} must be finite")
    return a


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _polar(R: np.ndarray) -> np.ndarray:
    """Nearest rotation to a (3,3) matrix (the orthogonal polar factor)."""
    U, _, Vt = np.linalg.svd(R)
    Q = U @ Vt
    if np.linalg.det(Q) < 0.0:
        U[:, -1] *= -1.0
        Q = U @ Vt
    return Q


def rigid_properties(mesh: TetMesh, density: float) -> tuple[float, np.ndarray, np.ndarray]:
    """Exact mass, mass centre and central inertia tensor of a uniform tet mesh.

    Closed-form per-tet second moments (see the module docstring), vectorized over tets;
    vertices are shifted to their mean first so large offsets lose no precision.

    Parameters
    ----------
    mesh : the body at rest, positions in m.
    density : mass per unit volume, kg/m^3, finite and positive.

    Returns
    -------
    mass : total mass in kg.
    centre : (3,) mass centre in mesh coordinates, m.
    inertia : (3,3) symmetric inertia tensor about the centre, mesh axes, kg m^2.

    Raises
    ------
    ParameterError
        If ``mesh`` is not a TetMesh or ``density`` is not finite and positive.
    """
    if not isinstance(mesh, TetMesh):
        raise ParameterError(f"mesh must be a TetMesh, got {type(mesh).__name__}")
    rho = _positive(density, "density")
    origin = mesh.X.mean(axis=0)
    P = mesh.X[mesh.tets] - origin  # (m,4,3)
    V = mesh.volumes  # (m,)
    s = P.sum(axis=1)  # (m,3)
    second = np.einsum("e,eki,ekj->ij", V, P, P) + np.einsum("e,ei,ej->ij", V, s, s)
    second *= rho / 20.0
    volume = float(V.sum())
    mass = rho * volume
    c = (V @ s) / (4.0 * volume)
    Cc = second - mass * np.outer(c, c)
    inertia = np.trace(Cc) * np.eye(3) - Cc
    inertia = 0.5 * (inertia + inertia.T)
    return mass, origin + c, inertia


@dataclass(frozen=True)
class RigidState:
    """The state of a rigid body at one time.

    Parameters
    ----------
    position : (3,) world position of the mass centre, m.
    rotation : (3,3) world-from-body rotation R (orthonormal, det +1).
    velocity : (3,) velocity of the mass centre, m/s.
    angular_velocity : (3,) world angular velocity w, rad/s.
    time : simulated time, s.
    linear_acceleration : (3,) mean acceleration of the centre over the last step,
        ``(v' - v)/dt`` in m/s^2 (zero for a state not produced by `RigidBody.step`).
    angular_acceleration : (3,) mean world angular acceleration over the last step,
        ``(w' - w)/dt`` in rad/s^2.

    Arrays are copied, validated and made read-only.

    Raises
    ------
    ParameterError
        On a wrong shape, a non-finite entry or a rotation that is not orthonormal.
    """

    position: np.ndarray
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    angular_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    time: float = 0.0
    linear_acceleration: np.ndarray = field(default_factory=lambda: np.zeros(3))
    angular_acceleration: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        for name in (
            "position",
            "velocity",
            "angular_velocity",
            "linear_acceleration",
            "angular_acceleration",
        ):
            object.__setattr__(self, name, _frozen(_vector(getattr(self, name), name)))
        R = np.array(self.rotation, dtype=np.float64)
        if R.shape != (3, 3) or not np.all(np.isfinite(R)):
            raise ParameterError(f"rotation must be a finite (3,3) matrix, got shape {R.shape}")
        err = float(np.abs(R.T @ R - np.eye(3)).max())
        if err > _ORTHO_TOL or np.linalg.det(R) <= 0.0:
            raise ParameterError(
                f"rotation must be orthonormal with det +1 (|R^T R - I| = {err:.2e},"
                f" det = {np.linalg.det(R):.3f})"
            )
        object.__setattr__(self, "rotation", _frozen(R))
        t = float(self.time)
        if not np.isfinite(t):
            raise ParameterError(f"time must be finite, got {t}")
        object.__setattr__(self, "time", t)

    def world_points(self, body_points: np.ndarray) -> np.ndarray:
        """World positions ``c + R p`` of body points.

        Parameters
        ----------
        body_points : (k,3) points in body coordinates (origin at the mass centre), m.

        Returns
        -------
        (k,3) world positions, m.
        """
        p = _points(body_points, "body_points")
        return self.position + p @ self.rotation.T

    def point_velocities(self, body_points: np.ndarray) -> np.ndarray:
        """World velocities ``v + w x (R p)`` of body points.

        Parameters
        ----------
        body_points : (k,3) points in body coordinates, m.

        Returns
        -------
        (k,3) velocities, m/s.
        """
        r = _points(body_points, "body_points") @ self.rotation.T
        return self.velocity + np.cross(self.angular_velocity, r)

    def point_accelerations(self, body_points: np.ndarray) -> np.ndarray:
        """World accelerations ``a + alpha x r + w x (w x r)`` of body points, ``r = R p``,
        from the stored last-step accelerations.

        Parameters
        ----------
        body_points : (k,3) points in body coordinates, m.

        Returns
        -------
        (k,3) accelerations, m/s^2.
        """
        r = _points(body_points, "body_points") @ self.rotation.T
        w = self.angular_velocity
        return (
            self.linear_acceleration
            + np.cross(self.angular_acceleration, r)
            + np.cross(w, np.cross(w, r))
        )

    def as_arrays(self) -> dict[str, np.ndarray]:
        """Flat dict of arrays, e.g. for `np.savez`."""
        return {
            "position": self.position,
            "rotation": self.rotation,
            "velocity": self.velocity,
            "angular_velocity": self.angular_velocity,
            "time": np.array(self.time),
            "linear_acceleration": self.linear_acceleration,
            "angular_acceleration": self.angular_acceleration,
        }

    @staticmethod
    def from_arrays(arrays: dict[str, np.ndarray]) -> RigidState:
        """Inverse of `as_arrays` (the acceleration entries are optional)."""
        zero = np.zeros(3)
        return RigidState(
            position=arrays["position"],
            rotation=arrays["rotation"],
            velocity=arrays["velocity"],
            angular_velocity=arrays["angular_velocity"],
            time=float(arrays["time"]),
            linear_acceleration=arrays.get("linear_acceleration", zero),
            angular_acceleration=arrays.get("angular_acceleration", zero),
        )


class RigidBody:
    """Mass properties and Newton-Euler time stepping of one rigid body.

    Parameters
    ----------
    mass : kg, finite and positive.
    inertia_body : (3,3) symmetric positive definite inertia about the mass centre in
        body axes, kg m^2 (e.g. from `rigid_properties`).
    gravity : (3,) gravitational acceleration, m/s^2.

    Raises
    ------
    ParameterError
        If the mass is not positive, the inertia is not a finite symmetric positive
        definite (3,3) matrix, or gravity is not a finite 3-vector.
    """

    def __init__(
        self,
        mass: float,
        inertia_body: np.ndarray,
        gravity: tuple[float, float, float] | np.ndarray = (0.0, -9.81, 0.0),
    ) -> None:
        self.mass = _positive(mass, "mass")
        I_b = np.array(inertia_body, dtype=np.float64)
        if I_b.shape != (3, 3) or not np.all(np.isfinite(I_b)):
            raise ParameterError(
                f"inertia_body must be a finite (3,3) matrix, got shape {I_b.shape}"
            )
        scale = float(np.abs(I_b).max())
        if np.abs(I_b - I_b.T).max() > 1e-10 * scale:
            raise ParameterError("inertia_body must be symmetric")
        I_b = 0.5 * (I_b + I_b.T)
        lam = np.linalg.eigvalsh(I_b)
        if not lam[0] > 1e-14 * max(lam[-1], 0.0):
            raise ParameterError(
                f"inertia_body must be positive definite, eigenvalues {lam.tolist()}"
            )
        self.inertia_body = _frozen(I_b)
        self.inertia_body_inv = _frozen(np.linalg.inv(I_b))
        self.gravity = _frozen(_vector(gravity, "gravity"))

    def __repr__(self) -> str:
        return f"RigidBody(mass={self.mass:g}, principal={np.linalg.eigvalsh(self.inertia_body)})"

    def inertia_world(self, state: RigidState) -> np.ndarray:
        """(3,3) world inertia ``R I_b R^T`` about the mass centre, kg m^2."""
        R = state.rotation
        return R @ self.inertia_body @ R.T

    def inertia_world_inv(self, state: RigidState) -> np.ndarray:
        """(3,3) inverse world inertia ``R I_b^-1 R^T``, 1/(kg m^2)."""
        R = state.rotation
        return R @ self.inertia_body_inv @ R.T

    def angular_momentum(self, state: RigidState) -> np.ndarray:
        """(3,) world angular momentum about the mass centre ``L = I_w w``, kg m^2/s."""
        return self.inertia_world(state) @ state.angular_velocity

    def linear_momentum(self, state: RigidState) -> np.ndarray:
        """(3,) linear momentum ``m v``, kg m/s."""
        return self.mass * state.velocity

    def kinetic_energy(self, state: RigidState) -> float:
        """Translational plus rotational kinetic energy, J."""
        w = state.angular_velocity
        return 0.5 * self.mass * float(state.velocity @ state.velocity) + 0.5 * float(
            w @ self.inertia_world(state) @ w
        )

    def accelerations(
        self,
        state: RigidState,
        force: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0),
        torque: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> tuple[np.ndarray, np.ndarray]:
        """Instantaneous Newton-Euler accelerations at a state.

        Parameters
        ----------
        state : current state.
        force : (3,) total external world force on the body (gravity excluded), N.
        torque : (3,) total external world torque about the mass centre, N m.

        Returns
        -------
        a : (3,) acceleration of the mass centre ``F/m + g``, m/s^2.
        alpha : (3,) world angular acceleration ``I_w^-1 (tau - w x I_w w)``, rad/s^2.
        """
        F = _vector(force, "force")
        tau = _vector(torque, "torque")
        w = state.angular_velocity
        L = self.inertia_world(state) @ w
        alpha = self.inertia_world_inv(state) @ (tau - np.cross(w, L))
        return F / self.mass + self.gravity, alpha

    def step(
        self,
        state: RigidState,
        dt: float,
        force: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0),
        torque: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> RigidState:
        """Advance one time step (scheme in the module docstring).

        Parameters
        ----------
        state : state at time t.
        dt : time step, s, finite and positive.
        force : (3,) total external world force on the body (gravity is added), N,
            held constant over the step.
        torque : (3,) total external world torque about the mass centre, N m.

        Returns
        -------
        RigidState at ``t + dt``, carrying the step's mean linear and angular
        accelerations.

        Raises
        ------
        ParameterError
            On a non-positive or non-finite ``dt`` or a non-finite force or torque.
        ConvergenceError
            If the midpoint rotation iteration does not converge (``dt |w|`` far too
            large; use a smaller ``dt``).
        """
        dt = _positive(dt, "dt")
        F = _vector(force, "force")
        tau = _vector(torque, "torque")
        a = F / self.mass + self.gravity
        v1 = state.velocity + dt * a
        x1 = state.position + dt * v1

        R0 = state.rotation
        L1 = self.angular_momentum(state) + dt * tau
        Pi = (R0.T @ L1)[None, :]  # body angular momentum after the kick
        W = self.inertia_body_inv @ Pi[0]
        history: list[float] = []
        for _ in range(_MIDPOINT_MAX_ITER):
            Pi_mid = rotate_by_curl(0.5 * dt * W[None, :], Pi, transpose=True)[0]
            W_new = self.inertia_body_inv @ Pi_mid
            change = float(np.linalg.norm(W_new - W))
            W = W_new
            history.append(change)
            if change <= _MIDPOINT_TOL * max(float(np.linalg.norm(W)), 1e-300):
                break
        else:
            raise ConvergenceError(
                f"rigid-body midpoint rotation did not converge in {_MIDPOINT_MAX_ITER}"
                f" iterations (dt |w| = {dt * float(np.linalg.norm(W)):.3g}); reduce dt",
                history,
            )
        R1 = _polar(R0 @ rotations_from_curl(dt * W[None, :])[0])
        w1 = R1 @ (self.inertia_body_inv @ (R1.T @ L1))
        return RigidState(
            position=x1,
            rotation=R1,
            velocity=v1,
            angular_velocity=w1,
            time=state.time + dt,
            linear_acceleration=a,
            angular_acceleration=(w1 - state.angular_velocity) / dt,
        )


@dataclass(frozen=True)
class Contact:
    """One contact impulse found by `GroundPlane.contact`.

    Attributes
    ----------
    index : row of ``body_points`` where the impulse acts.
    point : (3,) world position of that point, m.
    impulse : (3,) world impulse applied at the point, N s.
    depth : penetration of the deepest body point below the plane (>= 0), m.
    """

    index: int
    point: np.ndarray
    impulse: np.ndarray
    depth: float


@dataclass(frozen=True)
class GroundPlane:
    """A static plane with a simple impulse contact model.

    One call of `resolve` handles one contact point: among the body points below the
    plane whose velocity approaches it, the deepest one receives the impulse
    ``J = j_n n - j_t t``. With ``r`` the lever arm from the mass centre and
    ``v_rel`` the point's velocity,

        j_n = -(1 + e) v_rel.n / (1/m + n.((I_w^-1 (r x n)) x r)),

    and the friction impulse opposes the tangential velocity ``v_t = v_rel - (v_rel.n) n``
    along ``t = v_t/|v_t|``, with ``j_t = min(|v_t| / k_t, mu j_n)`` where ``k_t`` is the
    same effective inverse mass along t (so friction at most stops the slip, Coulomb's
    cone otherwise). Normal and tangential impulses are computed independently from the
    pre-impulse velocity (no coupled 3x3 solve), which is exact for a contact point below
    the centre of an isotropic body. After the impulse the body is translated along n so
    no given point stays below the plane; this position correction can add up to
    ``m |g| depth`` of energy per contact, small for small steps. There is no resting-
    contact solver: a body at rest on the plane rebounds by ``O(g dt^2)`` each step.

    Parameters
    ----------
    point : (3,) a point on the plane, m.
    normal : (3,) normal pointing to the free side (normalized internally).
    restitution : coefficient of restitution e in [0, 1].
    friction : Coulomb friction coefficient mu >= 0.

    Raises
    ------
    ParameterError
        On a non-finite point, a zero or non-finite normal, or e, mu out of range.
    """

    point: tuple[float, float, float] | np.ndarray = (0.0, 0.0, 0.0)
    normal: tuple[float, float, float] | np.ndarray = (0.0, 1.0, 0.0)
    restitution: float = 0.5
    friction: float = 0.3

    def __post_init__(self) -> None:
        object.__setattr__(self, "point", _frozen(_vector(self.point, "point")))
        n = _vector(self.normal, "normal")
        length = float(np.linalg.norm(n))
        if length == 0.0:
            raise ParameterError("normal must be a non-zero 3-vector")
        object.__setattr__(self, "normal", _frozen(n / length))
        for what in ("restitution", "friction"):  # float() of a string named neither
            real_number(getattr(self, what), what)
        e = float(self.restitution)
        if not 0.0 <= e <= 1.0:
            raise ParameterError(f"restitution must lie in [0, 1], got {e}")
        mu = float(self.friction)
        if not (np.isfinite(mu) and mu >= 0.0):
            raise ParameterError(f"friction must be finite and >= 0, got {mu}")
        object.__setattr__(self, "restitution", e)
        object.__setattr__(self, "friction", mu)

    def signed_distances(self, state: RigidState, body_points: np.ndarray) -> np.ndarray:
        """(k,) signed distances of body points to the plane, m (negative below)."""
        x = state.world_points(body_points)
        return (x - self.point) @ self.normal

    def contact(
        self, body: RigidBody, state: RigidState, body_points: np.ndarray
    ) -> Contact | None:
        """The impulse `resolve` would apply, or None if no point is below and approaching.

        Parameters
        ----------
        body : the body's mass properties.
        state : its state.
        body_points : (k,3) candidate contact points in body coordinates, m.

        Returns
        -------
        Contact or None.
        """
        p = _points(body_points, "body_points")
        n = self.normal
        r = p @ state.rotation.T
        depth = (state.position + r - self.point) @ n
        v = state.velocity + np.cross(state.angular_velocity, r)
        vn = v @ n
        hit = np.flatnonzero((depth < 0.0) & (vn < 0.0))
        if hit.size == 0:
            return None
        i = int(hit[np.argmin(depth[hit])])
        ri, vi = r[i], v[i]
        I_inv = body.inertia_world_inv(state)

        def inverse_mass(d: np.ndarray) -> float:
            return 1.0 / body.mass + float(d @ np.cross(I_inv @ np.cross(ri, d), ri))

        jn = -(1.0 + self.restitution) * vn[i] / inverse_mass(n)
        J = jn * n
        vt = vi - vn[i] * n
        speed = float(np.linalg.norm(vt))
        if speed > 0.0 and self.friction > 0.0:
            t = vt / speed
            J = J - min(speed / inverse_mass(t), self.friction * jn) * t
        return Contact(
            index=i,
            point=_frozen(state.position + ri),
            impulse=_frozen(J),
            depth=float(-depth.min()),
        )

    def resolve(self, body: RigidBody, state: RigidState, body_points: np.ndarray) -> RigidState:
        """Apply the contact impulse (if any) and push the body out of the plane.

        Parameters
        ----------
        body : the body's mass properties.
        state : its state, e.g. just after `RigidBody.step`.
        body_points : (k,3) candidate contact points in body coordinates (e.g. the
            surface nodes minus the mass centre), m.

        Returns
        -------
        RigidState with updated velocity, angular velocity and position; time and the
        stored last-step accelerations are unchanged (the impulse is not in them).
        """
        p = _points(body_points, "body_points")
        c = self.contact(body, state, p)
        v, w = state.velocity, state.angular_velocity
        if c is not None:
            r = c.point - state.position
            v = v + c.impulse / body.mass
            w = w + body.inertia_world_inv(state) @ np.cross(r, c.impulse)
        depth = -float(self.signed_distances(state, p).min())
        x = state.position + max(depth, 0.0) * self.normal
        return replace(state, position=x, velocity=v, angular_velocity=w)

"""Contact of a rigid body with static colliders: one projection of its velocity.

The rigid frame of a free-floating body (`nnwarp.sim.floating`) meets the colliders with
the model that keeps an anchored body's nodes out of them (`nnwarp.contact.response`):
the end of the step is projected out, and the velocity is the one that takes the body
there (implicit Euler's v = (x1 - x0) / dt), so a body that rests on a surface keeps a
zero normal velocity instead of hopping. For a rigid body the projection acts on its six
velocities du = (dv, dw), in the metric of its mass matrix M = diag(m Id, I_w):

    min 1/2 du^T M du   subject to   n_j . (dv + dw x r_j) >= b_j   for every contact j,

where contact j is a point found inside a collider at the end pose of the unconstrained
step (signed distance d_j < 0, outward normal n_j, lever arm r_j from the mass centre),
and ``b_j = -d_j / dt`` (the step then ends on the surface). This is the
least-distance problem of Lawson and Hanson (Solving Least Squares Problems, 1974,
ch. 23): with y = M^(1/2) du it is ``min |y|`` subject to ``H y >= b``, solved exactly
by one non-negative least-squares problem of size 7 x k (`scipy.optimize.nnls`); its
multipliers are the normal impulses lambda_j >= 0 (N s), of which at most 7 are
non-zero: the contacts that carry the body.

Friction (Coulomb, each collider's mu) acts at the contacts that carry an impulse: a
tangential impulse f_j with ``|f_j| <= mu lambda_j`` that stops the point's tangential
velocity, found by a few projected Gauss-Seidel sweeps over those few contacts. The
normal projection is then repeated from the new velocity (friction's torque may push
another point in).

The pose follows the velocity change: ``c += dt dv``, ``R = exp(dt [dw]_x) R``, so the
contact points move by ``dt (dv + dw x r_j)``, to first order onto the surfaces.

An impact (a point found inside that met its surface within the step fast enough to
leave it faster than rest_speed: ``-e v_j > rest_speed``) with a restitution e > 0 is
the rebound of a point that met its surface (`_impact`: at the fraction s of the step,
at normal speed v_j, under the step's normal acceleration a_j, from its start state)
and left it at ``-e v_j`` for the time
``t_j = (1 - s) dt`` left: the pose is projected with the bound that ends the point
``-e v_j t_j + a_j t_j^2 / 2`` outside (at least on the surface), and the velocity, in a
second projection from the unconstrained one, with the bound that leaves it at
``max(-e v_j + a_j t_j, 0)``; the other contacts keep ``b_j = -d_j / dt`` in both, and
the impulses reported are the velocity's. A ballistic point's bounce is then exact.
One projection of ``max(-d_j / dt, -(1 + e) vn_j)`` for both (an earlier version)
reflected the end-of-step speed, which holds the approach acceleration after the
touch, and moved the pose with it, turning the body round above the surface: a
restitution of 1 bounced 6 % higher each time. Ending the pose on the surface with
the rebound in the velocity alone kept the energy, but moved a node of the rocking
bunny by 3.7 times its speed times dt (a pop).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import nnls

from nnwarp import compiled
from nnwarp.contact.colliders import Collider
from nnwarp.errors import ParameterError
from nnwarp.nn.rotation import rotations_from_curl
from nnwarp.sim.rigid import RigidBody, RigidState

__all__ = ["RigidContactResult", "find_contacts", "rigid_contact"]

FRICTION_SWEEPS = 20
"""Projected Gauss-Seidel sweeps of normal and friction impulses over the (at most 7)
carrying contacts."""

_jit = compiled.jit(cache=True, nogil=True)

SWEEP_TOL = 1e-12
"""The sweeps stop once one changes no impulse by more than this share of the largest
normal impulse (one carrying contact, the common case, converges in a few sweeps)."""

FRICTION_ROUNDS = 3
"""Most rounds of friction sweeps and the least-distance projection that follows them."""


@dataclass(frozen=True)
class RigidContactResult:
    """What `rigid_contact` found and did.

    Attributes
    ----------
    state : the rigid state after contact.
    rows : (c,) rows of the given points that carry an impulse.
    impulses : (c,3) their world impulses (normal plus friction), N s.
    depth : the deepest penetration of the unconstrained end pose (>= 0), m.
    touching : (t,) rows of the given points found inside a collider or within the
        margin (sorted, unique).
    depths : (t,) their ``margin - d`` (> 0; the largest where near two), m.
    """

    state: RigidState
    rows: np.ndarray
    impulses: np.ndarray
    depth: float
    touching: np.ndarray
    depths: np.ndarray

    @property
    def impulse(self) -> np.ndarray:
        """(3,) the total world impulse, N s."""
        return self.impulses.sum(axis=0)


def find_contacts(
    colliders: Sequence[Collider], x: np.ndarray, margin: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The points inside some collider, or nearer to it than a margin.

    Parameters
    ----------
    colliders : the static colliders.
    x : (k,3) world points, m.
    margin : distance (m, >= 0) within which a point outside counts as well.

    Returns
    -------
    rows : (c,) rows of x near or inside a collider (a row near two appears twice).
    d : (c,) their signed distances (< margin), m.
    n : (c,3) the colliders' outward normals there.
    mu : (c,) the colliders' friction coefficients.
    """
    rows, dist, normal, mu = [], [], [], []
    for collider in colliders:
        cand = np.arange(len(x))
        box = collider.bounds()
        if box is not None:
            cand = cand[np.all((x >= box[0] - margin) & (x <= box[1] + margin), axis=1)]
        if not cand.size:
            continue
        d, n = collider.signed_distance(x[cand])
        hit = d < margin
        rows.append(cand[hit])
        dist.append(d[hit])
        normal.append(n[hit])
        mu.append(np.full(int(hit.sum()), collider.friction))
    if not rows:
        return np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 3)), np.zeros(0)
    return np.concatenate(rows), np.concatenate(dist), np.concatenate(normal), np.concatenate(mu)


def _inverse_sqrt(A: np.ndarray) -> np.ndarray:
    """A^(-1/2) of a symmetric positive definite (3,3) matrix."""
    lam, Q = np.linalg.eigh(A)
    return (Q / np.sqrt(lam)) @ Q.T


def _least_distance(H: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(y (6,), lambda (k,)): ``min |y|`` subject to ``H y >= b`` (H (k,6), b (k,)),
    and its multipliers, by Lawson and Hanson's NNLS (module docstring). No correction
    (y = 0) when the constraints contradict each other (a body pinched between
    colliders), which leaves the nodes' projection to resolve it."""
    k = len(b)
    E = np.vstack([H.T, b[None, :]])
    f = np.zeros(7)
    f[6] = 1.0
    u, _ = nnls(E, f, maxiter=50 * max(k, 7))
    scale = 1.0 - float(b @ u)  # = -(E u - f)[6]
    if scale <= 1e-12:
        return np.zeros(6), np.zeros(k)
    lam = u / scale
    return H.T @ lam, lam


def rigid_contact(
    body: RigidBody,
    state: RigidState,
    points: np.ndarray,
    colliders: Sequence[Collider],
    dt: float,
    restitution: float = 0.0,
    rest_speed: float = 0.0,
    margin: float = 0.0,
    start: RigidState | None = None,
) -> RigidContactResult:
    """Project a rigid body's end-of-step state out of the colliders (module docstring).

    Parameters
    ----------
    body : its mass and inertia.
    state : the rigid state at the end of the unconstrained step.
    points : (k,3) candidate contact points in body coordinates (origin at the mass
        centre, e.g. the deformed surface nodes), m.
    colliders : the static colliders.
    dt : the step, s.
    restitution : coefficient e in [0, 1] of an impact.
    rest_speed : rebound speed (m/s, >= 0; e times the speed at which the point met the
        surface) below which a contact is inelastic, so a resting body does not bounce on
        gravity's ``g dt``.
    margin : points outside a collider but nearer than this (m, >= 0) are contacts too,
        with ``b_j = -d_j / dt < 0`` (the step may close the gap, not cross it; no
        restitution before they touch), and are reported as touching with depth
        ``margin - d_j``.
    start : the rigid state at the start of the step, for the speed at which an impact
        point reached the surface (module docstring); None: the end-of-step speed.

    Returns
    -------
    The state after contact (velocities and pose; time and the step's stored
    accelerations unchanged), the carrying contacts and their impulses.
    """
    if not 0.0 <= restitution <= 1.0:
        raise ParameterError(f"restitution must lie in [0, 1], got {restitution!r}")
    if not (np.isfinite(rest_speed) and rest_speed >= 0.0):
        raise ParameterError(f"rest_speed must be finite and >= 0, got {rest_speed!r}")
    R = state.rotation
    r_all = np.asarray(points, dtype=np.float64) @ R.T
    if not (np.isfinite(margin) and margin >= 0.0):
        raise ParameterError(f"margin must be finite and >= 0, got {margin!r}")
    rows, d, n, mu = find_contacts(colliders, state.position + r_all, margin)
    if not rows.size:
        empty = np.zeros(0, np.int64)
        return RigidContactResult(state, empty, np.zeros((0, 3)), 0.0, empty, np.zeros(0))
    r = r_all[rows]
    rn = np.cross(r, n)
    v, w = state.velocity, state.angular_velocity
    vn = n @ v + rn @ w
    b = -d / dt
    impact = (vn < -rest_speed) & (d < 0)

    m = body.mass
    I_inv = body.inertia_world_inv(state)
    S = _inverse_sqrt(body.inertia_world(state))  # I_w^(-1/2)
    H = np.hstack([n / np.sqrt(m), rn @ S])  # G M^(-1/2), G_j = [n_j, r_j x n_j]
    b_velocity = b  # the velocity's bounds: the pose's, but at a rebound
    if restitution > 0.0 and impact.any():
        speed, left, accel = _impact(start, points, rows, n, d, vn, dt)
        # it met the surface fast enough to leave it faster than rest_speed (a slower
        # rebound is none: the pose and velocity projected apart for it moved a node of
        # the rocking bunny by 2.95 times its speed times dt)
        impact &= restitution * speed < -rest_speed
        if impact.any():  # the pose and the velocity of a rebound that turned in the step
            out = -restitution * speed[impact]  # its normal velocity leaving the surface
            rise = left[impact] * out + 0.5 * accel[impact] * left[impact] ** 2
            b_velocity = b.copy()
            b_velocity[impact] = np.maximum(out + accel[impact] * left[impact], 0.0)
            b_velocity[impact] -= vn[impact]
            b[impact] = np.maximum(b[impact], (rise - d[impact]) / dt)
    du, carry, force = _project(m, I_inv, S, H, v, w, r, n, mu, b)
    dv, dw = du[:3], du[3:]  # the pose's change
    if b_velocity is not b:
        du, carry, force = _project(m, I_inv, S, H, v, w, r, n, mu, b_velocity)
    after = replace(
        state,
        position=state.position + dt * dv,
        rotation=_orthonormal(rotations_from_curl((dt * dw)[None])[0] @ R),
        velocity=v + du[:3],
        angular_velocity=w + du[3:],
    )
    # a row inside two colliders: one row of the result, the impulses summed
    rows_c, inverse = np.unique(rows[carry], return_inverse=True)
    impulses = np.zeros((rows_c.size, 3))
    np.add.at(impulses, inverse, force[carry])
    touching, which = np.unique(rows, return_inverse=True)
    depths = np.zeros(touching.size)
    np.maximum.at(depths, which, margin - d)
    return RigidContactResult(after, rows_c, impulses, max(0.0, float(-d.min())), touching, depths)


def _project(
    m: float,
    I_inv: np.ndarray,
    S: np.ndarray,
    H: np.ndarray,
    v: np.ndarray,
    w: np.ndarray,
    r: np.ndarray,
    n: np.ndarray,
    mu: np.ndarray,
    b: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The least-distance change du (6,) of the velocities with ``G du >= b`` (k,), and
    friction at the contacts that carry the body (module docstring); also those
    contacts' rows (c,) and every contact's impulse (k,3), N s. ``S`` is I_w^(-1/2),
    ``H`` the constraints G M^(-1/2)."""
    G = np.hstack([n, np.cross(r, n)])
    y, lam = _least_distance(H, b)
    du = np.concatenate([y[:3] / np.sqrt(m), S @ y[3:]])
    force = lam[:, None] * n
    carry = np.flatnonzero(lam > 0)
    if carry.size and np.any(mu[carry] > 0):
        friction = np.zeros((len(b), 3))
        for _ in range(FRICTION_ROUNDS):
            du, lam, f = _friction(m, I_inv, v, w, r, n, b, mu, lam, du, carry, friction[carry])
            friction[carry] = f
            y2, lam2 = _least_distance(H, b - G @ du)  # what friction's torque pushed in
            du += np.concatenate([y2[:3] / np.sqrt(m), S @ y2[3:]])
            lam = lam + lam2
            more = np.union1d(carry, np.flatnonzero(lam2 > 0))
            if more.size == carry.size and not lam2.any():
                break
            carry = more
        force = lam[:, None] * n + friction
    return du, carry, force


def _impact(
    start: RigidState | None,
    points: np.ndarray,
    rows: np.ndarray,
    n: np.ndarray,
    d: np.ndarray,
    vn: np.ndarray,
    dt: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """How each contact point (k,) met its surface within the step: the normal velocity
    at the touch (m/s, < 0 approaching), the time left in the step after it (s), and the
    normal acceleration over the step (m/s^2), from the start's normal velocity vn0 and
    the end's vn: ``accel = (vn - vn0) / dt``, the touch at the fraction
    ``s = h / (h - d)`` of the step, ``h = d - dt vn`` the point's distance at the start
    (the pose moved by ``dt v``), the speed there ``vn0 + s (vn - vn0)``. Without
    ``start``: the end's speed, no time left, no acceleration."""
    if start is None:
        return vn, np.zeros_like(vn), np.zeros_like(vn)
    r0 = np.asarray(points, dtype=np.float64)[rows] @ start.rotation.T
    vn0 = n @ start.velocity + np.cross(r0, n) @ start.angular_velocity
    h = d - dt * vn
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.clip(np.where(h - d > 0, h / (h - d), 0.0), 0.0, 1.0)
    return vn0 + s * (vn - vn0), (1.0 - s) * dt, (vn - vn0) / dt


def _friction(
    m: float,
    I_inv: np.ndarray,
    v: np.ndarray,
    w: np.ndarray,
    r: np.ndarray,
    n: np.ndarray,
    b: np.ndarray,
    mu: np.ndarray,
    lam: np.ndarray,
    du: np.ndarray,
    carry: np.ndarray,
    f: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Projected Gauss-Seidel over the carrying contacts, normal and friction rows,
    from the least-distance solution (du (6,), lam (k,)).

    Each sweep visits every carrying contact j: its normal impulse is corrected towards
    ``n_j . (dv + dw x r_j) = b_j`` and kept >= 0; then its tangential impulse f_j
    towards a zero tangential velocity of the point, kept in the disc of radius
    ``mu_j lambda_j``. ``f`` (c,3): the tangential impulses so far, in the order of
    ``carry`` (already in du). Returns (du, lam, f). The sweeps (`_sweeps`, compiled
    where numba is: in numpy they took 10-18 ms a step of the bouncing bunny) stop once
    one changes no impulse by more than `SWEEP_TOL` of the largest.
    """
    lam = np.array(lam, dtype=np.float64)
    f = np.array(f, dtype=np.float64).reshape(-1, 3)
    dv, dw = np.array(du[:3], dtype=np.float64), np.array(du[3:], dtype=np.float64)
    _sweeps(
        float(m),
        np.ascontiguousarray(I_inv, dtype=np.float64),
        np.asarray(v, dtype=np.float64),
        np.asarray(w, dtype=np.float64),
        np.ascontiguousarray(r, dtype=np.float64),
        np.ascontiguousarray(n, dtype=np.float64),
        np.asarray(b, dtype=np.float64),
        np.asarray(mu, dtype=np.float64),
        lam,
        dv,
        dw,
        np.asarray(carry, dtype=np.int64),
        f,
        FRICTION_SWEEPS,
        SWEEP_TOL,
    )
    return np.concatenate([dv, dw]), lam, f


@_jit
def _cross(a0: float, a1: float, a2: float, b0: float, b1: float, b2: float) -> tuple:
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@_jit
def _inverse_mass(m: float, I_inv: np.ndarray, c0: float, c1: float, c2: float) -> float:
    """1/m + c . I_inv c, c = r x a: the inverse effective mass along a at lever arm r."""
    q = c0 * (I_inv[0, 0] * c0 + I_inv[0, 1] * c1 + I_inv[0, 2] * c2)
    q += c1 * (I_inv[1, 0] * c0 + I_inv[1, 1] * c1 + I_inv[1, 2] * c2)
    q += c2 * (I_inv[2, 0] * c0 + I_inv[2, 1] * c1 + I_inv[2, 2] * c2)
    return 1.0 / m + q


@_jit
def _apply(m, I_inv, r, impulse, dv, dw) -> None:  # noqa: ANN001 - a kernel's arrays
    """dv += impulse / m, dw += I_inv (r x impulse), in place."""
    t = _cross(r[0], r[1], r[2], impulse[0], impulse[1], impulse[2])
    for p in range(3):
        dv[p] += impulse[p] / m
        dw[p] += I_inv[p, 0] * t[0] + I_inv[p, 1] * t[1] + I_inv[p, 2] * t[2]


@_jit
def _sweeps(m, I_inv, v, w, r, n, b, mu, lam, dv, dw, carry, f, sweeps, tol) -> None:  # noqa: ANN001
    """`_friction`'s sweeps, in place on lam, dv, dw and f (compiled where numba is)."""
    c = carry.shape[0]
    k_n = np.empty(c)
    rn = np.empty((c, 3))
    for i in range(c):
        j = carry[i]
        t = _cross(r[j, 0], r[j, 1], r[j, 2], n[j, 0], n[j, 1], n[j, 2])
        rn[i, 0], rn[i, 1], rn[i, 2] = t
        k_n[i] = _inverse_mass(m, I_inv, t[0], t[1], t[2])
    step = np.empty(3)
    for _ in range(sweeps):
        change = 0.0  # the largest impulse change of the sweep
        for i in range(c):
            j = carry[i]
            nj = n[j]
            gap = b[j]
            for p in range(3):
                gap -= nj[p] * dv[p] + rn[i, p] * dw[p]
            new = max(0.0, lam[j] + gap / k_n[i])
            change = max(change, abs(new - lam[j]))
            for p in range(3):
                step[p] = (new - lam[j]) * nj[p]
            _apply(m, I_inv, r[j], step, dv, dw)
            lam[j] = new
            x = _cross(w[0] + dw[0], w[1] + dw[1], w[2] + dw[2], r[j, 0], r[j, 1], r[j, 2])
            vp = (v[0] + dv[0] + x[0], v[1] + dv[1] + x[1], v[2] + dv[2] + x[2])
            along = vp[0] * nj[0] + vp[1] * nj[1] + vp[2] * nj[2]
            vt = (vp[0] - along * nj[0], vp[1] - along * nj[1], vp[2] - along * nj[2])
            speed = math.sqrt(vt[0] * vt[0] + vt[1] * vt[1] + vt[2] * vt[2])
            if speed < 1e-14:
                continue
            t = (vt[0] / speed, vt[1] / speed, vt[2] / speed)
            rt = _cross(r[j, 0], r[j, 1], r[j, 2], t[0], t[1], t[2])
            scale = speed / _inverse_mass(m, I_inv, rt[0], rt[1], rt[2])
            trial = (f[i, 0] - scale * t[0], f[i, 1] - scale * t[1], f[i, 2] - scale * t[2])
            along = trial[0] * nj[0] + trial[1] * nj[1] + trial[2] * nj[2]
            trial = (trial[0] - along * nj[0], trial[1] - along * nj[1], trial[2] - along * nj[2])
            cap = mu[j] * lam[j]
            size = math.sqrt(trial[0] * trial[0] + trial[1] * trial[1] + trial[2] * trial[2])
            shrink = cap / size if size > cap else 1.0
            moved = 0.0
            for p in range(3):
                step[p] = shrink * trial[p] - f[i, p]
                moved += step[p] * step[p]
                f[i, p] = shrink * trial[p]
            change = max(change, math.sqrt(moved))
            _apply(m, I_inv, r[j], step, dv, dw)
        largest = 0.0
        for i in range(c):
            largest = max(largest, abs(lam[carry[i]]))
        if change <= tol * max(largest, 1e-300):
            break  # converged: a further sweep changes no impulse beyond round-off


def _orthonormal(R: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt

"""Compiled per-node passes of the substructured step (`nnwarp.substructure.simulate`).

`SubstructuredSimulator.step` spends, around its inner stacked NNWarp step, a pass over
the stacked nodes for each of: the forces into the frames (with the frames' fictitious
accelerations and the carried subtrees' masses), the frame fits root first, the world
placement, the interface loads, and the finite-difference rates. Each is one numba
kernel here, run where numba is installed (`available`); the simulator's numpy path
gives the same results to round-off (tests/substructure/test_simulate.py). Measured on
the authors' dragon (14 domains, one process, loaded machine): the work around the inner
step 5.4 -> 1.35 ms a frame.
"""

from __future__ import annotations

import numpy as np

from nnwarp import compiled

# compiled where numba is installed (the simulator then calls the kernels), else plain
# Python (unused: the simulator takes its numpy path)
_jit = compiled.jit(cache=True, nogil=True, error_model="numpy", fastmath={"contract"})

__all__ = [
    "INTERFACE_RCOND",
    "available",
    "carried_forces",
    "fit_frames",
    "frame_forces",
    "interface_loads",
    "to_world",
]


INTERFACE_RCOND = 1e-10
"""Relative cut-off of the pseudo-inverse of an interface patch's inertia J (both paths)."""


def available() -> bool:
    """Whether the kernels are compiled (numba is importable)."""
    return compiled.available()


@_jit
def frame_forces(
    forces, copy_of, share, interface, bounds, rotation, a, A, B, mass, rest_offset, u, v,
    f_ext, f_local, acc,
):  # fmt: skip
    """`SubstructuredSimulator.local_forces` per stacked node i of frame k (the nodes
    ``bounds[k, 0] <= i < bounds[k, 1]``): ``f_ext_i = share_i forces[copy_of_i]``, the
    frame acceleration ``acc_i = a_k + A_k r_i + B_k v_i`` with
    ``r_i = rest_offset_i + u_i``, and ``f_local_i = R_k^T (f_ext_i + interface_i) - m_i acc_i``
    (all (N,3), written into f_ext, acc and f_local; a (d,3), A, B and rotation (d,3,3)).
    A frame's numbers are read once, into scalars (the stores could alias them), and the
    (N,3) arrays are indexed flat (cheaper addressing)."""
    forces, interface, rest_offset = forces.ravel(), interface.ravel(), rest_offset.ravel()
    u, v, f_ext, f_local, acc = u.ravel(), v.ravel(), f_ext.ravel(), f_local.ravel(), acc.ravel()
    for k in range(len(bounds)):
        R, Ak, Bk = rotation[k], A[k], B[k]
        R00, R01, R02 = R[0, 0], R[0, 1], R[0, 2]
        R10, R11, R12 = R[1, 0], R[1, 1], R[1, 2]
        R20, R21, R22 = R[2, 0], R[2, 1], R[2, 2]
        A00, A01, A02 = Ak[0, 0], Ak[0, 1], Ak[0, 2]
        A10, A11, A12 = Ak[1, 0], Ak[1, 1], Ak[1, 2]
        A20, A21, A22 = Ak[2, 0], Ak[2, 1], Ak[2, 2]
        B00, B01, B02 = Bk[0, 0], Bk[0, 1], Bk[0, 2]
        B10, B11, B12 = Bk[1, 0], Bk[1, 1], Bk[1, 2]
        B20, B21, B22 = Bk[2, 0], Bk[2, 1], Bk[2, 2]
        a0, a1, a2 = a[k, 0], a[k, 1], a[k, 2]
        for i in range(bounds[k, 0], bounds[k, 1]):
            g, s, m, i3 = 3 * copy_of[i], share[i], mass[i], 3 * i
            e0, e1, e2 = forces[g] * s, forces[g + 1] * s, forces[g + 2] * s
            f_ext[i3], f_ext[i3 + 1], f_ext[i3 + 2] = e0, e1, e2
            w0 = e0 + interface[i3]
            w1 = e1 + interface[i3 + 1]
            w2 = e2 + interface[i3 + 2]
            r0 = rest_offset[i3] + u[i3]
            r1 = rest_offset[i3 + 1] + u[i3 + 1]
            r2 = rest_offset[i3 + 2] + u[i3 + 2]
            v0, v1, v2 = v[i3], v[i3 + 1], v[i3 + 2]
            c0 = a0 + (A00 * r0 + A01 * r1 + A02 * r2) + (B00 * v0 + B01 * v1 + B02 * v2)
            c1 = a1 + (A10 * r0 + A11 * r1 + A12 * r2) + (B10 * v0 + B11 * v1 + B12 * v2)
            c2 = a2 + (A20 * r0 + A21 * r1 + A22 * r2) + (B20 * v0 + B21 * v1 + B22 * v2)
            acc[i3], acc[i3 + 1], acc[i3 + 2] = c0, c1, c2
            f_local[i3] = (w0 * R00 + w1 * R10 + w2 * R20) - m * c0
            f_local[i3 + 1] = (w0 * R01 + w1 * R11 + w2 * R21) - m * c1
            f_local[i3 + 2] = (w0 * R02 + w1 * R12 + w2 * R22) - m * c2


@_jit
def carried_forces(acc, nodes, offsets, T, M6, f_local):
    """The carried masses' share of `SubstructuredSimulator.local_forces`: per carried child
    i, on its parent's copies ``nodes[offsets[i]:offsets[i + 1]]`` (j of them),
    ``f_local -= T_i^T M6_i T_i acc`` with T_i (6,3j) the columns ``3 offsets[i]`` to
    ``3 offsets[i + 1]`` of T (6,3J) and M6_i (6,6) of M6 (c,6,6); acc, f_local (N,3)."""
    y = np.empty(6)
    for i in range(len(offsets) - 1):
        lo, hi = offsets[i], offsets[i + 1]
        y[:] = 0.0
        for j in range(lo, hi):
            n = nodes[j]
            for c in range(3):
                a = acc[n, c]
                for r in range(6):
                    y[r] += T[r, 3 * j + c] * a
        z = M6[i] @ y
        for j in range(lo, hi):
            n = nodes[j]
            for c in range(3):
                t = 0.0
                for r in range(6):
                    t += T[r, 3 * j + c] * z[r]
                f_local[n, c] -= t


@_jit
def to_world(x_local, bounds, rotation, origin, owner_copy, X, x, u):
    """`SubstructuredSimulator.place`'s last pass: stacked node i of frame k (the nodes
    ``bounds[k, 0] <= i < bounds[k, 1]``) at ``x_i = origin_k + R_k x_local_i`` (N,3), and
    mesh node g displaced by ``u_g = x[owner_copy_g] - X_g`` (n,3); written into x, u."""
    for k in range(len(bounds)):
        R = rotation[k]
        R00, R01, R02 = R[0, 0], R[0, 1], R[0, 2]
        R10, R11, R12 = R[1, 0], R[1, 1], R[1, 2]
        R20, R21, R22 = R[2, 0], R[2, 1], R[2, 2]
        o0, o1, o2 = origin[k, 0], origin[k, 1], origin[k, 2]
        for i in range(bounds[k, 0], bounds[k, 1]):
            p0, p1, p2 = x_local[i, 0], x_local[i, 1], x_local[i, 2]
            x[i, 0] = o0 + (R00 * p0 + R01 * p1 + R02 * p2)
            x[i, 1] = o1 + (R10 * p0 + R11 * p1 + R12 * p2)
            x[i, 2] = o2 + (R20 * p0 + R21 * p1 + R22 * p2)
    for g in range(len(owner_copy)):
        j = owner_copy[g]
        u[g, 0] = x[j, 0] - X[g, 0]
        u[g, 1] = x[j, 1] - X[g, 1]
        u[g, 2] = x[j, 2] - X[g, 2]


@_jit
def fit_frames(x_local, children, parent, nodes, G, offsets, rotation, origin):
    """`SubstructuredSimulator.place`'s frames: child ``children[i]`` (root first) fitted
    to its patch ``nodes[offsets[i]:offsets[i + 1]]`` of its parent ``parent[i]``, placed
    in the world at ``Q = o_p + R_p x_local`` (`InterfaceFit`: ``A = (G Q)^T``, its
    rotation by `polar_rotation`'s SVD, the origin the mean of Q); rotation (d,3,3) and
    origin (d,3) hold the root's frame and get the children's."""
    GQ = np.empty((3, 3))
    for i in range(len(children)):
        k, p = children[i], parent[i]
        GQ[:] = 0.0
        s0 = s1 = s2 = 0.0
        for j in range(offsets[i], offsets[i + 1]):
            n = nodes[j]
            p0, p1, p2 = x_local[n, 0], x_local[n, 1], x_local[n, 2]
            q0 = origin[p, 0] + (
                rotation[p, 0, 0] * p0 + rotation[p, 0, 1] * p1 + rotation[p, 0, 2] * p2
            )
            q1 = origin[p, 1] + (
                rotation[p, 1, 0] * p0 + rotation[p, 1, 1] * p1 + rotation[p, 1, 2] * p2
            )
            q2 = origin[p, 2] + (
                rotation[p, 2, 0] * p0 + rotation[p, 2, 1] * p1 + rotation[p, 2, 2] * p2
            )
            for a in range(3):
                g = G[j, a]
                GQ[a, 0] += g * q0
                GQ[a, 1] += g * q1
                GQ[a, 2] += g * q2
            s0 += q0
            s1 += q1
            s2 += q2
        size = offsets[i + 1] - offsets[i]
        origin[k, 0], origin[k, 1], origin[k, 2] = s0 / size, s1 / size, s2 / size
        U, _, Vt = np.linalg.svd(GQ.T.copy())
        sign = np.sign(np.linalg.det(U @ Vt))
        if sign == 0.0:
            sign = 1.0
        U[:, 2] *= sign
        rotation[k] = U @ Vt


@_jit
def interface_loads(forces, x, bounds, order, parent, children, nodes, offsets, w, out):
    """`SubstructuredSimulator.interface_forces`: the (N,3) forces' resultant F and moment M
    (about the world origin) per domain k (the stacked nodes ``bounds[k, 0] <= i <
    bounds[k, 1]``), summed over subtrees (``order`` root first, ``parent`` (d,), -1 for
    the root), and each child's ``children[i]`` rigid patch load on its parent's copies
    ``nodes[offsets[i]:offsets[i + 1]]`` with weights w (summing to 1), added into out
    (N,3)."""
    d = len(order)
    F, M = np.zeros((d, 3)), np.zeros((d, 3))
    for k in range(d):
        F0 = F1 = F2 = M0 = M1 = M2 = 0.0
        for i in range(bounds[k, 0], bounds[k, 1]):
            f0, f1, f2 = forces[i, 0], forces[i, 1], forces[i, 2]
            p0, p1, p2 = x[i, 0], x[i, 1], x[i, 2]
            F0 += f0
            F1 += f1
            F2 += f2
            M0 += p1 * f2 - p2 * f1
            M1 += p2 * f0 - p0 * f2
            M2 += p0 * f1 - p1 * f0
        F[k, 0], F[k, 1], F[k, 2] = F0, F1, F2
        M[k, 0], M[k, 1], M[k, 2] = M0, M1, M2
    for i in range(d - 1, -1, -1):
        k = order[i]
        if parent[k] >= 0:
            F[parent[k]] += F[k]
            M[parent[k]] += M[k]
    J = np.empty((3, 3))
    for i in range(len(children)):
        k, lo, hi = children[i], offsets[i], offsets[i + 1]
        c0 = c1 = c2 = 0.0
        for j in range(lo, hi):
            n = nodes[j]
            c0 += w[j] * x[n, 0]
            c1 += w[j] * x[n, 1]
            c2 += w[j] * x[n, 2]
        F0, F1, F2 = F[k, 0], F[k, 1], F[k, 2]
        t0 = M[k, 0] - (c1 * F2 - c2 * F1)
        t1 = M[k, 1] - (c2 * F0 - c0 * F2)
        t2 = M[k, 2] - (c0 * F1 - c1 * F0)
        J[:] = 0.0
        for j in range(lo, hi):
            n = nodes[j]
            r0, r1, r2 = x[n, 0] - c0, x[n, 1] - c1, x[n, 2] - c2
            rr = r0 * r0 + r1 * r1 + r2 * r2
            J[0, 0] += w[j] * (rr - r0 * r0)
            J[1, 1] += w[j] * (rr - r1 * r1)
            J[2, 2] += w[j] * (rr - r2 * r2)
            J[0, 1] -= w[j] * r0 * r1
            J[0, 2] -= w[j] * r0 * r2
            J[1, 2] -= w[j] * r1 * r2
        J[1, 0], J[2, 0], J[2, 1] = J[0, 1], J[0, 2], J[1, 2]
        Ji = np.linalg.pinv(J, INTERFACE_RCOND)
        o0 = Ji[0, 0] * t0 + Ji[0, 1] * t1 + Ji[0, 2] * t2
        o1 = Ji[1, 0] * t0 + Ji[1, 1] * t1 + Ji[1, 2] * t2
        o2 = Ji[2, 0] * t0 + Ji[2, 1] * t1 + Ji[2, 2] * t2
        for j in range(lo, hi):
            n = nodes[j]
            r0, r1, r2 = x[n, 0] - c0, x[n, 1] - c1, x[n, 2] - c2
            out[n, 0] += w[j] * (F0 + (o1 * r2 - o2 * r1))
            out[n, 1] += w[j] * (F1 + (o2 * r0 - o0 * r2))
            out[n, 2] += w[j] * (F2 + (o0 * r1 - o1 * r0))

"""Fused per-node kernels of the NNWarp step, compiled with numba (optional).

The numpy path of a step makes a dozen passes over the nodes with (n,3) and (n,3,3)
temporaries: the curl (a sparse (3n,3n) product), the force rotation, the 7 features
and the alignment Q, the two clamped net batches (2n rows), the guard's range check and
the warp back. Here the same arithmetic touches each node once:

- `curl`: ``w_i = sum_j k_ij x a_j`` over node i's edge neighbours and itself. The
  curl operator W of `nnwarp.nn.rotation.GradientOperator` is made of skew 3x3 node
  blocks ``W_ij = [k_ij]_x`` (``W_ij v = 0.5 c_ij x v``), so three numbers per block
  replace W's nine entries (a third of the memory read of the sparse product);
- `rotate_by_curl`: Rodrigues' ``exp(+-[w_i]_x) f_i``, the same Taylor branch as
  `nnwarp.nn.rotation.rotate_by_curl`;
- `FusedWarp`: per node, the curl, the features and the alignment Q
  (`nnwarp.nn.features.node_features` with every degenerate branch), which features
  leave the coverage box (one bit each, for `nnwarp.sim.guard.CoverageGuard`), the
  clamped inputs x and x_0; then, over a block of `BLOCK` nodes at once, the net at x
  and at x_0 (both batches of `nnwarp.nn.warp.WarpFrame.correction`), its loops running
  along the nodes so that they vectorize; then per node the relative output scale and
  the warp back ``a_i + r_i Q_i^T y_i``. A block's scratch stays in L1.

The kernels are compiled with ``error_model="numpy"`` (a division by zero gives inf
instead of raising, which is what lets the loops vectorize) and ``fastmath={"contract"}``
(multiply-adds fused: round-off only).

The net runs in the precision asked for, and libm's scalar tanh (which would cost more
than the whole net) is replaced by arithmetic that vectorizes. In float64:
``tanh x = 1 - 2 / (e^{2|x|} + 1)`` with ``e^{2|x|} = (e^{|x|/32})^64`` and e^t by its
Taylor polynomial through t^14 (`_tanh_exp`, absolute error below 1e-14); the poses then
equal the numpy path's to about 1e-14 relative. In float32: ``x P(x^2) / Q(x^2)`` with P
and Q of degree 4 in x^2 (`TANH_P`, `TANH_Q`), fitted here by Lawson-weighted linear
least squares of the relative error on [0, 9] (where float32's tanh reaches 1): relative
error 2e-8 in exact arithmetic, 4e-7 evaluated in float32 (numpy's float32 tanh: 6e-8);
the poses differ from numpy's float32 path by 2-6e-7 relative and the correction u - a
is as far from float64's as numpy's float32 correction is (about 1e-5; measured in
tests/nn/test_fused.py).

numba's threads can split the blocks (``FusedWarp(parallel=True)``). Whether that is
faster depends on the machine's load, not on the code: on a quiet 2-core machine two
threads halve the warp (dragon 3.4 -> 1.7 ms), while on a busy one a thread waiting for
a core made it three times slower. So by default (``parallel="auto"``, `PARALLEL`) a
`KernelChoice` times both kernels on the frames themselves, in turn, keeps the faster,
and probes again every `KernelChoice.every` calls, so a change of load is followed. The
two kernels give the same numbers bit for bit (each node is computed the same way).

numba is an optional dependency (the ``fast`` extra): `available()` says whether the
kernels run compiled; `nnwarp.sim.nnwarp.NNWarpSimulator` uses them when it does and
keeps the numpy path otherwise.
"""

from __future__ import annotations

import math
import time

import numpy as np
import scipy.sparse as sp

from nnwarp import compiled
from nnwarp.compiled import numba
from nnwarp.errors import ParameterError
from nnwarp.kernel_choice import KernelChoice
from nnwarp.nn.features import N_FEATURES, ZERO_TOL
from nnwarp.nn.mlp import MLP
from nnwarp.nn.rotation import RODRIGUES_TAYLOR_ANGLE
from nnwarp.nn.warp import RELATIVE_FLOOR, WarpFrame, relative_outputs

_options = dict(cache=True, nogil=True, error_model="numpy", fastmath={"contract"})
_jit = compiled.jit(**_options)
_jit_parallel = compiled.jit(parallel=True, **_options)
_prange = compiled.prange

__all__ = ["CurlStencil", "FusedWarp", "KernelChoice", "available", "curl", "rotate_by_curl"]

BLOCK = 128
"""Nodes per block of the fused warp: both net batches of a block run column-wise over
its nodes (scratch of 16 x 128 floats per layer stays in L1)."""

PARALLEL: bool | str = "auto"
"""Whether `FusedWarp` splits its nodes over numba's threads by default: True, False or
"auto" (the faster, timed on the frames by `KernelChoice`)."""

TANH_CLAMP = 9.0
"""|x| beyond which the float32 rational tanh returns +-1 (float32's tanh(9) rounds to 1)."""

TANH_P = (
    0.9999999795814759,
    0.13380985049307656,
    0.0034955393437721733,
    2.060826809554021e-05,
    1.335353269626971e-08,
)
"""Numerator coefficients of the float32 tanh, ``P(s) = sum_k TANH_P[k] s^k``, s = x^2."""

TANH_Q = (
    1.0,
    0.4671430068827933,
    0.025876797962323936,
    0.00032855543964053076,
    7.776095396656857e-07,
)
"""Denominator coefficients of the float32 tanh, ``Q(s) = sum_k TANH_Q[k] s^k``."""

TANH_CLAMP_64 = 19.0
"""|x| beyond which the float64 tanh returns +-1 (tanh(19) rounds to 1 in float64)."""

_EXP_TAYLOR = np.array([1.0 / math.factorial(q) for q in range(15)])

# Activation codes of the kernels: tanh in float64 (`_tanh_exp`), the rational tanh
# (float32), relu.
_TANH, _TANH_RATIONAL, _RELU = 0, 1, 2


def available() -> bool:
    """Whether numba is installed, so that the kernels of this module run compiled."""
    return compiled.available()


# -- kernels -----------------------------------------------------------------------


@_jit
def _curl_node(
    i: int, indptr: np.ndarray, indices: np.ndarray, k: np.ndarray, a: np.ndarray
) -> tuple[float, float, float]:
    """w_i = sum over node i's blocks of k_ij x a_j."""
    w0 = 0.0
    w1 = 0.0
    w2 = 0.0
    for p in range(indptr[i], indptr[i + 1]):
        j = indices[p]
        k0, k1, k2 = k[p, 0], k[p, 1], k[p, 2]
        a0, a1, a2 = a[j, 0], a[j, 1], a[j, 2]
        w0 += k1 * a2 - k2 * a1
        w1 += k2 * a0 - k0 * a2
        w2 += k0 * a1 - k1 * a0
    return w0, w1, w2


@_jit
def _curl_kernel(
    indptr: np.ndarray, indices: np.ndarray, k: np.ndarray, a: np.ndarray, out: np.ndarray
) -> None:
    for i in range(out.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = _curl_node(i, indptr, indices, k, a)


@_jit
def _rotate_node(
    i: int, w: np.ndarray, f: np.ndarray, sign: float, taylor: float, out: np.ndarray
) -> None:
    """out_i = exp(sign [w_i]_x) f_i (Rodrigues)."""
    w0, w1, w2 = w[i, 0], w[i, 1], w[i, 2]
    f0, f1, f2 = f[i, 0], f[i, 1], f[i, 2]
    t2 = w0 * w0 + w1 * w1 + w2 * w2
    t = math.sqrt(t2)
    if t < taylor:
        A = 1.0 - t2 / 6.0 + t2 * t2 / 120.0
        B = 0.5 - t2 / 24.0 + t2 * t2 / 720.0
    else:
        A = math.sin(t) / t
        half = math.sin(0.5 * t) / (0.5 * t)
        B = 0.5 * half * half
    A *= sign
    c0 = w1 * f2 - w2 * f1
    c1 = w2 * f0 - w0 * f2
    c2 = w0 * f1 - w1 * f0
    out[i, 0] = f0 + A * c0 + B * (w1 * c2 - w2 * c1)
    out[i, 1] = f1 + A * c1 + B * (w2 * c0 - w0 * c2)
    out[i, 2] = f2 + A * c2 + B * (w0 * c1 - w1 * c0)


@_jit
def _rotate_kernel(
    w: np.ndarray, f: np.ndarray, sign: float, taylor: float, out: np.ndarray
) -> None:
    for i in range(w.shape[0]):
        _rotate_node(i, w, f, sign, taylor, out)


@_jit_parallel
def _rotate_kernel_parallel(
    w: np.ndarray, f: np.ndarray, sign: float, taylor: float, out: np.ndarray
) -> None:
    """`_rotate_kernel` with the nodes split over numba's threads (the same numbers)."""
    for i in _prange(w.shape[0]):
        _rotate_node(i, w, f, sign, taylor, out)


@_jit
def _tanh_exp(v: float) -> float:
    """tanh(v) = 1 - 2 / (e^{2|v|} + 1) in float64, with e^{2|v|} = (e^{|v|/32})^64 and
    e^t by its Taylor polynomial through t^14 (|t| <= 19/32, truncation below 4e-16):
    pure arithmetic, so the loops over it vectorize; absolute error below 1e-14."""
    x = min(max(v, -TANH_CLAMP_64), TANH_CLAMP_64)
    t = abs(x) * (1.0 / 32.0)
    e = _EXP_TAYLOR[14]
    for q in range(13, -1, -1):
        e = e * t + _EXP_TAYLOR[q]
    for _ in range(6):
        e = e * e
    r = 1.0 - 2.0 / (e + 1.0)
    return r if x >= 0.0 else -r


@_jit
def _mlp_block(
    X: np.ndarray,
    m: int,
    wflat: np.ndarray,
    woff: np.ndarray,
    bflat: np.ndarray,
    boff: np.ndarray,
    dims: np.ndarray,
    act: int,
    coef: np.ndarray,
    H: np.ndarray,
    G: np.ndarray,
    out: np.ndarray,
) -> None:
    """Columns 0..m-1 of X (dims[0], B) through the folded layers into out (dims[-1], B);
    H, G: (widest layer, B) scratch; all in the net's dtype. The loops run along the
    columns (nodes), so they vectorize."""
    layers = dims.shape[0] - 1
    for q in range(dims[0]):
        for b in range(m):
            H[q, b] = X[q, b]
    for layer in range(layers):
        n_in, n_out = dims[layer], dims[layer + 1]
        wo, bo = woff[layer], boff[layer]
        dst = out if layer == layers - 1 else G
        for j in range(n_out):
            bj = bflat[bo + j]
            for b in range(m):
                dst[j, b] = bj
            for q in range(n_in):
                wqj = wflat[wo + q * n_out + j]
                for b in range(m):
                    dst[j, b] += wqj * H[q, b]
        if layer == layers - 1:
            break
        if act == _TANH:
            for j in range(n_out):
                for b in range(m):
                    H[j, b] = _tanh_exp(G[j, b])
        elif act == _TANH_RATIONAL:
            top = coef[10]
            p0, p1, p2, p3, p4 = coef[0], coef[1], coef[2], coef[3], coef[4]
            q0, q1, q2, q3, q4 = coef[5], coef[6], coef[7], coef[8], coef[9]
            for j in range(n_out):
                for b in range(m):
                    v = min(max(G[j, b], -top), top)
                    s = v * v
                    num = (((p4 * s + p3) * s + p2) * s + p1) * s + p0
                    den = (((q4 * s + q3) * s + q2) * s + q1) * s + q0
                    H[j, b] = v * num / den
        else:
            for j in range(n_out):
                for b in range(m):
                    v = G[j, b]
                    H[j, b] = v if v > 0.0 else 0.0 * v


@_jit
def _onto_y(d0: float, d1: float, d2: float, Q: np.ndarray) -> None:
    """Q (3,3) = the minimal rotation taking the unit vector d onto +y
    (`nnwarp.nn.features._rotation_onto_y`, with its axis-angle branch near -y)."""
    c = d1
    if c >= -0.9:
        vx, vz = -d2, d0
        inv = 1.0 / max(1.0 + c, 1e-300)
        Q[0, 0], Q[0, 1], Q[0, 2] = c + vx * vx * inv, -vz, vx * vz * inv
        Q[1, 0], Q[1, 1], Q[1, 2] = vz, c, -vx
        Q[2, 0], Q[2, 1], Q[2, 2] = vx * vz * inv, vx, c + vz * vz * inv
        return
    k0, k2 = -d2, d0
    s = math.sqrt(k0 * k0 + k2 * k2)
    if s <= 1e-15:
        x0, x1, x2 = 0.0, 0.0, 1.0
        angle = 0.0 if c > 0 else math.pi
    else:
        x0, x1, x2 = k0 / s, 0.0, k2 / s
        angle = math.atan2(s, c)
    sn, cs = math.sin(angle), 1.0 - math.cos(angle)
    # I + sin K + (1 - cos) K^2 with K = [x]_x, K^2 = x x^T - |x|^2 I
    n2 = x0 * x0 + x1 * x1 + x2 * x2
    Q[0, 0] = 1.0 + cs * (x0 * x0 - n2)
    Q[0, 1] = -sn * x2 + cs * x0 * x1
    Q[0, 2] = sn * x1 + cs * x0 * x2
    Q[1, 0] = sn * x2 + cs * x1 * x0
    Q[1, 1] = 1.0 + cs * (x1 * x1 - n2)
    Q[1, 2] = -sn * x0 + cs * x1 * x2
    Q[2, 0] = -sn * x1 + cs * x2 * x0
    Q[2, 1] = sn * x0 + cs * x2 * x1
    Q[2, 2] = 1.0 + cs * (x2 * x2 - n2)


@_jit
def _warp_block(
    start: int,
    m: int,
    indptr: np.ndarray,
    indices: np.ndarray,
    k: np.ndarray,
    a: np.ndarray,
    radius: np.ndarray,
    static: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    clamp: bool,
    check: bool,
    net: tuple,
    tol: float,
    scratch: tuple,
    forces: np.ndarray,
    rotated: np.ndarray,
    u: np.ndarray,
    w: np.ndarray,
    flags: np.ndarray,
) -> None:
    """Nodes start .. start+m-1: per node the curl (and, for ``forces`` (n,3) not empty,
    ``rotated_i = exp(-[w_i]_x) forces_i``), features, Q and flags, then both net batches
    over the block, then per node the correction and the warp back."""
    wflat, woff, bflat, boff, dims, act, coef, relative, floor = net
    X1, X0, H, G, Y1, Y0, Qb, NA, XF = scratch
    n_feat = dims[0]
    for b in range(m):
        i = start + b
        w0, w1, w2 = _curl_node(i, indptr, indices, k, a)
        w[i, 0], w[i, 1], w[i, 2] = w0, w1, w2
        if forces.shape[0] != 0:  # the load rotated back at this pose (`rotate_by_curl`)
            _rotate_node(i, w, forces, -1.0, RODRIGUES_TAYLOR_ANGLE, rotated)
        r = radius[i]
        inv = 1.0 / r
        s0, s1, s2 = a[i, 0] * inv, a[i, 1] * inv, a[i, 2] * inv
        # kinematic features (`kinematic_features`)
        na = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
        nw = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
        angle = 0.0
        if na > tol and nw > tol:
            cx = s1 * w2 - s2 * w1
            cy = s2 * w0 - s0 * w2
            cz = s0 * w1 - s1 * w0
            angle = math.atan2(math.sqrt(cx * cx + cy * cy + cz * cz), s0 * w0 + s1 * w1 + s2 * w2)
        NA[b] = na
        XF[0], XF[1], XF[2] = na, nw, angle
        for q in range(3, n_feat):
            XF[q] = static[i, q - 3]
        bits = 0
        for q in range(n_feat):
            xq = XF[q]
            if check and (xq < lo[q] or xq > hi[q]):
                bits |= 1 << q
            x0q = 0.0 if q < 2 else xq
            if clamp:
                xq = min(max(xq, lo[q]), hi[q])
                x0q = min(max(x0q, lo[q]), hi[q])
            X1[q, b] = xq
            X0[q, b] = x0q
        flags[i] = bits
        # the alignment (`alignment_rotations`)
        lost = False
        if na > tol:
            inv = 1.0 / na
            d0, d1, d2 = s0 * inv, s1 * inv, s2 * inv
        elif nw > tol:
            inv = 1.0 / nw
            d0, d1, d2 = w0 * inv, w1 * inv, w2 * inv
        else:
            d0, d1, d2 = 0.0, 1.0, 0.0
            lost = True
        wd = w0 * d0 + w1 * d1 + w2 * d2
        p0, p1, p2 = w0 - wd * d0, w1 - wd * d1, w2 - wd * d2
        wd = p0 * d0 + p1 * d1 + p2 * d2  # twice, as `alignment_rotations`
        p0, p1, p2 = p0 - wd * d0, p1 - wd * d1, p2 - wd * d2
        rr = math.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
        Q = Qb[b]
        if rr > tol * max(nw, 1.0):
            inv = -1.0 / rr
            e0, e1, e2 = p0 * inv, p1 * inv, p2 * inv
            Q[0, 0], Q[0, 1], Q[0, 2] = e0, e1, e2
            Q[1, 0], Q[1, 1], Q[1, 2] = d0, d1, d2
            Q[2, 0] = e1 * d2 - e2 * d1
            Q[2, 1] = e2 * d0 - e0 * d2
            Q[2, 2] = e0 * d1 - e1 * d0
        elif lost:
            for p in range(3):
                for q in range(3):
                    Q[p, q] = 1.0 if p == q else 0.0
        else:
            _onto_y(d0, d1, d2, Q)
    # the zero-consistent correction (`WarpFrame.correction`): g(x) - g(x_0)
    _mlp_block(X1, m, wflat, woff, bflat, boff, dims, act, coef, H, G, Y1)
    _mlp_block(X0, m, wflat, woff, bflat, boff, dims, act, coef, H, G, Y0)
    for b in range(m):
        i = start + b
        r = radius[i]
        Q = Qb[b]
        scale = max(NA[b], floor) if relative else 1.0
        y0 = Y1[0, b] - Y0[0, b]
        y1 = Y1[1, b] - Y0[1, b]
        y2 = Y1[2, b] - Y0[2, b]
        if relative:  # in the net's dtype, as numpy's in-place product
            Y1[0, b], Y1[1, b], Y1[2, b] = y0 * scale, y1 * scale, y2 * scale
        else:
            Y1[0, b], Y1[1, b], Y1[2, b] = y0, y1, y2
        y0, y1, y2 = Y1[0, b], Y1[1, b], Y1[2, b]
        # the warp back a + r Q^T y
        for c in range(3):
            u[i, c] = a[i, c] + r * (Q[0, c] * y0 + Q[1, c] * y1 + Q[2, c] * y2)


@_jit
def _scratch(width: int, dtype_of: np.ndarray) -> tuple:
    """Per-block scratch: X1, X0, H, G, Y1, Y0 (width, BLOCK) in the dtype of
    `dtype_of`; Q (BLOCK,3,3), |a|/r (BLOCK,) and one node's inputs (width,) in float64."""
    dt = dtype_of.dtype
    return (
        np.empty((width, BLOCK), dtype=dt),
        np.empty((width, BLOCK), dtype=dt),
        np.empty((width, BLOCK), dtype=dt),
        np.empty((width, BLOCK), dtype=dt),
        np.empty((width, BLOCK), dtype=dt),
        np.empty((width, BLOCK), dtype=dt),
        np.empty((BLOCK, 3, 3)),
        np.empty(BLOCK),
        np.empty(width),
    )


@_jit
def _warp_blocks(
    first: int,
    last: int,
    indptr: np.ndarray,
    indices: np.ndarray,
    k: np.ndarray,
    a: np.ndarray,
    radius: np.ndarray,
    static: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    clamp: bool,
    check: bool,
    net: tuple,
    tol: float,
    forces: np.ndarray,
    rotated: np.ndarray,
    u: np.ndarray,
    w: np.ndarray,
    flags: np.ndarray,
) -> None:
    """Blocks first .. last-1 of `BLOCK` nodes, with a scratch of their own."""
    scratch = _scratch(net[4].max(), net[0])  # as wide as the widest layer
    n = a.shape[0]
    for blk in range(first, last):
        start = blk * BLOCK
        _warp_block(
            start, min(BLOCK, n - start), indptr, indices, k, a, radius, static, lo, hi,
            clamp, check, net, tol, scratch, forces, rotated, u, w, flags,
        )  # fmt: skip


@_jit
def _warp_kernel(
    indptr: np.ndarray,
    indices: np.ndarray,
    k: np.ndarray,
    a: np.ndarray,
    radius: np.ndarray,
    static: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    clamp: bool,
    check: bool,
    net: tuple,
    tol: float,
    forces: np.ndarray,
    rotated: np.ndarray,
    u: np.ndarray,
    w: np.ndarray,
    flags: np.ndarray,
) -> None:
    nb = (a.shape[0] + BLOCK - 1) // BLOCK
    _warp_blocks(
        0, nb, indptr, indices, k, a, radius, static, lo, hi, clamp, check, net, tol,
        forces, rotated, u, w, flags,
    )  # fmt: skip


@_jit_parallel
def _warp_kernel_parallel(
    indptr: np.ndarray,
    indices: np.ndarray,
    k: np.ndarray,
    a: np.ndarray,
    radius: np.ndarray,
    static: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    clamp: bool,
    check: bool,
    net: tuple,
    tol: float,
    forces: np.ndarray,
    rotated: np.ndarray,
    u: np.ndarray,
    w: np.ndarray,
    flags: np.ndarray,
    threads: int,
) -> None:
    """`_warp_kernel` with the blocks split over ``threads`` chunks (one scratch each)."""
    nb = (a.shape[0] + BLOCK - 1) // BLOCK
    chunks = min(threads, nb)
    for c in _prange(chunks):
        _warp_blocks(
            c * nb // chunks,
            (c + 1) * nb // chunks,
            indptr,
            indices,
            k,
            a,
            radius,
            static,
            lo,
            hi,
            clamp,
            check,
            net,
            tol,
            forces,
            rotated,
            u,
            w,
            flags,
        )


# -- the operators ------------------------------------------------------------------


class CurlStencil:
    """The curl operator W of `GradientOperator` as one skew vector per node block.

    Parameters
    ----------
    W : (3n,3n) sparse curl matrix (`GradientOperator.W`), whose 3x3 node blocks are
        skew, ``W_ij v = k_ij x v``.

    Attributes
    ----------
    indptr : (n+1,) int64 block-row pointers; indices : (b,) int64 block columns;
    k : (b,3) float64 skew vectors of the blocks.

    Raises
    ------
    ParameterError
        If W is not (3n,3n) or a block is not skew.
    """

    def __init__(self, W: sp.spmatrix) -> None:
        rows, cols = W.shape
        if rows != cols or rows % 3:
            raise ParameterError(f"the curl matrix W must be (3n, 3n), got {W.shape}")
        B = sp.bsr_matrix(W, blocksize=(3, 3))
        B.sort_indices()
        blocks = B.data
        skew_error = float(np.abs(blocks + blocks.transpose(0, 2, 1)).max(initial=0.0))
        if skew_error > 1e-12 * float(np.abs(blocks).max(initial=1.0)):
            raise ParameterError(
                "the curl matrix W has a node block that is not skew"
                f" (|B + B^T| = {skew_error:.3g})"
            )
        self.n_nodes = rows // 3
        self.indptr = np.ascontiguousarray(B.indptr, dtype=np.int64)
        self.indices = np.ascontiguousarray(B.indices, dtype=np.int64)
        self.k = np.ascontiguousarray(
            np.stack([blocks[:, 2, 1], blocks[:, 0, 2], blocks[:, 1, 0]], axis=1)
        )


def _nodal(v: np.ndarray, n: int, what: str) -> np.ndarray:
    v = np.ascontiguousarray(v, dtype=np.float64)
    if v.shape != (n, 3):
        raise ParameterError(f"{what} must have shape ({n}, 3), got {v.shape}")
    return v


def curl(stencil: CurlStencil, a: np.ndarray) -> np.ndarray:
    """(n,3) per-node curls w_i of the displacement a (n,3) (`GradientOperator.curl`)."""
    a = _nodal(a, stencil.n_nodes, "displacement a")
    out = np.empty_like(a)
    _curl_kernel(stencil.indptr, stencil.indices, stencil.k, a, out)
    return out


def rotate_by_curl(
    w: np.ndarray, f: np.ndarray, transpose: bool = False, parallel: bool = False
) -> np.ndarray:
    """(n,3) ``exp([w_i]_x) f_i`` (``transpose``: ``exp(-[w_i]_x) f_i``) for w, f (n,3);
    `nnwarp.nn.rotation.rotate_by_curl` in one pass (``parallel``: on numba's threads,
    the same numbers)."""
    w = np.ascontiguousarray(w, dtype=np.float64)
    if w.ndim != 2 or w.shape[1] != 3:
        raise ParameterError(f"rotation vectors w must have shape (n, 3), got {w.shape}")
    f = _nodal(f, len(w), "vectors f")
    out = np.empty_like(f)
    kernel = _rotate_kernel_parallel if parallel else _rotate_kernel
    kernel(w, f, -1.0 if transpose else 1.0, RODRIGUES_TAYLOR_ANGLE, out)
    return out


class FusedWarp:
    """NNWarp's per-node warp of one frame and net in one pass over the nodes.

    Parameters
    ----------
    frame : the `WarpFrame` (its curl operator and length scale r, a float or (n,1)).
    net : the 7 -> 3 network (its folded layers are copied in ``dtype``).
    dtype : np.float32 or np.float64, the net's precision.
    parallel : split the nodes over numba's threads: True, False, or "auto" (the faster
        of the two, timed on the calls by a `KernelChoice`); default `PARALLEL`.

    Raises
    ------
    ParameterError
        On a net that is not 7 -> 3, an activation the kernel lacks, or another dtype.
    """

    def __init__(
        self,
        frame: WarpFrame,
        net: MLP,
        dtype: type = np.float64,
        parallel: bool | str | None = None,
    ) -> None:
        dt = np.dtype(dtype)
        if dt not in (np.dtype(np.float32), np.dtype(np.float64)):
            raise ParameterError(f"the fused warp runs the net in float32 or float64, got {dt}")
        if net.n_inputs != N_FEATURES or net.n_outputs != 3:
            raise ParameterError(f"the fused warp needs a 7 -> 3 network, got {net.layer_sizes}")
        if net.activation == "tanh":
            act = _TANH_RATIONAL if dt == np.dtype(np.float32) else _TANH
        elif net.activation == "relu":
            act = _RELU
        else:
            raise ParameterError(f"the fused warp has no {net.activation!r} activation")
        parallel = PARALLEL if parallel is None else parallel
        if parallel not in (True, False, "auto"):
            raise ParameterError(f"parallel must be True, False or 'auto', got {parallel!r}")
        self.parallel = parallel
        self.choice = KernelChoice()
        # (coverage, (lo, hi)): the range of the last call's coverage box, by identity
        self._range_of: tuple | None = None
        self.stencil = CurlStencil(frame.gradient.W)
        n = self.stencil.n_nodes
        self.radius = np.ascontiguousarray(
            np.broadcast_to(np.asarray(frame.radius, dtype=np.float64).reshape(-1), (n,))
        )
        weights, biases = net.folded(dt)
        self.dtype = dt
        self.activation = act
        self.relative = relative_outputs(net)
        self.dims = np.array(net.layer_sizes, dtype=np.int64)
        self.wflat = np.concatenate([w.ravel() for w in weights]).astype(dt)
        self.bflat = np.concatenate(biases).astype(dt)
        self.woff = np.cumsum([0] + [w.size for w in weights[:-1]]).astype(np.int64)
        self.boff = np.cumsum([0] + [b.size for b in biases[:-1]]).astype(np.int64)
        self.coef = np.array([*TANH_P, *TANH_Q, TANH_CLAMP], dtype=dt)
        self._net = (
            self.wflat,
            self.woff,
            self.bflat,
            self.boff,
            self.dims,
            self.activation,
            self.coef,
            self.relative,
            RELATIVE_FLOOR,
        )

    @property
    def n_nodes(self) -> int:
        return self.stencil.n_nodes

    def curl(self, a: np.ndarray) -> np.ndarray:
        """(n,3) per-node curls of a (n,3)."""
        return curl(self.stencil, a)

    def rotate(self, w: np.ndarray, f: np.ndarray, transpose: bool = False) -> np.ndarray:
        """`rotate_by_curl` on numba's threads where the warp runs on them (``parallel``
        True, or "auto" with the threaded kernel chosen): the force rotation of the next
        step (0.4 ms on one thread on the dragon) follows the warp's measured choice."""
        threads = numba.get_num_threads() if available() else 1
        on_threads = self.parallel is True or (self.parallel == "auto" and self.choice.chosen)
        return rotate_by_curl(w, f, transpose, parallel=threads > 1 and bool(on_threads))

    def __call__(
        self,
        a: np.ndarray,
        static: np.ndarray,
        coverage: tuple[np.ndarray, np.ndarray] | None,
        clamp: bool = True,
        forces: np.ndarray | None = None,
    ) -> tuple[np.ndarray, ...]:
        """Warp a linear displacement (and rotate a load back at its pose, in the pass).

        Parameters
        ----------
        a : (n,3) linear displacement.
        static : (n,4) static features (`StaticFeatures.array`).
        coverage : (lo (7,), hi (7,)) the net's training range, whose leaving is
            flagged; None: nothing is flagged or clamped.
        clamp : clamp the net's inputs into ``coverage`` (the guard's "clamp" and
            "fallback"); False evaluates them unclamped ("warn").
        forces : (n,3) nodal forces to rotate by the pose's curl, or None. NNWarp's next
            step rotates its load by the curl of this very pose (Eq. 6), and so does the
            dynamics fix's load turn (`nnwarp.sim.dynamics_fix.load_turn`): computed
            here, node by node beside the curl, it costs no pass of its own (the same
            numbers as `rotate(w, forces, transpose=True)`).

        Returns
        -------
        u : (n,3) ``a_i + r_i Q_i^T y_i`` (`WarpFrame.warp` of `WarpFrame.correction`).
        w : (n,3) the curl of a.
        flags : (n,) uint8, bit q set where feature q of the unclamped input lies
            outside ``coverage`` (all zero without one).
        rotated : (n,3) ``exp(-[w_i]_x) forces_i``; returned only when ``forces`` is given.
        """
        n = self.n_nodes
        a = _nodal(a, n, "displacement a")
        static = np.ascontiguousarray(static, dtype=np.float64)
        if static.shape != (n, N_FEATURES - 3):
            raise ParameterError(
                f"static features must have shape ({n}, {N_FEATURES - 3}), got {static.shape}"
            )
        cached = self._range_of
        if cached is not None and cached[0] is coverage:  # the guard's own box, each frame
            lo, hi = cached[1]
        else:
            lo, hi = _range(coverage)
            self._range_of = (coverage, (lo, hi))
        if forces is None:
            load, rotated = _NO_FORCES, _NO_FORCES
        else:
            load = _nodal(forces, n, "forces")
            rotated = np.empty_like(load)
        u = np.empty_like(a)
        w = np.empty_like(a)
        flags = np.empty(n, dtype=np.uint8)
        args = (
            self.stencil.indptr,
            self.stencil.indices,
            self.stencil.k,
            a,
            self.radius,
            static,
            lo,
            hi,
            bool(clamp) and coverage is not None,
            coverage is not None,
            self._net,
            ZERO_TOL,
            load,
            rotated,
            u,
            w,
            flags,
        )
        threads = numba.get_num_threads() if available() else 1
        if threads < 2 or self.parallel is False:
            _warp_kernel(*args)
        elif self.parallel is True:
            _warp_kernel_parallel(*args, threads)
        else:
            kernel = self.choice.next()
            t0 = time.perf_counter()
            if kernel:
                _warp_kernel_parallel(*args, threads)
            else:
                _warp_kernel(*args)
            self.choice.record(kernel, time.perf_counter() - t0)
        return (u, w, flags) if forces is None else (u, w, flags, rotated)


_NO_FORCES = np.empty((0, 3))
"""The fused warp's ``forces`` and ``rotated`` when no load is rotated (read by nothing)."""


def _range(box: tuple[np.ndarray, np.ndarray] | None) -> tuple[np.ndarray, np.ndarray]:
    if box is None:
        return np.full(N_FEATURES, -np.inf), np.full(N_FEATURES, np.inf)
    lo = np.ascontiguousarray(box[0], dtype=np.float64).reshape(-1)
    hi = np.ascontiguousarray(box[1], dtype=np.float64).reshape(-1)
    if lo.shape != (N_FEATURES,) or hi.shape != (N_FEATURES,):
        raise ParameterError(f"a coverage range is two ({N_FEATURES},) arrays, got {lo.shape}")
    return lo, hi

"""Compiled triangular solves with a supernodal Cholesky factor, on one thread or two.

A pre-factorized step is two triangular solves, L y = P b and L^T z = y, and on the
authors' dragon (40,926 DOFs, 5.1 M entries in L) they are most of a frame. CHOLMOD's
own solve runs a BLAS triangular solve and a matrix-vector product per supernode and
took 9.0-9.3 ms here, although streaming L's 41 MB takes 2.3-2.6 ms (one core, 16-19
GB/s measured). `SupernodalSolve` repacks L once per numeric factorization into dense
blocks, one per supernode (its diagonal triangle packed by rows, then its off-diagonal
rows, each contiguous over the supernode's columns), and solves with numba kernels:

- forward, each off-diagonal row of a supernode is one dot product with the supernode's
  solved values (4 rows at a time), scattered into x;
- backward, the supernode's values gather x at its off-diagonal rows (8 rows at a time),
  then the diagonal triangle is solved in place.

Measured on the dragon (one thread): 6.9-7.4 ms against CHOLMOD's 9.0-9.3 ms, the same
solution to 1e-15.

Two threads: supernodes are postordered, so each subtree of the elimination tree is a
contiguous range of supernodes whose forward and backward sweeps touch only its own
columns and its ancestors'. `split_tree` opens the tree from its root(s) until the
subtrees fall into two bins of nearly equal work; the rest ("top", the separators of a
nested-dissection ordering) is solved on one thread, after the subtrees in the forward
sweep and before them in the backward one. A subtree's forward updates of the top's
columns go to a per-thread buffer, added once both threads are done, so no value is
written by both. The top is 11.7 % of the dragon's entries: at most 1.79 x; measured
4.3 ms against CHOLMOD's 9.6 ms on the quiet machine. With another job on one of the
two cores the parallel solve waits for its descheduled thread (24 ms measured) and the
compiled serial sweep was no faster than CHOLMOD's (14.9 against 13.9 ms), so which of
the three runs is timed on the calls (`KernelChoice`, re-probed every 500 solves); the
parallel solve runs only from the main thread (numba's threads are shared).

Stored in float32 (``dtype=np.float32``): the sweeps read L's values in float32 and
compute in float64 (the right-hand side, the solved values and every sum), so only the
factor's entries are rounded, by 6e-8 relative each; the solution is then that of a
matrix within about that of A. Measured on the dragon's step matrix: 1.3e-7 relative
to the float64 solve (a random right-hand side), the two-thread solve 6.4 -> 4.7 ms and
the serial one 10.0 -> 6.7 ms on the 14 GB/s host (half of L's 41 MB streamed). This is
what `nnwarp.sim.linear.LinearSimulator` runs its step with by default (its
``factor_dtype``); CHOLMOD's float64 solve is then no candidate of "auto", so that every
solve of a run has the same precision.

The kernels need numba; without it `available()` is False and `Cholesky` keeps
CHOLMOD's solve.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np
import scipy.sparse as sp

from nnwarp import compiled
from nnwarp.compiled import prange
from nnwarp.errors import FactorizationError
from nnwarp.kernel_choice import KernelChoice

# fastmath's reassociation lets the dot products of the sweeps vectorize; the solution
# then differs from CHOLMOD's by round-off only (1e-15 relative on the dragon)
_options = dict(cache=True, nogil=True, error_model="numpy", fastmath=True)
_jit = compiled.jit(**_options)
_jit_parallel = compiled.jit(parallel=True, **_options)

__all__ = ["SupernodalSolve", "available", "check_dtype", "split_tree"]

THREADS = 2
"""Threads of the parallel solve (the work is split into this many bins)."""


def available() -> bool:
    """Whether the compiled solves can run here (numba is importable)."""
    return compiled.available()


@_jit
def _supernode_starts(indptr, indices, n):  # noqa: ANN001, ANN202
    """First column of each supernode, and n: columns j and j + 1 share a supernode when
    column j + 1's rows are column j's without j itself."""
    starts = np.empty(n + 1, np.int64)
    starts[0] = 0
    count = 1
    for j in range(n - 1):
        a0, a1 = indptr[j], indptr[j + 1]
        b0, b1 = indptr[j + 1], indptr[j + 2]
        same = a1 - a0 == b1 - b0 + 1 and a1 - a0 > 1 and indices[a0 + 1] == j + 1
        if same:
            for k in range(b1 - b0):
                if indices[a0 + 1 + k] != indices[b0 + k]:
                    same = False
                    break
        if not same:
            starts[count] = j + 1
            count += 1
    starts[count] = n
    return starts[: count + 1].copy()


@_jit
def _pack(indptr, indices, data, starts):  # noqa: ANN001, ANN202
    """Dense supernode blocks of L (CSC, sorted rows).

    Returns (rowptr (s+1,), rows (r,), valptr (s+1,), vals (v,)): supernode s's
    off-diagonal rows are rows[rowptr[s]:rowptr[s+1]]; its values start at valptr[s]
    with the diagonal triangle by rows (row i has i + 1 entries), then the off-diagonal
    rows, each nc long (nc its column count).
    """
    ns = starts.size - 1
    rowptr = np.zeros(ns + 1, np.int64)
    valptr = np.zeros(ns + 1, np.int64)
    for s in range(ns):
        c0 = starts[s]
        nc = starts[s + 1] - c0
        no = indptr[c0 + 1] - indptr[c0] - nc
        rowptr[s + 1] = rowptr[s] + no
        valptr[s + 1] = valptr[s] + nc * (nc + 1) // 2 + no * nc
    rows = np.empty(rowptr[ns], np.int64)
    vals = np.empty(valptr[ns], np.float64)
    for s in range(ns):
        c0 = starts[s]
        nc = starts[s + 1] - c0
        p0 = indptr[c0]
        no = indptr[c0 + 1] - p0 - nc
        for i in range(no):
            rows[rowptr[s] + i] = indices[p0 + nc + i]
        base = valptr[s]
        off = base + nc * (nc + 1) // 2
        for k in range(nc):
            q0 = indptr[c0 + k]  # column c0 + k: rows c0 + k ... c0 + nc - 1, then the rest
            for i in range(k, nc):
                vals[base + i * (i + 1) // 2 + k] = data[q0 + i - k]
            for i in range(no):
                vals[off + i * nc + k] = data[q0 + nc - k + i]
    return rowptr, rows, valptr, vals


@_jit
def _widest(starts, s0, s1):  # noqa: ANN001, ANN202
    """Columns of the widest of supernodes s0 ... s1 - 1 (at least 1): a sweep's scratch."""
    width = 1
    for s in range(s0, s1):
        width = max(width, starts[s + 1] - starts[s])
    return width


@_jit
def _forward(starts, rowptr, rows, valptr, vals, x, s0, s1, slot, pending):  # noqa: ANN001, ANN202
    """L y = x over supernodes s0 ... s1 - 1, in place. A row r with slot[r] >= 0 is
    not written: its update is added to pending[slot[r]] (the caller subtracts it)."""
    buf = np.empty(_widest(starts, s0, s1), np.float64)
    shared = pending.size > 0
    for s in range(s0, s1):
        c0 = starts[s]
        nc = starts[s + 1] - c0
        base = valptr[s]
        xd = x[c0 : c0 + nc]
        for i in range(nc):
            r = base + i * (i + 1) // 2
            row = vals[r : r + i + 1]
            t = 0.0
            for k in range(i):
                t += row[k] * buf[k]
            buf[i] = (xd[i] - t) / row[i]
            xd[i] = buf[i]
        off = base + nc * (nc + 1) // 2
        r0 = rowptr[s]
        no = rowptr[s + 1] - r0
        i = 0
        while i + 3 < no:
            blk = vals[off + i * nc : off + (i + 4) * nc]
            t0 = t1 = t2 = t3 = 0.0
            for k in range(nc):
                b = buf[k]
                t0 += blk[k] * b
                t1 += blk[nc + k] * b
                t2 += blk[2 * nc + k] * b
                t3 += blk[3 * nc + k] * b
            if shared:
                for j, t in ((0, t0), (1, t1), (2, t2), (3, t3)):
                    r = rows[r0 + i + j]
                    if slot[r] >= 0:
                        pending[slot[r]] += t
                    else:
                        x[r] -= t
            else:
                x[rows[r0 + i]] -= t0
                x[rows[r0 + i + 1]] -= t1
                x[rows[r0 + i + 2]] -= t2
                x[rows[r0 + i + 3]] -= t3
            i += 4
        while i < no:
            blk = vals[off + i * nc : off + (i + 1) * nc]
            t0 = 0.0
            for k in range(nc):
                t0 += blk[k] * buf[k]
            if shared:
                r = rows[r0 + i]
                if slot[r] >= 0:
                    pending[slot[r]] += t0
                else:
                    x[r] -= t0
            else:
                x[rows[r0 + i]] -= t0
            i += 1


@_jit
def _backward(starts, rowptr, rows, valptr, vals, x, s0, s1):  # noqa: ANN001, ANN202
    """L^T z = x over supernodes s1 - 1 ... s0, in place (x final at their ancestors)."""
    acc = np.empty(_widest(starts, s0, s1), np.float64)
    for s in range(s1 - 1, s0 - 1, -1):
        c0 = starts[s]
        nc = starts[s + 1] - c0
        base = valptr[s]
        off = base + nc * (nc + 1) // 2
        r0 = rowptr[s]
        no = rowptr[s + 1] - r0
        xd = x[c0 : c0 + nc]
        for k in range(nc):
            acc[k] = xd[k]
        i = 0
        while i + 7 < no:
            rr = rows[r0 + i : r0 + i + 8]
            v0, v1, v2, v3 = x[rr[0]], x[rr[1]], x[rr[2]], x[rr[3]]
            v4, v5, v6, v7 = x[rr[4]], x[rr[5]], x[rr[6]], x[rr[7]]
            blk = vals[off + i * nc : off + (i + 8) * nc]
            for k in range(nc):
                acc[k] -= (
                    (blk[k] * v0 + blk[nc + k] * v1) + (blk[2 * nc + k] * v2 + blk[3 * nc + k] * v3)
                ) + (
                    (blk[4 * nc + k] * v4 + blk[5 * nc + k] * v5)
                    + (blk[6 * nc + k] * v6 + blk[7 * nc + k] * v7)
                )
            i += 8
        while i < no:
            v = x[rows[r0 + i]]
            blk = vals[off + i * nc : off + (i + 1) * nc]
            for k in range(nc):
                acc[k] -= blk[k] * v
            i += 1
        for i in range(nc - 1, -1, -1):
            r = base + i * (i + 1) // 2
            row = vals[r : r + i + 1]
            v = acc[i] / row[i]
            acc[i] = v
            for k in range(i):
                acc[k] -= row[k] * v
        for k in range(nc):
            xd[k] = acc[k]


@_jit
def _solve_serial(starts, rowptr, rows, valptr, vals, perm, no_slot, b, out):  # noqa: ANN001, ANN202
    n = perm.size
    x = np.empty(n, np.float64)
    for i in range(n):
        x[i] = b[perm[i]]
    ns = starts.size - 1
    _forward(starts, rowptr, rows, valptr, vals, x, 0, ns, no_slot, x[:0])
    _backward(starts, rowptr, rows, valptr, vals, x, 0, ns)
    for i in range(n):
        out[perm[i]] = x[i]


@_jit_parallel
def _solve_parallel(  # noqa: ANN202
    starts, rowptr, rows, valptr, vals, perm, no_slot,  # noqa: ANN001
    ranges, range_ptr, top, slot, top_cols, b, out,  # noqa: ANN001
):  # fmt: skip
    n = perm.size
    x = np.empty(n, np.float64)
    for i in range(n):
        x[i] = b[perm[i]]
    nt = range_ptr.size - 1
    pending = np.zeros((nt, top_cols.size), np.float64)
    for t in prange(nt):
        for q in range(range_ptr[t], range_ptr[t + 1]):
            _forward(
                starts, rowptr, rows, valptr, vals, x, ranges[q, 0], ranges[q, 1], slot, pending[t]
            )
    for j in range(top_cols.size):
        d = 0.0
        for t in range(nt):
            d += pending[t, j]
        x[top_cols[j]] -= d
    for s in top:
        _forward(starts, rowptr, rows, valptr, vals, x, s, s + 1, no_slot, x[:0])
    for q in range(top.size - 1, -1, -1):
        _backward(starts, rowptr, rows, valptr, vals, x, top[q], top[q] + 1)
    for t in prange(nt):
        for q in range(range_ptr[t + 1] - 1, range_ptr[t] - 1, -1):
            _backward(starts, rowptr, rows, valptr, vals, x, ranges[q, 0], ranges[q, 1])
    for i in range(n):
        out[perm[i]] = x[i]


def check_dtype(dtype: object) -> np.dtype:
    """np.dtype of a factor's stored values, float64 or float32 (names accepted too);
    raises `FactorizationError` on another."""
    try:
        dt = np.dtype(dtype)
    except TypeError:
        dt = None
    # (None tests equal to float64 in numpy, so a misspelt name passed before)
    if dt is None or dtype is None or dt not in (np.dtype(np.float64), np.dtype(np.float32)):
        raise FactorizationError(f"a factor is stored in float64 or float32, got {dtype!r}")
    return dt


def split_tree(
    starts: np.ndarray, rowptr: np.ndarray, rows: np.ndarray, threads: int = THREADS
) -> tuple[list[list[tuple[int, int]]], np.ndarray]:
    """Split the supernodal elimination tree into `threads` bins of subtrees and a top.

    Parameters
    ----------
    starts : (s+1,) first column of each supernode.
    rowptr, rows : each supernode's off-diagonal rows (see `_pack`).
    threads : bins.

    Returns
    -------
    bins : per bin, its subtrees as supernode ranges [first, last + 1).
    top : (t,) the supernodes in no subtree, ascending.

    The heaviest open subtree is opened (moved to the top, its children become
    subtrees) while that lowers the larger bin's work plus the top's; subtrees are
    binned heaviest first into the lighter bin. Raises `FactorizationError` when the
    supernodes are not postordered (a subtree not contiguous).
    """
    ns = starts.size - 1
    nc = np.diff(starts)
    no = np.diff(rowptr)
    work = (nc * (nc + 1) // 2 + no * nc).astype(np.float64)
    col_to_sn = np.repeat(np.arange(ns), nc)
    parent = np.full(ns, -1, dtype=np.int64)
    has = no > 0
    parent[has] = col_to_sn[rows[rowptr[:-1][has]]]
    if np.any(parent[has] <= np.flatnonzero(has)):
        raise FactorizationError("supernode tree: a parent precedes its child")
    subtree = work.copy()
    size = np.ones(ns, dtype=np.int64)
    for s in range(ns):  # children precede their parent
        p = parent[s]
        if p >= 0:
            subtree[p] += subtree[s]
            size[p] += size[s]
    children: list[list[int]] = [[] for _ in range(ns)]
    for s in np.flatnonzero(has):
        children[parent[s]].append(int(s))
    frontier = [int(s) for s in np.flatnonzero(~has)]
    top: list[int] = []
    best: tuple[float, list[int], list[list[int]]] | None = None
    for _ in range(4 * ns):
        frontier.sort(key=lambda s: -subtree[s])
        bins: list[list[int]] = [[] for _ in range(threads)]
        load = [0.0] * threads
        for s in frontier:
            b = int(np.argmin(load))
            bins[b].append(s)
            load[b] += subtree[s]
        cost = float(work[top].sum()) + max(load)
        if best is None or cost < best[0]:
            best = (cost, list(top), bins)
        if not frontier or subtree[frontier[0]] < 0.02 * subtree.max():
            break
        s = frontier.pop(0)
        top.append(s)
        frontier.extend(children[s])
    _, top, bins = best
    out = []
    for b in bins:
        ranges = []
        for s in sorted(b):
            first = s - size[s] + 1
            if first < 0 or subtree[s] != work[first : s + 1].sum():
                raise FactorizationError("supernode tree: a subtree is not contiguous")
            ranges.append((int(first), int(s) + 1))
        out.append(ranges)
    return out, np.array(sorted(top), dtype=np.int64)


class SupernodalSolve:
    """Solves of A x = b with A = P^T L L^T P, L repacked into dense supernode blocks.

    Parameters
    ----------
    L : (n,n) sparse lower-triangular Cholesky factor (CSC; CHOLMOD's supernodal L
        keeps its supernodes' explicit zeros, so they are found again exactly).
    perm : (n,) the fill-reducing ordering: L L^T = A[perm][:, perm].
    parallel : True (two threads), False (one), or "auto": the fastest of the serial
        kernel, the parallel one and ``fallback``, timed on the calls (`KernelChoice`).
    fallback : b (n,) -> x (n,), the factor's own solve (CHOLMOD's), a third candidate
        of "auto": on a loaded machine it can beat the compiled serial sweep. Not used
        with a float32 ``dtype`` (its solves would be float64 ones between them).
    dtype : np.float64 (default) or np.float32: how L's values are stored (the sums
        are float64 either way; see the module docstring).

    Attributes
    ----------
    n_supernodes : supernodes found.
    dtype : the stored values' dtype.
    top_share : share of L's entries in the top the parallel solve runs on one thread.
    last_kernel : the kernel of the last solve, one of `KERNELS` ("serial", "parallel",
        "fallback").
    """

    KERNELS = ("serial", "parallel", "fallback")

    def __init__(
        self,
        L: sp.spmatrix,
        perm: np.ndarray,
        parallel: bool | str = "auto",
        fallback: Callable[[np.ndarray], np.ndarray] | None = None,
        dtype: type = np.float64,
    ) -> None:
        if not available():
            raise FactorizationError("the compiled solves need numba (pip install numba)")
        if parallel not in (True, False, "auto"):
            raise FactorizationError(f"parallel must be True, False or 'auto', got {parallel!r}")
        self.dtype = check_dtype(dtype)
        if self.dtype != np.float64:
            fallback = None
        L = sp.csc_matrix(L, dtype=np.float64)
        L.sort_indices()
        n = L.shape[0]
        perm = np.asarray(perm, dtype=np.int64)
        if L.shape != (n, n) or perm.shape != (n,):
            raise FactorizationError(
                f"factor of shape {L.shape} with a permutation of {perm.shape}"
            )
        indptr = L.indptr.astype(np.int64)
        indices = L.indices.astype(np.int64)
        self.n = n
        self.perm = perm
        self.starts = _supernode_starts(indptr, indices, n)
        self.rowptr, self.rows, self.valptr, self.vals = _pack(indptr, indices, L.data, self.starts)
        if self.dtype != np.float64:
            self.vals = self.vals.astype(self.dtype)
        self.n_supernodes = self.starts.size - 1
        self._no_slot = np.full(n, -1, dtype=np.int64)
        self.parallel = parallel
        self.last_kernel = "serial"
        can_split = self._split(L.nnz)
        if parallel is True and not can_split:
            self.parallel = False
        # The kernels "auto" times, by index into KERNELS.
        self._kernels = [0] + ([1] if can_split else []) + ([2] if fallback is not None else [])
        self._fallback = fallback
        # Shorter probes than the warp's (2 + 3 calls of each kernel): a solve's threads
        # touch no new memory after the first call.
        self.choice = KernelChoice(trials=3, warmup=2, kernels=max(2, len(self._kernels)))

    def _split(self, nnz: int) -> bool:
        """Set up the two-thread solve; False when the tree has no two subtrees."""
        self.top_share = 1.0
        try:
            bins, top = split_tree(self.starts, self.rowptr, self.rows)
        except FactorizationError:
            return False
        if not all(bins):  # one subtree only: nothing to run beside it
            return False
        self._ranges = np.array([r for b in bins for r in b], dtype=np.int64).reshape(-1, 2)
        self._range_ptr = np.cumsum([0] + [len(b) for b in bins]).astype(np.int64)
        self._top = top
        cols = [np.arange(self.starts[s], self.starts[s + 1]) for s in top]
        self._top_cols = np.concatenate(cols).astype(np.int64) if cols else np.zeros(0, np.int64)
        self._slot = self._no_slot.copy()
        self._slot[self._top_cols] = np.arange(self._top_cols.size)
        nc = np.diff(self.starts)
        top_work = (nc[top] * (nc[top] + 1) // 2 + np.diff(self.rowptr)[top] * nc[top]).sum()
        self.top_share = float(top_work / max(nnz, 1))
        return True

    def _run(self, kernel: int, b: np.ndarray) -> np.ndarray:
        self.last_kernel = self.KERNELS[kernel]
        if kernel == 2:
            return np.asarray(self._fallback(b), dtype=np.float64)
        out = np.empty(self.n, dtype=np.float64)
        if kernel == 1:
            _solve_parallel(
                self.starts, self.rowptr, self.rows, self.valptr, self.vals, self.perm,
                self._no_slot, self._ranges, self._range_ptr, self._top, self._slot,
                self._top_cols, b, out,
            )  # fmt: skip
        else:
            _solve_serial(
                self.starts, self.rowptr, self.rows, self.valptr, self.vals, self.perm,
                self._no_slot, b, out,
            )  # fmt: skip
        return out

    def _solve_one(self, b: np.ndarray) -> np.ndarray:
        if threading.current_thread() is not threading.main_thread():
            return self._run(0, b)  # numba's threads are the main thread's
        if self.parallel != "auto":
            return self._run(int(self.parallel), b)
        if len(self._kernels) == 1:
            return self._run(0, b)
        index = self.choice.next()
        kernel = self._kernels[index % len(self._kernels)]
        t0 = time.perf_counter()
        x = self._run(kernel, b)
        self.choice.record(index, time.perf_counter() - t0)
        return x

    def solve(self, b: np.ndarray) -> np.ndarray:
        """x with A x = b, for b of shape (n,) or (n,k)."""
        b = np.ascontiguousarray(b, dtype=np.float64)
        if b.shape[0] != self.n:
            raise FactorizationError(f"right-hand side has {b.shape[0]} rows, matrix has {self.n}")
        if b.ndim == 1:
            return self._solve_one(b)
        cols = [self._solve_one(np.ascontiguousarray(b[:, j])) for j in range(b.shape[1])]
        return np.stack(cols, axis=1) if cols else np.zeros_like(b)

"""The implicit Euler step's per-DOF work around its solve, compiled with numba (optional).

`nnwarp.sim.linear.LinearSimulator.step` with a lumped mass and stiffness damping
(``beta > 0``: the step reuses ``K u0`` from its previous solve) does, besides the
solve, about ten passes over the DOFs in numpy: restrict u0, v0, a0 to the free DOFs;
the right-hand side

    b = f + M ((1 + alpha h) u0 + h v0) / h^2 + (beta / h) K u0

(the lumped M a diagonal); after the solve, v1 = (u1 - u0) / h, a1 = (v1 - v0) / h, the
three expansions to (n,3) arrays with zeros at the fixed DOFs, and K u1 for the next
step, ``K u1 = (b - (c_M + c_C alpha) M u1) / (1 + c_C beta)``. `ImplicitEulerKernels`
does the same arithmetic, in the same order (no contraction into FMAs, so the results
are those of the numpy path bit for bit), in one pass before and one after the solve.

`mass_norms` is the dynamics fix's four lumped-mass norms of a step
(`nnwarp.sim.dynamics_fix.DynamicsFix.rescale`) in one pass over the DOFs, where numpy
made two differences and four weighted products (on the dragon the norms take 0.04 ms
and `rescale` 0.12 ms a frame, 0.26 ms before); the sums are reassociated so that they
vectorize, in another order than numpy's pairwise ones (round-off only).

numba is an optional dependency (the ``fast`` extra): `available()` says whether the
kernels run compiled; `LinearSimulator` and the dynamics fix use them when it does and
keep the numpy path otherwise.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from nnwarp import compiled
from nnwarp.errors import ParameterError

_jit = compiled.jit(cache=True, nogil=True, error_model="numpy")

__all__ = [
    "ImplicitEulerKernels",
    "available",
    "backward_rates",
    "free_mass_norm",
    "mass_norms",
    "same_values",
    "sum_of_squares",
]


def available() -> bool:
    """Whether numba is installed, so that the kernels of this module run compiled."""
    return compiled.available()


@_jit
def _same_values_kernel(x: np.ndarray, y: np.ndarray) -> bool:
    # differences counted over blocks of 256 (a loop that vectorizes), stopping after
    # the first block with one: an exit per entry would not vectorize (3 x slower)
    n = x.shape[0]
    for start in range(0, n, 256):
        differ = 0
        for d in range(start, min(start + 256, n)):
            differ += x[d] != y[d]
        if differ:
            return False
    return True


def same_values(x: np.ndarray, y: np.ndarray) -> bool:
    """Whether two float64 arrays have one shape and equal entries (``np.array_equal``)
    in one compiled pass that stops in the block of the first difference, without
    numpy's temporary (a step's check that its forces are the ones it rotated already:
    measured 14 against 26 us on the dragon's (13749, 3) forces, 1.6 against 7.9 us on
    the beam's). Without numba, ``np.array_equal``."""
    x, y = np.asarray(x), np.asarray(y)
    if x.shape != y.shape:
        return False
    if not compiled.available() or x.dtype != np.float64 or y.dtype != np.float64:
        return bool(np.array_equal(x, y))
    return bool(_same_values_kernel(np.ravel(x), np.ravel(y)))


# the sums of `mass_norms` may be reassociated (so that they vectorize)
_jit_sums = compiled.jit(
    cache=True, nogil=True, error_model="numpy", fastmath={"reassoc", "contract"}
)


@_jit
def _rhs_kernel(
    free: np.ndarray,
    f: np.ndarray,
    u0: np.ndarray,
    v0: np.ndarray,
    m: np.ndarray,
    ku0: np.ndarray,
    h: float,
    alpha: float,
    beta: float,
    out: np.ndarray,
) -> None:
    cu = 1.0 + alpha * h
    hh = h * h
    cb = beta / h
    for p in range(free.shape[0]):
        d = free[p]
        out[p] = f[d] + (m[p] * (cu * u0[d] + h * v0[d])) / hh + cb * ku0[p]


@_jit
def _low_rank_kernel(
    U_ptr: np.ndarray,
    U_col: np.ndarray,
    U_val: np.ndarray,
    Ut_ptr: np.ndarray,
    Ut_col: np.ndarray,
    Ut_val: np.ndarray,
    C: np.ndarray,
    x: np.ndarray,
    out: np.ndarray,
) -> None:
    """out (f,) = U (C (U^T x)) for x (f,), U (f,q) and U^T (q,f) in CSR, C (q,q)."""
    q = C.shape[0]
    y = np.zeros(q)
    for j in range(q):
        t = 0.0
        for k in range(Ut_ptr[j], Ut_ptr[j + 1]):
            t += Ut_val[k] * x[Ut_col[k]]
        y[j] = t
    z = np.zeros(q)
    for i in range(q):
        t = 0.0
        for j in range(q):
            t += C[i, j] * y[j]
        z[i] = t
    for p in range(out.shape[0]):
        t = 0.0
        for k in range(U_ptr[p], U_ptr[p + 1]):
            t += U_val[k] * z[U_col[k]]
        out[p] = t


@_jit
def _rhs_low_rank_kernel(
    free: np.ndarray,
    f: np.ndarray,
    u0: np.ndarray,
    v0: np.ndarray,
    m: np.ndarray,
    ku0: np.ndarray,
    h: float,
    alpha: float,
    beta: float,
    low_rank: tuple,
    out: np.ndarray,
) -> None:
    """`_rhs_kernel` with the mass m + U C U^T (``low_rank``: U's and U^T's CSR arrays, C)."""
    cu = 1.0 + alpha * h
    hh = h * h
    cb = beta / h
    x = np.empty(free.shape[0])
    for p in range(free.shape[0]):
        d = free[p]
        x[p] = cu * u0[d] + h * v0[d]
    added = np.empty(free.shape[0])
    U_ptr, U_col, U_val, Ut_ptr, Ut_col, Ut_val, C = low_rank
    _low_rank_kernel(U_ptr, U_col, U_val, Ut_ptr, Ut_col, Ut_val, C, x, added)
    for p in range(free.shape[0]):
        out[p] = f[free[p]] + (m[p] * x[p] + added[p]) / hh + cb * ku0[p]


@_jit
def _advance_kernel(
    free: np.ndarray,
    fixed: np.ndarray,
    u1: np.ndarray,
    u0: np.ndarray,
    v0: np.ndarray,
    rhs: np.ndarray,
    m: np.ndarray,
    added: np.ndarray,
    h: float,
    c_mass: float,
    c_stiff: float,
    u: np.ndarray,
    v: np.ndarray,
    acc: np.ndarray,
    ku1: np.ndarray,
) -> None:
    """``added`` (f,): the added mass's product with u1 (U C U^T u1), or empty (none)."""
    lumped_only = added.shape[0] == 0
    for p in range(free.shape[0]):
        d = free[p]
        x = u1[p]
        vel = (x - u0[d]) / h
        u[d] = x
        v[d] = vel
        acc[d] = (vel - v0[d]) / h
        if lumped_only:
            ku1[p] = (rhs[p] - c_mass * (m[p] * x)) / c_stiff
        else:
            ku1[p] = (rhs[p] - c_mass * (m[p] * x + added[p])) / c_stiff
    for p in range(fixed.shape[0]):
        d = fixed[p]
        u[d] = 0.0
        v[d] = 0.0
        acc[d] = 0.0


@_jit_sums
def _mass_norms_kernel(
    m: np.ndarray,
    a1: np.ndarray,
    a0: np.ndarray,
    u1: np.ndarray,
    u0: np.ndarray,
    v0: np.ndarray,
    v1: np.ndarray,
) -> tuple[float, float, float, float]:
    s_a = 0.0
    s_u = 0.0
    s_v0 = 0.0
    s_v1 = 0.0
    for d in range(m.shape[0]):
        w = m[d]
        da = a1[d] - a0[d]
        du = u1[d] - u0[d]
        s_a += w * da * da
        s_u += w * du * du
        s_v0 += w * v0[d] * v0[d]
        s_v1 += w * v1[d] * v1[d]
    return s_a, s_u, s_v0, s_v1


@_jit_sums
def _free_mass_norm_kernel(free: np.ndarray, m: np.ndarray, x: np.ndarray) -> float:
    s = 0.0
    for p in range(free.shape[0]):
        y = x[free[p]]
        s += m[p] * y * y
    return s


@_jit_sums
def _sum_of_squares_kernel(x: np.ndarray) -> float:
    s = 0.0
    for d in range(x.shape[0]):
        s += x[d] * x[d]
    return s


def sum_of_squares(x: np.ndarray) -> float:
    """``x . x`` of a float64 array x (any shape) in one pass on this thread, never BLAS's
    threads: a multi-threaded BLAS dot outside a BLAS limit leaves its threads spinning
    on the other core, where the next parallel kernels then wait for them. (The forces'
    check in the substructured step, `nnwarp.sim.linear.check_forces`, took the dragon's
    frame from 6.5-10 to 11-16 ms that way: its warp's `KernelChoice` then timed the
    two-thread kernel slower and kept the serial one.) NaN or inf where x has one;
    without numba ``np.einsum`` (no BLAS either)."""
    flat = np.ravel(np.asarray(x, dtype=np.float64))
    if not compiled.available():
        return float(np.einsum("i,i->", flat, flat))
    return float(_sum_of_squares_kernel(flat))


@_jit
def _rates_kernel(
    u: np.ndarray, u_before: np.ndarray, v_before: np.ndarray, dt: float, v: np.ndarray,
    acc: np.ndarray,
) -> None:  # fmt: skip
    for j in range(u.shape[0]):
        vj = (u[j] - u_before[j]) / dt
        v[j] = vj
        acc[j] = (vj - v_before[j]) / dt


def backward_rates(
    u: np.ndarray, u_before: np.ndarray, v_before: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """(v, acc), each of u's shape: implicit Euler's rates of a pose u after (u_before,
    v_before), ``v = (u - u_before) / dt`` and ``acc = (v - v_before) / dt``, in one
    compiled pass (numpy's in-place operations without numba; the same numbers): the
    warped simulators' and the substructured simulator's world state."""
    v, acc = np.empty_like(u, dtype=np.float64), np.empty_like(u, dtype=np.float64)
    if not compiled.available():
        np.divide(np.subtract(u, u_before, out=v), dt, out=v)
        np.divide(np.subtract(v, v_before, out=acc), dt, out=acc)
        return v, acc
    flat = [np.ravel(np.asarray(a, dtype=np.float64)) for a in (u, u_before, v_before)]
    _rates_kernel(*flat, float(dt), v.reshape(-1), acc.reshape(-1))
    return v, acc


def free_mass_norm(free: np.ndarray, m: np.ndarray, x: np.ndarray) -> float:
    """``x_f^T diag(m) x_f`` of the free DOFs ``free`` (f,) of x (n,3), for a lumped
    mass m (f,): the kinetic energy's product in one pass, without the restricted copy
    and the sparse product (beam: 24 -> 3 us)."""
    x = np.ravel(np.asarray(x, dtype=np.float64))
    if free.shape != m.shape or (free.size and free[-1] >= x.size):
        raise ParameterError(
            f"free_mass_norm: {free.size} free DOFs, {m.size} masses, {x.size} values"
        )
    return float(_free_mass_norm_kernel(free, m, x))


def mass_norms(
    m: np.ndarray,
    a1: np.ndarray,
    a0: np.ndarray,
    u1: np.ndarray,
    u0: np.ndarray,
    v0: np.ndarray,
    v1: np.ndarray,
) -> tuple[float, float, float, float]:
    """``(da^T M da, du^T M du, v0^T M v0, v1^T M v1)`` with da = a1 - a0, du = u1 - u0,
    for a lumped mass m (3n,) over all DOFs (zero at the fixed ones) and (n,3) arrays."""
    flat = [np.ravel(np.asarray(x, dtype=np.float64)) for x in (a1, a0, u1, u0, v0, v1)]
    if any(x.size != m.size for x in flat):
        raise ParameterError(
            f"mass_norms: arrays of {[x.size for x in flat]} values for {m.size} DOFs"
        )
    return _mass_norms_kernel(m, *flat)


class ImplicitEulerKernels:
    """The right-hand side and the update of an implicit Euler step with a lumped mass.

    Parameters
    ----------
    free_dofs : (f,) free DOF indices ``3 * node + component``.
    mass : (f,) the lumped mass matrix's diagonal over the free DOFs.
    dt : time step h (s).
    rayleigh : (alpha, beta) of the damping alpha M + beta K.
    n_nodes : nodes of the (n,3) arrays.
    low_rank : (U (f,q) sparse, C (q,q)): an added mass U C U^T over the free DOFs
        (`nnwarp.sim.linear.DiagonalPlusLowRank`: substructuring's rigid inertia of the
        domains a domain carries), or None. Its products are compiled sparse loops, in
        scipy's order of U's entries (C's product in another order than BLAS's:
        round-off only).
    """

    def __init__(
        self,
        free_dofs: np.ndarray,
        mass: np.ndarray,
        dt: float,
        rayleigh: tuple[float, float],
        n_nodes: int,
        low_rank: tuple[sp.spmatrix, np.ndarray] | None = None,
    ) -> None:
        self.free = np.ascontiguousarray(free_dofs, dtype=np.int64)
        self.mass = np.ascontiguousarray(mass, dtype=np.float64)
        if self.mass.shape != self.free.shape:
            raise ParameterError(
                f"the lumped mass has {self.mass.size} entries for {self.free.size} free DOFs"
            )
        self.h = float(dt)
        self.alpha, self.beta = (float(c) for c in rayleigh)
        self.n_nodes = int(n_nodes)
        fixed = np.ones(3 * self.n_nodes, dtype=bool)
        fixed[self.free] = False
        self.fixed = np.flatnonzero(fixed).astype(np.int64)
        self.low_rank = None if low_rank is None else self._low_rank(*low_rank)
        c_m, c_c = 1.0 / self.h**2, 1.0 / self.h  # `ImplicitEuler.coefficients`
        self.c_mass = c_m + c_c * self.alpha
        self.c_stiff = 1.0 + c_c * self.beta

    def _low_rank(self, U: sp.spmatrix, C: np.ndarray) -> tuple:
        """U's and U^T's CSR arrays (int64, float64) and C, checked against the DOFs."""
        U = sp.csr_matrix(U, dtype=np.float64)
        C = np.ascontiguousarray(C, dtype=np.float64)
        if U.shape[0] != self.free.size or C.shape != (U.shape[1], U.shape[1]):
            raise ParameterError(
                f"the added mass U C U^T has U {U.shape}, C {C.shape} for {self.free.size}"
                " free DOFs"
            )
        Ut = U.T.tocsr()
        arrays = []
        for A in (U, Ut):
            A.sort_indices()
            arrays += [A.indptr.astype(np.int64), A.indices.astype(np.int64), A.data.copy()]
        return (*arrays, C)

    def _flat(self, x: np.ndarray, what: str) -> np.ndarray:
        x = np.ascontiguousarray(x, dtype=np.float64).reshape(-1)
        if x.size != 3 * self.n_nodes:
            raise ParameterError(f"{what} must have shape ({self.n_nodes}, 3), got {x.size} values")
        return x

    def rhs(
        self, forces: np.ndarray, u0: np.ndarray, v0: np.ndarray, ku0: np.ndarray
    ) -> np.ndarray:
        """(f,) right-hand side for forces, u0, v0 (n,3) and K u0 (f,) of the free DOFs."""
        out = np.empty(self.free.size)
        args = (
            self.free,
            self._flat(forces, "forces"),
            self._flat(u0, "u0"),
            self._flat(v0, "v0"),
            self.mass,
            np.ascontiguousarray(ku0, dtype=np.float64),
            self.h,
            self.alpha,
            self.beta,
        )
        if self.low_rank is None:
            _rhs_kernel(*args, out)
        else:
            _rhs_low_rank_kernel(*args, self.low_rank, out)
        return out

    def advance(
        self, u1: np.ndarray, u0: np.ndarray, v0: np.ndarray, rhs: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(u, v, acc) (n,3) after the step to u1 (f,) from u0, v0 (n,3), zero at the
        fixed DOFs, and K u1 (f,) from the step's right-hand side rhs (f,)."""
        n3 = 3 * self.n_nodes
        u, v, acc = np.empty(n3), np.empty(n3), np.empty(n3)  # the kernel writes every DOF
        ku1 = np.empty(self.free.size)
        u1 = np.ascontiguousarray(u1, dtype=np.float64)
        added = np.empty(0)
        if self.low_rank is not None:
            added = np.empty(self.free.size)
            _low_rank_kernel(*self.low_rank, u1, added)
        _advance_kernel(
            self.free,
            self.fixed,
            u1,
            self._flat(u0, "u0"),
            self._flat(v0, "v0"),
            np.ascontiguousarray(rhs, dtype=np.float64),
            self.mass,
            added,
            self.h,
            self.c_mass,
            self.c_stiff,
            u,
            v,
            acc,
            ku1,
        )
        return u.reshape(-1, 3), v.reshape(-1, 3), acc.reshape(-1, 3), ku1

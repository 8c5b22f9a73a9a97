"""Sparse Cholesky factorization: factor once, solve many times.

NNWarp's whole speed comes from the linear simulator's constant system matrix, which is
factorized once and then solved against every time step's right-hand side. Newton's
method reuses the symbolic analysis and repeats only the numeric factorization.

Backends: CHOLMOD (supernodal, through scikit-sparse) by default; cholespy (pure pip)
when scikit-sparse cannot be imported. `Cholesky.backend` reports which one runs.

A supernodal CHOLMOD factor that is solved with many times (a simulator's constant
system matrix, full FEM's lagged factor) is repacked after `COMPILE_AFTER` solves for
the compiled triangular solves of `nnwarp.solvers.supernodal` (numba; on two threads
when that is faster): on the authors' dragon 4.3 ms a solve against CHOLMOD's 9.6 ms.
`Cholesky.solver` says which solve runs. ``Cholesky(A, dtype=np.float32)`` stores the
repacked factor in float32 (the sweeps still sum in float64): half the memory a solve
streams, the solution within about 1e-7 relative of the float64 one (measured on the
dragon; `nnwarp.solvers.supernodal`). CHOLMOD's own solves, before the repacking and
without numba, stay float64.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from nnwarp.errors import FactorizationError
from nnwarp.solvers import supernodal

try:  # pragma: no cover - exercised by whichever backend is installed
    from sksparse import cholmod as _cholmod
except ImportError:  # pragma: no cover
    _cholmod = None

try:  # pragma: no cover
    import cholespy as _cholespy
except ImportError:  # pragma: no cover
    _cholespy = None


SUPERNODAL_MIN_DOFS = 10_000

COMPILE_AFTER = 10
"""Solves of one numeric factorization after which a supernodal CHOLMOD factor is
repacked for the compiled solves (`compiled="auto"`). Repacking the dragon's factor
takes 85-90 ms, about 17 of the 5 ms a compiled solve saves, so a factor solved a few
times (a Newton iteration's own) keeps CHOLMOD's solve."""

SYMMETRY_TOL = 1e-10
"""Largest |A - A^T| entry accepted, relative to the largest |A| entry: assembled
stiffness and system matrices are symmetric to round-off (a few ulps)."""


def available_backends() -> list[str]:
    """Names of the Cholesky backends importable here, preferred first."""
    names = []
    if _cholmod is not None:
        names.append("cholmod")
    if _cholespy is not None:
        names.append("cholespy")
    return names


def default_backend() -> str:
    """The backend `Cholesky` uses when none is named."""
    names = available_backends()
    if not names:
        raise FactorizationError(
            "no sparse Cholesky backend: install scikit-sparse (needs libsuitesparse-dev)"
            " or cholespy"
        )
    return names[0]


def check_backend(backend: str | None) -> str:
    """The backend `Cholesky` would use for `backend` (None: the default); raises
    `FactorizationError` when it is unknown or not installed."""
    name = backend or default_backend()
    if name not in ("cholmod", "cholespy"):
        raise FactorizationError(f"unknown Cholesky backend {name!r}")
    if name not in available_backends():
        raise FactorizationError(f"Cholesky backend {name!r} is not installed")
    return name


def _as_csc(A: sp.spmatrix) -> sp.csc_matrix:
    """A as canonical float64 CSC (sorted, duplicates summed on a copy: CHOLMOD took
    unsummed duplicates as other entries, 98 % off where cholespy solved it), refused
    where it is not square or holds a value that is not finite (CHOLMOD's supernodal
    factorization took a NaN and solved to NaN, unsaid)."""
    A = sp.csc_matrix(A, dtype=np.float64)
    if A.shape[0] != A.shape[1]:
        raise FactorizationError(f"matrix must be square, got shape {A.shape}")
    if A.shape[0] == 0:
        raise FactorizationError("matrix is empty (0 x 0): nothing to factorize")
    if not A.has_canonical_format:
        A = A.copy()  # the caller's matrix is left as it is
        A.sum_duplicates()  # sorts too
    if not np.isfinite(A.data).all():
        raise FactorizationError("matrix holds values that are not finite (NaN or inf)")
    return A


def _mirror(A: sp.csc_matrix) -> np.ndarray | None:
    """(nnz,) the slot of each entry's transposed twin in canonical CSC A's data, or None
    where A's pattern is not symmetric."""
    slots = sp.csc_matrix((np.arange(A.nnz, dtype=np.float64), A.indices, A.indptr), A.shape)
    twin = slots.T.tocsc()
    twin.sort_indices()
    if not (np.array_equal(twin.indptr, A.indptr) and np.array_equal(twin.indices, A.indices)):
        return None
    return twin.data.astype(np.int64)


def _check_symmetric(A: sp.csc_matrix, mirror: np.ndarray | None) -> None:
    """Refuse a canonical CSC A that is not symmetric (`SYMMETRY_TOL`), naming an entry:
    every backend reads one triangle, so a non-symmetric matrix, or one triangle alone,
    was solved as another (residuals 0.26-0.88 of the right-hand side), unsaid. mirror:
    `_mirror(A)` (None: a pattern that is not symmetric, checked entry by entry)."""
    if mirror is not None:
        gap = np.abs(A.data - A.data[mirror])
        rows, cols = A.indices, None  # (an entry's column: from indptr, if needed)
    else:  # (a triangle alone: its largest entry's twin is missing)
        G = abs(A - A.T).tocoo()
        gap, rows, cols = G.data, G.row, G.col
    if gap.size == 0 or gap.max() <= SYMMETRY_TOL * np.abs(A.data).max(initial=0.0):
        return
    k = int(np.argmax(gap))
    i = int(rows[k])
    j = int(np.searchsorted(A.indptr, k, side="right") - 1) if cols is None else int(cols[k])
    raise FactorizationError(
        f"matrix is not symmetric: A[{i},{j}] = {A[i, j]:.6g} but A[{j},{i}] = {A[j, i]:.6g}"
        " (give the whole matrix, not one triangle)"
    )


class Cholesky:
    """Factorization A = L L^T of a sparse symmetric positive-definite matrix.

    Parameters
    ----------
    A : (n,n) sparse symmetric positive-definite matrix.
    backend : "cholmod" or "cholespy"; default the first available.
    mode : CHOLMOD's factorization kind; "auto" picks supernodal above
        `SUPERNODAL_MIN_DOFS` unknowns and simplicial below. Measured here: the beam
        (2.9k DOFs) 5.1 ms simplicial against 11.7 ms supernodal on one thread; the
        dragon (41k DOFs) 164 ms supernodal against 476 ms simplicial.
    compiled : the compiled supernodal solves (`nnwarp.solvers.supernodal`) for a
        supernodal CHOLMOD factor: "auto" from its `COMPILE_AFTER`-th solve on, True
        from the first, False never. Without numba, or with another backend or
        simplicial mode, CHOLMOD's (or cholespy's) own solve runs.
    dtype : np.float64 (default) or np.float32: how the compiled solves store L's
        values (`nnwarp.solvers.supernodal.SupernodalSolve`); names accepted.

    Notes
    -----
    `refactor(A)` redoes only the numeric factorization for a matrix with the same
    sparsity pattern (the symbolic analysis and fill-reducing ordering are kept).
    """

    def __init__(
        self,
        A: sp.spmatrix,
        backend: str | None = None,
        mode: str = "auto",
        compiled: bool | str = "auto",
        dtype: type = np.float64,
    ) -> None:
        self.backend = check_backend(backend)
        self.dtype = supernodal.check_dtype(dtype)
        if mode not in ("auto", "supernodal", "simplicial"):
            raise FactorizationError(f"unknown CHOLMOD mode {mode!r}")
        if compiled not in (True, False, "auto"):
            raise FactorizationError(f"compiled must be True, False or 'auto', got {compiled!r}")
        self.mode = mode
        self.compiled = compiled
        A = _as_csc(A)
        self.n = A.shape[0]
        self._pattern = (A.indptr.copy(), A.indices.copy())
        self._mirror = _mirror(A)
        _check_symmetric(A, self._mirror)
        if self.backend == "cholmod":
            kind = self.mode
            if kind == "auto":
                kind = "supernodal" if self.n > SUPERNODAL_MIN_DOFS else "simplicial"
            self.mode = kind
            self._factor = _cholmod.analyze(A, mode=kind)
        self._numeric(A)

    def _numeric(self, A: sp.csc_matrix) -> None:
        self._packed: supernodal.SupernodalSolve | None = None
        self._solves = 0
        if self.backend == "cholmod":
            try:
                self._factor.cholesky_inplace(A)
            except _cholmod.CholmodNotPositiveDefiniteError as exc:
                raise FactorizationError(f"matrix is not positive definite: {exc}") from None
            if self.mode == "simplicial":
                # CHOLMOD's simplicial path computes L D L^T, which does not stop at a
                # negative pivot; check D so an indefinite matrix is reported, not solved.
                d_min = float(self._factor.D().min())
                if not d_min > 0.0:
                    raise FactorizationError(
                        f"matrix is not positive definite (smallest LDL^T pivot {d_min:.3e})"
                    )
        else:
            try:
                self._solver = _cholespy.CholeskySolverD(
                    self.n,
                    A.indptr.astype(np.int32),
                    A.indices.astype(np.int32),
                    np.ascontiguousarray(A.data),
                    _cholespy.MatrixType.CSC,
                )
            except (ValueError, RuntimeError) as exc:
                raise FactorizationError(f"matrix is not positive definite: {exc}") from None
            probe = np.ones(self.n)
            x = self.solve(probe)
            if not np.all(np.isfinite(x)):
                raise FactorizationError("matrix is not positive definite (cholespy)")

    def same_pattern(self, A: sp.spmatrix) -> bool:
        """Whether A has the sparsity pattern this factor was analysed for (`refactor`)."""
        return self._same_pattern(_as_csc(A))

    def _same_pattern(self, A: sp.csc_matrix) -> bool:
        return A.shape[0] == self.n and (
            np.array_equal(A.indptr, self._pattern[0])
            and np.array_equal(A.indices, self._pattern[1])
        )

    def refactor(self, A: sp.spmatrix) -> None:
        """Numeric refactorization of a matrix with the pattern of the first one."""
        A = _as_csc(A)
        if not self._same_pattern(A):
            raise FactorizationError("refactor needs the same sparsity pattern as the analysis")
        _check_symmetric(A, self._mirror)
        self._numeric(A)

    def solve(self, b: np.ndarray) -> np.ndarray:
        """Solve A x = b for b of shape (n,) or (n,k)."""
        b = np.asarray(b, dtype=np.float64)
        if b.ndim not in (1, 2):
            raise FactorizationError(f"right-hand side must be (n,) or (n,k), got shape {b.shape}")
        if b.shape[0] != self.n:
            raise FactorizationError(f"right-hand side has {b.shape[0]} rows, matrix has {self.n}")
        if self.backend == "cholmod":
            if self._packed is None and self._repack_now():
                self._packed = supernodal.SupernodalSolve(
                    self._factor.L(), self._factor.P(), fallback=self._factor, dtype=self.dtype
                )
            self._solves += 1
            if self._packed is not None:
                return self._packed.solve(b)
            return self._factor(b)
        x = np.zeros_like(b, order="C")
        self._solver.solve(np.ascontiguousarray(b), x)
        return x

    __call__ = solve

    def solve_backend(self, b: np.ndarray) -> np.ndarray:
        """The backend's own solve of A x = b, never the compiled sweeps (for timing
        them against it, `benchmarks/runtime.py`)."""
        b = np.asarray(b, dtype=np.float64)
        if self.backend == "cholmod":
            return self._factor(b)
        return self.solve(b)

    def _repack_now(self) -> bool:
        if self.compiled is False or self.mode != "supernodal" or not supernodal.available():
            return False
        return self.compiled is True or self._solves >= COMPILE_AFTER

    @property
    def solver(self) -> str:
        """The solve that ran last: "cholmod", "cholespy", "compiled, 1 thread",
        "compiled, 2 threads" (", float32 factor" added when stored so), or
        "cholmod (timed faster)" (a repacked factor's `KernelChoice` picked CHOLMOD's
        own solve)."""
        if self.backend != "cholmod" or self._packed is None:
            return self.backend
        stored = ", float32 factor" if self._packed.dtype == np.float32 else ""
        return {
            "serial": "compiled, 1 thread" + stored,
            "parallel": f"compiled, {supernodal.THREADS} threads" + stored,
            "fallback": "cholmod (timed faster)",
        }[self._packed.last_kernel]

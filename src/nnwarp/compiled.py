"""numba where it is installed: the one optional compiler of the library's kernels.

numba is optional (the ``fast`` extra). The kernel modules (`nnwarp.nn.fused`,
`nnwarp.fem.fused`, `nnwarp.sim.fused_step`, `nnwarp.sim.fused_frames`,
`nnwarp.substructure.step_kernels`, `nnwarp.solvers.supernodal`, and
`nnwarp.sim.run`'s frame sums) take their decorators from `jit`; without numba it
leaves the kernels plain Python, `available` and the modules' ``available()`` say False
and their callers take the numpy paths.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, TypeVar

try:  # pragma: no cover - exercised where numba is installed (the fast extra)
    import numba
except ImportError:  # pragma: no cover
    numba = None

__all__ = ["available", "jit", "numba", "one_thread", "prange"]

prange = numba.prange if numba is not None else range
"""numba's parallel range inside a parallel kernel (the builtin range without numba)."""


_F = TypeVar("_F", bound=Callable[..., Any])


def available() -> bool:
    """Whether numba is installed (importable), so that the kernels `jit` decorates run
    compiled. Each kernel module has its own ``available()`` that returns this."""
    return numba is not None


def jit(**options: Any) -> Callable[[_F], _F]:
    """A decorator that compiles a kernel with ``numba.njit(**options)`` where numba is
    installed and returns the kernel unchanged where it is not::

        _jit = jit(cache=True, nogil=True)

        @_jit
        def _kernel(x): ...

    Without numba the kernel runs the same code as plain Python, slowly: callers check
    `available` (or their module's ``available()``) and take their numpy paths, while
    tests can still check the kernel's logic. A module that wants no kernel at all
    without numba writes ``_compiled = jit(...)(_kernel) if available() else None``.

    numba compiles a kernel at its first call (for the argument types of that call), so
    the kernels a kernel calls may be defined, and decorated, after it. Common options:
    ``cache=True`` (compiled once per machine: numba's on-disk cache is keyed by the
    kernel's source file, qualified name and line), ``nogil=True`` (the kernel releases
    the GIL), ``error_model="numpy"`` (a float division by zero gives inf instead of
    raising, which leaves the loops free to vectorize), ``fastmath=`` (True, or a set of
    LLVM flags such as ``{"contract"}``) and ``parallel=True`` (`prange` loops split
    over numba's threads)."""
    if numba is None:
        return _unchanged
    return numba.njit(**options)


def _unchanged(fn: _F) -> _F:
    """`jit`'s decorator without numba: the kernel itself."""
    return fn


@contextmanager
def one_thread() -> Iterator[None]:
    """Within the block, the parallel kernels launched from this thread run on one of
    numba's threads (``numba.set_num_threads(1)``; restored after): where another
    process computes on the other core (`nnwarp.substructure.parallel`), a kernel's
    second thread would wait for a core. Does nothing without numba."""
    if numba is None:
        yield
        return
    old = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(old)

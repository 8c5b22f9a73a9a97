"""numba where it is installed: the one optional compiler of the library's kernels.

numba is optional (the ``fast`` extra). The kernel modules (`nnwarp.nn.fused`,
`nnwarp.fem.fused`, `nnwarp.sim.fused_step`, `nnwarp.sim.fused_frames`,
`nnwarp.substructure.step_kernels`, `nnwarp.solvers.supernodal`) take their decorators
from `njit`; without numba it gives None, the modules' ``available()`` say False and
their callers take the numpy paths.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

try:  # pragma: no cover - exercised where numba is installed (the fast extra)
    import numba
except ImportError:  # pragma: no cover
    numba = None

__all__ = ["njit", "numba", "one_thread", "prange"]

prange = numba.prange if numba is not None else range
"""numba's parallel range inside a parallel kernel (the builtin range without numba)."""


def njit(**options: Any) -> Callable | None:
    """``numba.njit(**options)``, a decorator, or None without numba. Common options:
    ``cache=True`` (compiled once per machine), ``nogil=True``, and
    ``error_model="numpy"`` (a float division by zero gives inf instead of raising,
    which leaves the loops free to vectorize)."""
    return numba.njit(**options) if numba is not None else None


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

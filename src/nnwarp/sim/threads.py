"""How many BLAS threads a simulator's step runs with.

On a 2-core machine two OpenBLAS threads make the pre-factorized solves of the linear and
warped steps slower, not faster: the authors' dragon's NNWarp frame took 53.1 ms with two
against 31.6 ms with one (`benchmarks/runtime.py --blas-threads 2|1`, the same sitting);
between the refinement's compiled element passes the same CHOLMOD solve was 8-10 x
slower. Simulators whose step is such a solve say so with ``blas_threads = 1``, and
`nnwarp.sim.run.run_simulation` steps them under that limit (`step_threads`). Full
FEM's Newton solves run on one thread too (`FullSimulator` limits its own solves): its
iterations are mostly solves with a held factorization (`nnwarp.solvers.newton.LAGGED`),
and with two threads the dragon's frame took 325-665 ms against 230 ms. So do NNWarp's
static pose (`NNWarpSimulator.quasi_static`: the force-rotated fixed point, the warp's
repair, the refinement) and its error estimate: the dragon's fixed point (78 solves, each
beside a compiled rotation and three norms) took 0.75 s with one thread and 0.77-3.8 s
with two, in the same sitting.

The linear and the warped simulators' `step` also hold themselves to their
``blas_threads`` (`blas_at_most`, free inside `run_simulation`'s limit), so a script that
calls ``sim.step`` in its own loop gets the same speed as `run_simulation`:
`benchmarks/reduced.py` steps that way, and its dragon at r = 10 ran 124 FPS with two
BLAS threads against 287 with one (one sitting).
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from typing import Any

from threadpoolctl import ThreadpoolController

__all__ = ["blas_at_most", "one_blas_thread", "step_threads"]

_BLAS: ThreadpoolController | None = None
_BLAS_LIBS: list | None = None  # its BLAS libraries' controllers (`blas_at_most`)


def _controller() -> ThreadpoolController:
    global _BLAS
    if _BLAS is None:  # made at first use, once the BLAS libraries are loaded
        _BLAS = ThreadpoolController()
    return _BLAS


_HELD = threading.local()
"""``_HELD.limit``: the BLAS thread limit one of this module's contexts holds now in this
thread (None: none), so that `blas_at_most` inside it costs nothing."""


@contextmanager
def _holding(limit: int, context: Any) -> Iterator[None]:
    """``context`` (a limit to ``limit`` threads), recorded in `_HELD` while it lasts."""
    outer = getattr(_HELD, "limit", None)
    with context:
        _HELD.limit = limit
        try:
            yield
        finally:
            _HELD.limit = outer


def one_blas_thread() -> Any:
    """A context with the BLAS on one thread; nothing to do (a shared `nullcontext`)
    inside another of this module's contexts that holds one thread already, so the
    static pose's nested entry points (`quasi_static` -> `rotated_fixed_point`,
    `refine_static`, `static_error_estimate`) and a refined step inside `run_simulation`
    set no second limit."""
    held = getattr(_HELD, "limit", None)
    if held is not None and held <= 1:
        return _NOTHING
    return _holding(1, _controller().limit(limits=1, user_api="blas"))


def step_threads(sim: object) -> Any:
    """The context a simulator's steps run in: its ``blas_threads`` limit, else none."""
    n = getattr(sim, "blas_threads", None)
    if n is None:
        return nullcontext()
    return _holding(n, _controller().limit(limits=n, user_api="blas"))


_NOTHING = nullcontext()
"""The context `blas_at_most` gives where a limit it needs is held already (reusable)."""


def blas_at_most(n: int) -> Any:
    """A context with each BLAS library on at most n threads, the others left alone (set
    back after; the libraries' own get/set calls, cheaper than a `ThreadpoolController`
    limit). Inside `step_threads`, `one_blas_thread` or another `blas_at_most` that
    holds n threads or fewer it does nothing (the nested steps of a run: measured on the
    beam, the two calls of a step took 28 us of its 0.59 ms before), and costs one
    attribute look-up (a shared `nullcontext`, not a generator's context: 3 us less)."""
    held = getattr(_HELD, "limit", None)
    if held is not None and held <= n:
        return _NOTHING
    return _lowered(n, held)


@contextmanager
def _lowered(n: int, held: int | None) -> Iterator[None]:
    """`blas_at_most`'s context where it lowers the libraries' threads to n."""
    global _BLAS_LIBS
    if _BLAS_LIBS is None:
        _BLAS_LIBS = _controller().select(user_api="blas").lib_controllers
    lowered = []
    for lib in _BLAS_LIBS:
        threads = lib.get_num_threads()
        if threads is not None and threads > n:
            lib.set_num_threads(n)
            lowered.append((lib, threads))
    _HELD.limit = n
    try:
        yield
    finally:
        _HELD.limit = held
        for lib, threads in lowered:
            lib.set_num_threads(threads)

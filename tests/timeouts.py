"""A deadline for tests of readers that must never hang."""

from __future__ import annotations

import signal
from collections.abc import Iterator
from contextlib import contextmanager

DEADLINE_S = 10.0


@contextmanager
def deadline(seconds: float = DEADLINE_S) -> Iterator[None]:
    """Raise TimeoutError in the main thread if the block runs longer than ``seconds``."""

    def expire(signum: int, frame: object) -> None:
        raise TimeoutError(f"still running after {seconds} s (a reader loops forever?)")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)

"""Exception types raised by nnwarp.

Every error names what is wrong (file, line, element or parameter) so the user can fix
the input without reading a traceback from inside numpy.
"""

from __future__ import annotations

import math
import numbers


class NNWarpError(Exception):
    """Base class of all errors raised by nnwarp."""


def is_count(value: object) -> bool:
    """Whether ``value`` is an integer (Python's or numpy's) and not a bool, which options
    took as a count of 1 or 0: what a `ParameterError` for a count checks."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def real_number(value: object, what: str) -> float:
    """A real number (no bool, no string), as a float; ParameterError naming ``what`` and
    the value (``float()`` of a string raised a ValueError naming neither)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ParameterError(f"{what} must be a number, got {value!r}")
    return float(value)


def is_number(value: object) -> bool:
    """Whether ``value`` is a finite real number (Python's or numpy's) and not a bool: a
    string reached ``np.isfinite`` and raised its TypeError, "no" passed for True."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


def stop_mark(exc: BaseException) -> dict[str, object]:
    """What marks the figures a long job kept of its finished units when ``exc`` stopped
    it: ``{"interrupted": True}`` for Ctrl-C or SIGTERM (a `KeyboardInterrupt`), else
    ``{"error": "ConvergenceError: ..."}`` (the error's type and message)."""
    if isinstance(exc, KeyboardInterrupt):
        return {"interrupted": True}
    return {"error": f"{type(exc).__name__}: {exc}"}


class MeshError(NNWarpError, ValueError):
    """A mesh is malformed: bad indices, degenerate or unused elements, bad surface."""


class MeshFileError(MeshError):
    """A mesh or mesh-side file (anchors, domains) cannot be parsed.

    Parameters
    ----------
    path : file that failed.
    message : what is wrong.
    line : 1-based line number where the problem is, when known.
    """

    def __init__(self, path: object, message: str, line: int | None = None) -> None:
        where = f"{path}" if line is None else f"{path}, line {line}"
        super().__init__(f"{where}: {message}")
        self.path = path
        self.line = line


class ParameterError(NNWarpError, ValueError):
    """A physical or numerical parameter is out of its valid range."""


class ConvergenceError(NNWarpError, RuntimeError):
    """An iterative solver failed; carries its residual history.

    Parameters
    ----------
    message : what failed.
    history : residual norms, one per iteration.
    """

    def __init__(self, message: str, history: list[float] | None = None) -> None:
        self.history = list(history or [])
        tail = ", ".join(f"{r:.3e}" for r in self.history[-6:])
        super().__init__(
            f"{message} (residual history, last {min(6, len(self.history))}: [{tail}])"
        )


class FactorizationError(NNWarpError, RuntimeError):
    """A sparse Cholesky factorization failed (matrix not positive definite)."""


class NetFileError(NNWarpError, ValueError):
    """A network file (``.npz`` weights) is missing, corrupt, inconsistent or for another
    material.

    Parameters
    ----------
    path : file that failed.
    message : what is wrong.
    """

    def __init__(self, path: object, message: str) -> None:
        super().__init__(f"{path}: {message}")
        self.path = path


class DatasetError(NNWarpError, ValueError):
    """Training data is malformed: wrong shapes, non-finite values, too few samples."""


class TrainingError(NNWarpError, RuntimeError):
    """Training produced a net not worth keeping: its validation error is worse than
    that of the zero net (no correction at all), e.g. after a diverged optimization."""


class RenderError(NNWarpError, RuntimeError):
    """A picture or viewer cannot be made: renderer missing (install the ``render`` or
    ``view`` extra), no display or EGL, or nothing to draw."""


class SimulationError(NNWarpError, RuntimeError):
    """A time-stepped run went wrong: non-finite state or runaway kinetic energy.

    Parameters
    ----------
    message : what failed.
    frame : 0-based index of the frame at which the run stopped.
    """

    def __init__(self, message: str, frame: int) -> None:
        super().__init__(f"frame {frame}: {message}")
        self.frame = frame


class Terminated(KeyboardInterrupt):
    """The process was asked to stop (SIGTERM).

    The command line raises it in the main thread from its SIGTERM handler, so that the
    same clean-up as for Ctrl-C runs (worker pools stopped, finished frames and shards
    kept); it is a `KeyboardInterrupt`, so code that cleans up after one handles both.
    """

"""The fastest of interchangeable kernels (serial, threaded, a library's), timed on the calls.

Used by NNWarp's fused warp (`nnwarp.nn.fused.FusedWarp`) and the compiled triangular
solves (`nnwarp.solvers.supernodal.SupernodalSolve`): which of a serial and a two-thread
kernel is faster depends on the model, the machine and its load, so it is measured on
the work itself rather than assumed.
"""

from __future__ import annotations

import numpy as np

from nnwarp.errors import ParameterError

__all__ = ["KernelChoice"]


class KernelChoice:
    """The fastest of ``kernels`` interchangeable kernels, timed on the calls themselves.

    The kernels are run in turn for ``trials`` calls each; the one with the lowest
    median time is kept for the next ``every`` calls, after which all are probed
    again. The probes cost at most ``trials`` calls of each slower kernel per ``every``.
    The first probe also runs each kernel ``warmup`` times unrecorded: the first calls
    of the threaded kernel on a new model pay for the memory its threads touch first
    (measured on the dragon: four calls of 10-16 ms, then 2.3 ms against the serial
    kernel's 3.4 ms), which would otherwise decide the choice.

    Parameters
    ----------
    trials : calls of each kernel per probe (>= 1).
    every : calls between probes (>= 1).
    warmup : unrecorded calls of each kernel before the first probe (>= 0).
    kernels : how many kernels (>= 2).

    Attributes
    ----------
    chosen : the index of the kernel kept after the last probe (0 before one).
    probes : probes completed.
    """

    def __init__(
        self, trials: int = 5, every: int = 500, warmup: int = 5, kernels: int = 2
    ) -> None:
        if trials < 1 or every < 1 or warmup < 0:
            raise ParameterError(
                f"trials and every must be >= 1 and warmup >= 0, got {trials}, {every}, {warmup}"
            )
        if kernels < 2:
            raise ParameterError(f"a choice needs kernels >= 2, got {kernels}")
        self.kernels = int(kernels)
        self.trials = int(trials)
        self.every = int(every)
        self.warmup = int(warmup)
        self.chosen = 0
        self.probes = 0
        self._times: list[list[float]] = [[] for _ in range(self.kernels)]
        self._warm = [0] * self.kernels  # unrecorded calls of each kernel so far
        self._calls = 0  # since the last probe ended

    @property
    def probing(self) -> bool:
        """Whether the calls now are a probe (the first, or one due after ``every``)."""
        return self.probes == 0 or self._calls >= self.every

    def next(self) -> int:
        """The index of the kernel to run now."""
        if not self.probing:
            return self.chosen
        if self.probes == 0 and min(self._warm) < self.warmup:
            return int(np.argmin(self._warm))
        return int(np.argmin([len(t) for t in self._times]))

    def record(self, kernel: int, seconds: float) -> None:
        """Record that kernel `kernel` (the one `next` gave) took `seconds`."""
        if not self.probing:
            self._calls += 1
            return
        if self.probes == 0 and self._warm[kernel] < self.warmup:
            self._warm[kernel] += 1
            return
        times = self._times
        times[kernel].append(float(seconds))
        if min(len(t) for t in times) >= self.trials:
            self.chosen = int(np.argmin([np.median(t) for t in times]))
            self.probes += 1
            self._calls = 0
            self._times = [[] for _ in range(self.kernels)]

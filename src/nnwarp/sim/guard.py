"""The training-coverage guard of the NNWarp simulator.

A net is only trustworthy on inputs like those it was trained on. The trainer stores the
per-feature range it saw (``feature_min`` / ``feature_max`` in the net's metadata); a
node whose 7 inputs leave that box is *outside coverage*. `CoverageGuard` decides what
happens to such nodes, counts them per frame and in total, and warns.

Policies (``on_extrapolation``):

- ``"clamp"`` (default): inputs are clamped into the box before the net is evaluated;
  counted.
- ``"warn"``: the net is evaluated on the unclamped inputs; counted, and a warning is
  issued at the first frame with nodes outside coverage (once per run, a run starting
  at `CoverageGuard.reset`, which `NNWarpSimulator.init_state` calls).
- ``"fallback"``: nodes outside coverage are warped by modal warping,
  ``u_i = W_i a_i`` with ``W_i = int_0^1 exp(t [w_i]_x) dt`` (Choi and Ko 2005, see
  `nnwarp.sim.baselines.modal_warp`), instead of the net; the others use the clamped net;
  counted.
"""

from __future__ import annotations

import warnings

import numpy as np

from nnwarp.errors import ParameterError
from nnwarp.nn.features import FEATURE_NAMES
from nnwarp.sim.baselines import modal_warp

__all__ = ["EXTRAPOLATION_POLICIES", "CoverageGuard", "modal_warp"]

EXTRAPOLATION_POLICIES: tuple[str, ...] = ("warn", "clamp", "fallback")


class CoverageGuard:
    """Counts nodes outside a net's training coverage and applies a policy to them.

    Parameters
    ----------
    coverage : (lo (7,), hi (7,)) per-feature training range, or None when the net
        records none (then no node is ever outside and nothing is clamped).
    policy : one of `EXTRAPOLATION_POLICIES`.

    Attributes
    ----------
    per_frame : number of nodes outside coverage in each frame since `reset`.
    """

    def __init__(
        self, coverage: tuple[np.ndarray, np.ndarray] | None, policy: str = "clamp"
    ) -> None:
        if policy not in EXTRAPOLATION_POLICIES:
            raise ParameterError(
                f"on_extrapolation must be one of {', '.join(EXTRAPOLATION_POLICIES)},"
                f" got {policy!r}"
            )
        if coverage is not None:
            lo = np.asarray(coverage[0], dtype=np.float64).ravel()
            hi = np.asarray(coverage[1], dtype=np.float64).ravel()
            n = len(FEATURE_NAMES)
            if lo.shape != (n,) or hi.shape != (n,) or not (lo <= hi).all():
                raise ParameterError(
                    f"coverage must be two ({n},) arrays with lo <= hi, got {lo} and {hi}"
                )
            coverage = (lo, hi)
        self.coverage = coverage
        self.policy = policy
        self.reset()

    def reset(self) -> None:
        """Zero the counters and re-arm the warning (the start of a run)."""
        self.per_frame: list[int] = []
        self.nodes_total = 0
        self.frames_outside = 0
        self.last_features: tuple[str, ...] = ()
        self._warned = False

    @property
    def clamp_range(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The range the net's inputs are clamped into (None under ``"warn"``)."""
        return None if self.policy == "warn" else self.coverage

    def outside(self, x: np.ndarray) -> np.ndarray:
        """(n,) bool mask of the nodes whose inputs x (n,7) leave the coverage box."""
        if self.coverage is None:
            return np.zeros(len(x), dtype=bool)
        lo, hi = self.coverage
        return ((x < lo) | (x > hi)).any(axis=1)

    def flags(self, x: np.ndarray) -> np.ndarray:
        """(n,) uint8 per node of inputs x (n,7): bit q set where feature q leaves the
        coverage box (all zero without a coverage)."""
        bits = np.zeros(len(x), dtype=np.uint8)
        if self.coverage is not None:
            lo, hi = self.coverage
            for q, out in enumerate(((x < lo) | (x > hi)).T):
                bits[out] |= np.uint8(1 << q)
        return bits

    def record(self, x: np.ndarray, ignore: np.ndarray | None = None) -> np.ndarray:
        """Count one frame's inputs x (n,7); warn under ``"warn"``; return the mask.

        Parameters
        ----------
        x : (n,7) network inputs.
        ignore : (k,) nodes never counted (anchors: their displacement is zero whatever
            the net says, and |a| = |w| = 0 lies below any training minimum).

        Returns
        -------
        (n,) bool mask of the nodes outside coverage.
        """
        return self.record_flags(self.flags(x), ignore, stacklevel=5)

    def record_flags(
        self, flags: np.ndarray, ignore: np.ndarray | None = None, stacklevel: int = 4
    ) -> np.ndarray:
        """`record` from the per-node feature bits of `flags` (n,) (as the fused warp,
        `nnwarp.nn.fused.FusedWarp`, gives them); returns the (n,) bool mask.
        ``stacklevel`` is the warning's (the default names the simulator's caller)."""
        mask = flags != 0
        if ignore is not None:
            mask[ignore] = False
        count = int(np.count_nonzero(mask))
        self.per_frame.append(count)
        if count:
            which = np.bitwise_or.reduce(flags[mask])
            self.last_features = tuple(
                name for q, name in enumerate(FEATURE_NAMES) if which & (1 << q)
            )
            self.nodes_total += count
            self.frames_outside += 1
            if self.policy == "warn" and not self._warned:
                self._warned = True
                warnings.warn(
                    f"NNWarp: {count} of {len(flags)} nodes are outside the net's training"
                    f" coverage at frame {len(self.per_frame) - 1} (features:"
                    f" {', '.join(self.last_features)}); the net is evaluated unclamped"
                    " (on_extrapolation='warn'). Later frames are counted in guard_stats,"
                    " not warned about again",
                    stacklevel=stacklevel,
                )
        return mask

    def apply_fallback(
        self, u: np.ndarray, a: np.ndarray, w: np.ndarray, mask: np.ndarray
    ) -> np.ndarray:
        """Under ``"fallback"``, replace u (n,3) at masked nodes by modal warping of a.

        Parameters
        ----------
        u : (n,3) net-warped displacement, modified in place and returned.
        a : (n,3) linear displacement; w : (n,3) its per-node curl.
        mask : (n,) nodes outside coverage.
        """
        if self.policy == "fallback" and mask.any():
            u[mask] = modal_warp(w[mask], a[mask])
        return u

    @property
    def stats(self) -> dict[str, object]:
        """Counters: policy, frames, frames_outside, nodes_last, nodes_total, nodes_max,
        per_frame (list) and features_last (names of the features last out of range)."""
        return {
            "policy": self.policy,
            "frames": len(self.per_frame),
            "frames_outside": self.frames_outside,
            "nodes_last": self.per_frame[-1] if self.per_frame else 0,
            "nodes_total": self.nodes_total,
            "nodes_max": max(self.per_frame, default=0),
            "per_frame": list(self.per_frame),
            "features_last": list(self.last_features),
        }

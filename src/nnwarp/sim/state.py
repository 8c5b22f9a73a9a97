"""Simulation state: plain arrays that can be saved and restored."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nnwarp.errors import ParameterError


@dataclass(frozen=True)
class State:
    """The state of a deformable body at one time.

    Parameters
    ----------
    u : (n,3) nodal displacements from rest.
    v : (n,3) nodal velocities.
    acc : (n,3) nodal accelerations (used by Newmark).
    time : simulated time in seconds.
    aux : extra arrays a simulator carries between steps (e.g. NNWarp's linear state).
    """

    u: np.ndarray
    v: np.ndarray
    acc: np.ndarray
    time: float = 0.0
    aux: dict[str, np.ndarray] = field(default_factory=dict)

    @staticmethod
    def at_rest(n_nodes: int) -> State:
        z = np.zeros((n_nodes, 3))
        return State(z, z.copy(), z.copy())

    def check(self, n_nodes: int) -> State:
        """Itself, when u, v and acc are (n_nodes, 3) arrays.

        Raises
        ------
        ParameterError
            Naming the array and its shape (a state of another mesh was stepped without
            a word, or failed deep inside numpy).
        """
        for name in ("u", "v", "acc"):
            shape = np.shape(getattr(self, name))
            if shape != (n_nodes, 3):
                raise ParameterError(
                    f"state.{name} has shape {shape}, this simulator's mesh needs"
                    f" ({n_nodes}, 3): a state of another mesh?"
                )
        return self

    def as_arrays(self) -> dict[str, np.ndarray]:
        """Flat dict of arrays, e.g. for `np.savez`."""
        out = {"u": self.u, "v": self.v, "acc": self.acc, "time": np.array(self.time)}
        out.update({f"aux_{k}": a for k, a in self.aux.items()})
        return out

    @staticmethod
    def from_arrays(arrays: dict[str, np.ndarray]) -> State:
        aux = {k[4:]: np.asarray(a) for k, a in arrays.items() if k.startswith("aux_")}
        return State(
            np.asarray(arrays["u"]),
            np.asarray(arrays["v"]),
            np.asarray(arrays["acc"]),
            float(arrays["time"]),
            aux,
        )


def check_pose(u: object, n_nodes: int, what: str = "displacement") -> np.ndarray:
    """(n,3) float64 of a nodal array u (a pose, a start, a carried state array).

    Raises
    ------
    ParameterError
        Naming ``what`` where u is not an (n_nodes, 3) array of finite numbers (the first
        node that is not), instead of an IndexError deep in the assembly or a NaN result.
    """
    try:
        a = np.asarray(u, dtype=np.float64)
    except (TypeError, ValueError):
        raise ParameterError(f"{what} must be an ({n_nodes}, 3) array of numbers") from None
    if a.shape != (n_nodes, 3):
        raise ParameterError(f"{what} must have shape ({n_nodes}, 3), got {a.shape}")
    if not np.isfinite(a).all():
        node = int(np.flatnonzero(~np.isfinite(a).all(axis=1))[0])
        raise ParameterError(f"{what} of node {node} is not finite: {a[node].tolist()}")
    return a


def check_state(state: object, n_nodes: int) -> State:
    """`state` when it is a `State` of a mesh of ``n_nodes`` nodes (`State.check`).

    Raises
    ------
    ParameterError
        Naming what it is instead (``None`` or a displacement array failed with an
        AttributeError inside the step), or the array and its shape.
    """
    if not isinstance(state, State):
        raise ParameterError(
            "state must be a State (the simulator's init_state() or a step's result),"
            f" got {type(state).__name__}"
        )
    return state.check(n_nodes)

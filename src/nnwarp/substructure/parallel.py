"""The stacked domains' NNWarp step split over two processes.

Within one substructured step the domains are independent: each is clamped in its own
frame and loaded by forces fixed before the step (`nnwarp.substructure.simulate`), and
the stacked system matrix is block-diagonal. So the domains can be cut into two groups
of about equal size, each group with its own factorization and its own NNWarp step, and
the two steps run at once: one in this process, one in a worker process. The result is
the same as the single-process step to round-off (the blocks of a block-diagonal factor
are independent).

A worker is a fresh interpreter (so nothing of this process's threads or locks is
inherited, and the caller's script is not imported again) that builds its group's
simulator from a `GroupRecipe` and then serves steps. Arrays travel through one
shared-memory block; only short messages go through the pipe. The worker keeps the
state it returned last, so a run that steps from the state it was just given (the usual
loop) sends no state at all and keeps the caches of the linear step
(`LinearSimulator.step`, `NNWarpSimulator` curl) warm. Errors raised in the worker are
raised again here with their type and message. The set-up and the messages are Python
objects sent through `multiprocessing`'s connection over a private socket pair between
this process and the child it started; nothing is read from a file.

Measured (`benchmarks/runtime.py`, 2 cores): the dragon's substructured frame 17.0 ms in
one process, 11.4 ms split over two; the armadillo 19.0 and 11.8 ms. This process's BLAS
is held to one thread while the worker runs (two threads on two busy cores took the
dragon's local half from 8.4 to 14.6 ms).
"""

from __future__ import annotations

import builtins
import multiprocessing
import os
import signal
import subprocess
import sys
import traceback
import weakref
from dataclasses import dataclass
from multiprocessing.shared_memory import SharedMemory
from typing import TYPE_CHECKING, Any

import numpy as np

from nnwarp import errors
from nnwarp.compiled import numba, one_thread
from nnwarp.errors import ParameterError, SimulationError
from nnwarp.sim.state import State
from nnwarp.sim.threads import one_blas_thread
from nnwarp.substructure.stacked import StackedDomains, group_simulator

if TYPE_CHECKING:
    from nnwarp.mesh.tetmesh import TetMesh
    from nnwarp.nn.mlp import MLP
    from nnwarp.sim.linear import LowRankMass
    from nnwarp.sim.nnwarp import NNWarpSimulator
    from nnwarp.substructure.domains import Domains

__all__ = ["GroupRecipe", "GroupWorker", "SplitStep", "balanced_groups", "merge_guard_stats"]

STATE_KEYS = ("u", "v", "acc", "u_linear", "v_linear", "acc_linear")
"""The (n,3) arrays of a group's NNWarp state, in their shared-memory order."""

WORKER_START_SECONDS = 600.0
"""How long the worker may take to build its group's simulator before it is given up."""


def balanced_groups(domains: Domains, sizes: np.ndarray) -> tuple[list[int], list[int]]:
    """Two groups of domains with about equal total size (largest first, each domain
    into the lighter group); the root's group first.

    Parameters
    ----------
    domains : the decomposition (at least two domains).
    sizes : (d,) the cost of each domain, e.g. its node count.
    """
    if domains.n_domains < 2:
        raise ParameterError("two workers need at least two domains")
    groups: tuple[list[int], list[int]] = ([], [])
    load = [0.0, 0.0]
    for k in np.argsort(-np.asarray(sizes, dtype=np.float64), kind="stable"):
        g = int(np.argmin(load))
        groups[g].append(int(k))
        load[g] += float(sizes[k])
    first, second = groups if domains.root in groups[0] else groups[::-1]
    rank = {int(k): i for i, k in enumerate(domains.order)}
    return sorted(first, key=rank.__getitem__), sorted(second, key=rank.__getitem__)


@dataclass(frozen=True)
class GroupRecipe:
    """Everything a worker needs to build its group's `NNWarpSimulator`
    (`nnwarp.substructure.simulate.group_simulator`).

    Parameters
    ----------
    mesh, anchors, domains : the whole model, as given to `SubstructuredSimulator`.
    order : (d,) the stacking order (`StackedDomains`).
    members : the group's domains.
    net : the per-node network.
    options : keyword arguments of `NNWarpSimulator` (material, integrator, field, ...).
    added_mass : the group's rigid added mass, on its own DOFs, or None.
    """

    mesh: TetMesh
    anchors: np.ndarray
    domains: Domains
    order: np.ndarray
    members: list[int]
    net: MLP
    options: dict[str, Any]
    added_mass: LowRankMass | None


def _error_from(kind: str, message: str, frame: int | None) -> Exception:
    """The error a worker reported: the nnwarp or builtin exception type named `kind`
    with `message` (a `SimulationError` keeps its frame), else an `NNWarpError`."""
    message = f"in the domain-group worker: {message}"
    if kind == "SimulationError":
        return SimulationError(message, -1 if frame is None else frame)
    cls = getattr(errors, kind, None) or getattr(builtins, kind, None)
    if isinstance(cls, type) and issubclass(cls, Exception):
        try:
            return cls(message)
        except TypeError:
            pass
    return errors.NNWarpError(f"{kind}: {message}")


def _report(conn: Any, seq: int, exc: Exception, detail: str = "") -> None:
    """Send an exception back as (kind, message, frame), answering command ``seq``."""
    frame = getattr(exc, "frame", None)
    text = str(exc)
    if isinstance(exc, SimulationError):
        text = text.removeprefix(f"frame {exc.frame}: ")
    conn.send((seq, ("error", type(exc).__name__, text + detail, frame)))


def _serve(conn: Any, recipe: GroupRecipe, shm: SharedMemory, n_nodes: int) -> None:
    """Worker main loop: build the group's simulator, then answer commands."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)  # two processes share the two cores: one BLAS thread,
    if numba is not None:  # and one of numba's for the parallel kernels
        numba.set_num_threads(1)
    try:
        buf = np.ndarray((2 * len(STATE_KEYS) + 1, n_nodes, 3), dtype=np.float64, buffer=shm.buf)
        inputs, forces, outputs = buf[: len(STATE_KEYS)], buf[len(STATE_KEYS)], buf[-6:]
        try:
            stacked = StackedDomains(recipe.mesh, recipe.domains, recipe.anchors, recipe.order)
            sim = group_simulator(
                stacked, recipe.members, recipe.net, recipe.options, recipe.added_mass
            )
        except Exception as exc:  # noqa: BLE001 - sent back, raised there
            _report(conn, 0, exc, "\n" + traceback.format_exc())
            return
        conn.send((0, ("ready", sim.linear.factor_seconds)))  # (0: the build's answer)
        last: State | None = None
        while True:
            try:
                seq, *message = conn.recv()
            except EOFError:
                return
            command = message[0]
            try:
                if command == "step":
                    _, fresh, t = message
                    if not fresh and last is None:
                        raise SimulationError(
                            "the worker holds no state to go on from (send the state)", -1
                        )
                    if fresh:
                        a = [inputs[i].copy() for i in range(len(STATE_KEYS))]
                        aux = dict(zip(STATE_KEYS[3:], a[3:], strict=True))
                        last = State(a[0], a[1], a[2], t, aux)
                    last = sim.step(last, forces.copy())
                    for i, key in enumerate(STATE_KEYS):
                        outputs[i] = last.aux[key] if i >= 3 else getattr(last, key)
                    conn.send((seq, ("ok", last.time)))
                elif command == "init":
                    sim.init_state()
                    last = None
                    conn.send((seq, ("ok", None)))
                elif command == "field":
                    sim.set_field(message[1])
                    conn.send((seq, ("ok", None)))
                elif command == "stats":
                    conn.send((seq, ("ok", sim.guard_stats)))
                elif command == "close":
                    conn.send((seq, ("ok", None)))
                    return
                else:
                    raise ParameterError(f"unknown command {command!r}")
            except Exception as exc:  # noqa: BLE001 - sent back, raised there
                last = None
                _report(conn, seq, exc)
    finally:
        try:
            shm.close()
        except BufferError:  # views of it still alive; the process is ending anyway
            pass


def _shut(process: subprocess.Popen, conn: Any, shm: SharedMemory) -> None:
    """Stop a worker and free its shared memory (also run when its owner is collected)."""
    try:
        if process.poll() is None:
            conn.send((-1, "close"))  # (numbered as every command; -1: none awaits it)
            if conn.poll(5.0):
                conn.recv()
    except (OSError, EOFError):
        pass
    try:
        process.wait(5.0)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait(1.0)
    conn.close()
    try:
        shm.close()
    except BufferError:  # arrays still view it: the mapping goes with them
        pass
    try:
        shm.unlink()
    except FileNotFoundError:
        pass


def worker_main() -> None:
    """Entry of the worker process: ``argv`` = (pipe fd, shared-memory name, nodes)."""
    from multiprocessing import resource_tracker
    from multiprocessing.connection import Connection

    # Ctrl-C reaches the terminal's whole process group: the parent owns the interrupt
    # and closes this worker (`GroupWorker.close`); here it printed a KeyboardInterrupt
    # traceback beside the parent's "interrupted; finished work is kept".
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    fd, shm_name, n_nodes = sys.argv[1], sys.argv[2], int(sys.argv[3])
    conn = Connection(int(fd))
    try:
        recipe = conn.recv()
    except Exception as exc:  # noqa: BLE001 - e.g. a force field class defined in a script
        _report(conn, 0, exc, " (while reading the domain group's set-up in the worker)")
        return
    shm = SharedMemory(name=shm_name)
    # The block is the parent's to unlink; this process only borrows it.
    resource_tracker.unregister(shm._name, "shared_memory")  # noqa: SLF001
    _serve(conn, recipe, shm, n_nodes)


class GroupWorker:
    """One group's NNWarp step in a worker process (a fresh interpreter).

    Parameters
    ----------
    recipe : what the worker builds.
    n_nodes : the group's stacked node count.

    Attributes
    ----------
    factor_seconds : the worker's factorization time.
    steps : steps the worker finished.
    """

    def __init__(self, recipe: GroupRecipe, n_nodes: int) -> None:
        self.n_nodes = int(n_nodes)
        count = 2 * len(STATE_KEYS) + 1
        self._shm = SharedMemory(create=True, size=8 * count * self.n_nodes * 3)
        buf = np.ndarray((count, self.n_nodes, 3), dtype=np.float64, buffer=self._shm.buf)
        self.inputs, self.forces, self.outputs = buf[:6], buf[6], buf[7:]
        self._conn, child = multiprocessing.Pipe()
        # A fresh interpreter (not a fork, and not multiprocessing's spawn, which would
        # import the caller's __main__ again): it inherits only the pipe's other end.
        env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
        # SIGINT ignored first: the import takes a while, and a Ctrl-C then printed a
        # 40-line traceback (`worker_main` ignores it too, for other entries)
        code = (
            "import signal; signal.signal(signal.SIGINT, signal.SIG_IGN);"
            " from nnwarp.substructure.parallel import worker_main; worker_main()"
        )
        self._process = subprocess.Popen(
            [sys.executable, "-c", code, str(child.fileno()), self._shm.name, str(self.n_nodes)],
            pass_fds=(child.fileno(),),
            env=env,
        )
        child.close()
        self._closer = weakref.finalize(self, _shut, self._process, self._conn, self._shm)
        self._conn.send(recipe)
        self.steps = 0
        self.factor_seconds = float("nan")
        self._seq = 0  # the number of the last command sent; the worker's answers echo it

    def wait_ready(self) -> None:
        """Block until the worker has built its simulator (raises its error if it failed)."""
        if not self._conn.poll(WORKER_START_SECONDS):
            self.close()
            raise SimulationError(
                f"the domain-group worker did not start within {WORKER_START_SECONDS:.0f} s",
                0,
            )
        self.factor_seconds = float(self._answer("building the worker's domain group"))

    def _answer(self, doing: str) -> Any:
        """The worker's answer to the last command sent. Answers to earlier commands are
        passed over: a command interrupted (Ctrl-C) before its answer was read left it
        in the pipe, and every later command read the one before's (a step 2.8 % off,
        then a TypeError on an init's None)."""
        try:
            seq, reply = self._conn.recv()
            while seq != self._seq:
                seq, reply = self._conn.recv()
        except (EOFError, OSError):
            try:
                code = self._process.wait(5.0)
            except subprocess.TimeoutExpired:
                code = None
            self.close()
            raise SimulationError(
                f"the domain-group worker died while {doing} (exit code {code})", self.steps
            ) from None
        if reply[0] == "error":
            raise _error_from(*reply[1:])
        return reply[1]

    @property
    def closed(self) -> bool:
        return not self._closer.alive

    def check_open(self) -> None:
        """Raise `ParameterError` if the worker was closed."""
        if self.closed:
            raise ParameterError(
                "the domain-group worker was closed (SubstructuredSimulator.close); build a"
                " new simulator to go on"
            )

    def _send(self, message: tuple) -> None:
        self.check_open()
        self._seq += 1
        try:
            self._conn.send((self._seq, *message))
        except OSError:  # a broken pipe: the worker is gone
            code = self._process.poll()
            self.close()
            raise SimulationError(
                f"the domain-group worker has died (exit code {code})", self.steps
            ) from None

    def call(self, *message: Any) -> Any:
        """Send one command and wait for its answer."""
        self._send(message)
        return self._answer(f"running {message[0]!r}")

    def start_step(self, fresh: bool, t: float) -> None:
        """Start a step from the state in `inputs` (fresh) or the worker's last one, under
        the forces in `forces`; `finish_step` collects it."""
        self._send(("step", bool(fresh), float(t)))

    def finish_step(self) -> float:
        """Wait for the started step; its state is then in `outputs`. Returns its time."""
        t = float(self._answer("stepping"))
        self.steps += 1
        return t

    def close(self) -> None:
        """Stop the worker process (also done when this object is collected)."""
        self.inputs = self.forces = self.outputs = None  # let the shared block go
        self._closer()


def merge_guard_stats(parts: list[dict[str, Any]]) -> dict[str, Any]:
    """Coverage counters of several groups stepped together, as if of one simulator
    (`nnwarp.sim.guard.CoverageGuard.stats`)."""
    frames = min(p["frames"] for p in parts)
    per_frame = [sum(p["per_frame"][i] for p in parts) for i in range(frames)]
    features: list[str] = []
    for p in parts:
        features += [f for f in p["features_last"] if f not in features]
    return {
        "policy": parts[0]["policy"],
        "frames": frames,
        "frames_outside": sum(1 for c in per_frame if c),
        "nodes_last": per_frame[-1] if per_frame else 0,
        "nodes_total": sum(per_frame),
        "nodes_max": max(per_frame, default=0),
        "per_frame": per_frame,
        "features_last": features,
    }


class SplitStep:
    """The stacked NNWarp step of two domain groups, the second in a `GroupWorker`; the
    `step(state, forces)` / `init_state` / `set_field` / `guard_stats` interface of the
    `NNWarpSimulator` it replaces.

    Parameters
    ----------
    local : the first group's `NNWarpSimulator` (stacked nodes ``[0, split)``).
    worker : the second group's worker (stacked nodes ``[split, N)``).
    split : the first stacked node of the second group.
    """

    def __init__(self, local: NNWarpSimulator, worker: GroupWorker, split: int) -> None:
        self.local = local
        self.worker = worker
        self.split = int(split)
        self.n_nodes = self.split + worker.n_nodes
        # (the returned state's arrays in `STATE_KEYS` order, its local part)
        self._last: tuple[list[np.ndarray], State] | None = None

    @property
    def net(self) -> MLP:
        return self.local.net

    @property
    def factor_seconds(self) -> float:
        """The longer of the two groups' factorizations (they run at once)."""
        return max(self.local.linear.factor_seconds, self.worker.factor_seconds)

    @property
    def guard_stats(self) -> dict[str, Any]:
        return merge_guard_stats([self.local.guard_stats, self.worker.call("stats")])

    def set_field(self, field: Any) -> None:
        self.local.set_field(field)
        self.worker.call("field", field)

    def init_state(self) -> State:
        self.worker.call("init")
        self._last = None
        self.local.init_state()  # (resets its coverage counters)
        z = np.zeros((self.n_nodes, 3))
        aux = {k: z.copy() for k in STATE_KEYS[3:]}
        return State(z, z.copy(), z.copy(), 0.0, aux)

    def step(self, state: State, forces: np.ndarray) -> State:
        """Advance all domains one step under local forces (N,3)."""
        self.worker.check_open()
        s = self.split
        arrays = [state.u, state.v, state.acc, *(state.aux[k] for k in STATE_KEYS[3:])]
        last = self._last
        # fresh unless this is the very state the last step returned: a state rebuilt
        # around its u (velocities zeroed) kept the worker's old ones (65 % off)
        fresh = last is None or any(a is not b for a, b in zip(arrays, last[0], strict=True))
        if fresh:
            for i, a in enumerate(arrays):
                self.worker.inputs[i] = a[s:]
            local_state = State(
                arrays[0][:s],
                arrays[1][:s],
                arrays[2][:s],
                state.time,
                {k: a[:s] for k, a in zip(STATE_KEYS[3:], arrays[3:], strict=True)},
            )
        else:
            local_state = last[1]
        self.worker.forces[:] = forces[s:]
        self._last = None  # before the start: an interrupt in it had the next step go on
        # from the worker's state of the step it started (one step ahead, 2.4 % off)
        self.worker.start_step(fresh, state.time)
        try:
            # While the worker computes on the other core, this process's BLAS and numba
            # must not start a second thread (with it, the dragon's local half took 14.6
            # ms, without 8.4).
            with one_blas_thread(), one_thread():
                local = self.local.step(local_state, forces[:s])
        finally:
            t = self.worker.finish_step()
        out = self.worker.outputs
        parts = [local.u, local.v, local.acc, *(local.aux[k] for k in STATE_KEYS[3:])]
        joined = [np.concatenate([p, out[i]]) for i, p in enumerate(parts)]
        for a in joined:  # the next step skips resending the very arrays returned here: an
            a.setflags(write=False)  # edit in place (v[:] = 0) would reach one half only
        result = State(
            joined[0],
            joined[1],
            joined[2],
            t,
            dict(zip(STATE_KEYS[3:], joined[3:], strict=True)),
        )
        self._last = (joined, local)
        return result

    def close(self) -> None:
        self.worker.close()

"""The trajectory suite: dynamics of every method against full Neo-Hookean FEM (issue 19,
the paper's Fig. 15 set-up and its under-damping limitation, Sec. 6).

Per case (a body, its material and damping) and run (scenario, integrator, time step):

- ``"drop"``: gravity switched on at t = 0 on the body at rest; it swings about its
  sagged pose;
- ``"release"``: every method starts from its own equilibrium under gravity (`loaded_state`)
  and the load is removed at t = 0: free vibration about the rest shape.

Every method is built by `nnwarp.sim.registry.build` and stepped by
`nnwarp.sim.run.run_simulation`; full and co-rotational FEM damp with the step's tangent
stiffness by default (`nnwarp.sim.setup.REFERENCE_DAMPING`), NNWarp's row has its
default dynamics fix ("auto"). Per method and run:

- ``mean_error`` / ``final_error``: the relative L2 error ``||u - u_full|| / ||u_full||``
  per frame (mean over the frames, last frame); under "release" the body passes through
  its rest shape, so the error is normalized by ``max_t ||u_full(t)||`` instead;
- the tracked node's displacement along the principal direction of full FEM's motion of
  it (the tip's centre, `nnwarp.evaluate.trajectory.tip_node`), and from its extrema
  (t = 0 counts as one: the body starts at rest):
  ``frequency`` (Hz, from the spacing of alternating extrema, half a period apart),
  ``log_decrement`` (2 x the mean log ratio of successive swings between extrema, no
  equilibrium needed; NaN with fewer than `MIN_EXTREMA` extrema: see `oscillation`),
  ``centre`` (the value the swings decay toward) and ``phase_lag`` (s) at full FEM's
  extremum nearest ``lag_at`` (3 s): the method's extremum of the same index minus full
  FEM's; ``static_equilibrium`` is the method's own static solve
  (`Simulator.equilibrium`, 0 under "release"), for reference only;
- ``ms_per_frame``: the median step time (`RunResult.seconds`).

`plot_run` overlays the tracked node's curves of one run (PNG).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import scipy.sparse.linalg as spla

from nnwarp.errors import ParameterError
from nnwarp.evaluate.trajectory import tip_node
from nnwarp.fem.loads import Gravity
from nnwarp.files import atomic_write_with
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.sim.dynamics_fix import AUTO
from nnwarp.sim.registry import build
from nnwarp.sim.run import run_simulation, start_state
from nnwarp.sim.setup import GRAVITY, REFERENCE_DAMPING, Body, Setup, Stepping
from nnwarp.sim.simulator import BuildOptions, Simulator
from nnwarp.sim.state import State

__all__ = [
    "MIN_EXTREMA",
    "SCENARIOS",
    "Case",
    "Run",
    "Variant",
    "default_variants",
    "extrema",
    "loaded_state",
    "oscillation",
    "plot_run",
    "run_case",
    "suite",
]

SCENARIOS = ("drop", "release")


@dataclass(frozen=True)
class Case:
    """A body of the suite.

    Parameters
    ----------
    name : "beam" (`nnwarp.mesh.load.load_mesh`: the box beam of ``nnwarp compare
        beam``), a generated shape of `nnwarp.mesh.generate.BEAM_KINDS` ("T", "Y",
        "box", ...), or one of the authors' models (`nnwarp.evaluate.bench.MODELS`:
        "dragon", "armadillo").
    young : Young's modulus (Pa); None: the modulus at which linear elasticity's largest
        static displacement under gravity is ``level`` x the model's diagonal.
    level : that deformation level, when ``young`` is None.
    rayleigh : (alpha, beta) Rayleigh damping.
    damping : full and co-rotational FEM's damping stiffness, "tangent" (default,
        `nnwarp.sim.setup.REFERENCE_DAMPING`, rotation invariant) or "rest".
    resolution : stem cells of a generated shape.
    """

    name: str
    young: float | None = 2e3
    level: float = 0.25
    rayleigh: tuple[float, float] = (1.0, 0.01)
    damping: str = REFERENCE_DAMPING
    resolution: tuple[int, int, int] = (30, 5, 5)

    def mesh(self) -> tuple[TetMesh, np.ndarray]:
        """(mesh, anchors (k,)) of the case."""
        from nnwarp.evaluate.bench import MODELS, load_model
        from nnwarp.mesh.generate import BEAM_KINDS
        from nnwarp.mesh.load import beam_like, load_mesh

        if self.name == "beam":  # the box training beam (as `nnwarp compare beam`)
            return load_mesh("beam")
        if self.name in MODELS:
            return load_model(self.name)
        if self.name in BEAM_KINDS and self.name != "box":
            mesh, anchors = beam_like(self.name, self.resolution)
            return TetMesh(mesh.X, mesh.tets, name=self.name), anchors
        return load_mesh(self.name, resolution=self.resolution)

    def setup(self, mesh: TetMesh, anchors: np.ndarray, run: Run) -> Setup:
        """The `Setup` of one run: Neo-Hookean body, the run's stepping, gravity."""
        young = self.young
        if young is None:
            from nnwarp.evaluate.generalization import young_for_level

            g = Gravity(GRAVITY, 1.0).nodal_forces(mesh.X, mesh.node_volumes)
            young = young_for_level(mesh, anchors, g, self.level)
        body = Body(mesh, anchors, "neo-hookean", float(young))
        stepping = Stepping(run.integrator, run.dt, self.rayleigh, self.damping)
        return Setup(body, stepping, (Gravity(GRAVITY),))


@dataclass(frozen=True)
class Run:
    """One run of a case.

    Parameters
    ----------
    scenario : "drop" or "release" (module docstring).
    integrator : "newmark" or "implicit-euler".
    dt : time step (s).
    duration : simulated seconds.
    """

    scenario: str = "drop"
    integrator: str = "newmark"
    dt: float = 1 / 30
    duration: float = 3.0

    def __post_init__(self) -> None:
        if self.scenario not in SCENARIOS:
            raise ParameterError(
                f"unknown scenario {self.scenario!r}; choose from {', '.join(SCENARIOS)}"
            )
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ParameterError(f"duration must be a number > 0, got {self.duration}")

    @property
    def frames(self) -> int:
        return max(1, int(round(self.duration / self.dt)))

    @property
    def label(self) -> str:
        return f"{self.scenario}, {self.integrator} dt 1/{round(1 / self.dt)} s"


@dataclass(frozen=True)
class Variant:
    """One row of the suite: a registry method with build options.

    Parameters
    ----------
    key : its name in results ("nnwarp", "nnwarp-r2", "nnwarp+warp-inertia", ...).
    method : a `nnwarp.sim.registry.METHODS` name.
    refine : NNWarp's refinement iterations.
    dynamics_fix : NNWarp's dynamics fix (`nnwarp.sim.dynamics_fix.DYNAMICS_FIX_CHOICES`;
        default "auto", NNWarp's default: "warp-energy-turn").
    """

    key: str
    method: str
    refine: int = 0
    dynamics_fix: str = AUTO

    def options(self) -> BuildOptions:
        return BuildOptions(refine=self.refine, dynamics_fix=self.dynamics_fix)


def default_variants(
    refine: int = 2,
    fixes: Sequence[str] = ("none", "warp-energy", "warp-inertia"),
    corotational: bool = True,
) -> list[Variant]:
    """Linear, modal, rotation-strain, co-rotational, NNWarp (its default fix, "auto"),
    NNWarp refined by ``refine`` iterations, and NNWarp (also refined) with each of
    ``fixes`` ("none": the paper's NNWarp, key "nnwarp+none")."""
    out = [
        Variant("linear", "linear"),
        Variant("modal", "modal"),
        Variant("rotation-strain", "rotation-strain"),
    ]
    if corotational:
        out.append(Variant("corotational", "corotational"))
    out.append(Variant("nnwarp", "nnwarp"))
    if refine:
        out.append(Variant(f"nnwarp-r{refine}", "nnwarp", refine=refine))
    for fix in fixes:
        out.append(Variant(f"nnwarp+{fix}", "nnwarp", dynamics_fix=fix))
        if refine:
            out.append(Variant(f"nnwarp-r{refine}+{fix}", "nnwarp", refine, fix))
    return out


def loaded_state(sim: Simulator, forces: np.ndarray) -> State:
    """The simulator's state at rest in its own equilibrium under constant forces (n,3),
    with the acceleration of the load's release (M acc = -f_int; Newmark's start).

    A warped simulator (NNWarp, modal and rotation-strain warping) carries its linear
    model's equilibrium in ``aux``: NNWarp's fixed point a = K^-1 R(a)^T f
    (`NNWarpSimulator.quasi_static`, unrefined), a warp's K^-1 f.
    """
    zero = np.zeros_like(forces)
    linear = getattr(sim, "linear", None)
    if linear is not None and hasattr(sim, "linear_state"):
        if hasattr(sim, "quasi_static"):
            u, a, _ = sim.quasi_static(forces, refine=0)
        else:
            a = linear.static_solve(forces)
            u = sim.warp(a)
        lin = linear.with_consistent_acceleration(State(a, zero, zero, 0.0), zero)
        return State(u, zero.copy(), lin.acc, 0.0, sim._aux(lin.u, lin.v, lin.acc))
    u, _ = sim.equilibrium(forces)
    u = np.asarray(u, dtype=np.float64)
    acc = zero.copy()
    body = getattr(sim, "body", None)
    if body is not None:  # M acc = -f_int(u), with the simulator's own internal forces
        f_int = getattr(sim, "internal_forces", body.internal_forces)(u)
        asm = body.assembler
        acc = asm.expand(spla.spsolve(sim.M.tocsc(), -asm.restrict(f_int)))
    return State(u, zero.copy(), acc, 0.0)


def extrema(y: np.ndarray, dt: float, prominence: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Times and values of a signal's alternating extrema, t = 0 included.

    Interior extrema are the sign changes of the first difference, refined by a parabola
    through three samples; a pair of extrema closer than ``prominence`` x the signal's
    range is dropped (round-off wiggles).

    Parameters
    ----------
    y : (T+1,) samples at t = 0, dt, 2 dt, ...
    dt : sampling interval (s).
    prominence : the smallest swing kept, relative to the range.

    Returns
    -------
    t : (E,) times (s); v : (E,) values.
    """
    y = np.asarray(y, dtype=np.float64)
    if y.ndim != 1 or len(y) < 3:
        raise ParameterError(f"need a 1-D signal of at least 3 samples, got shape {y.shape}")
    d = np.diff(y)
    idx = np.flatnonzero(d[:-1] * d[1:] < 0) + 1
    ts, vs = [0.0], [float(y[0])]
    for i in idx:
        a, b, c = y[i - 1], y[i], y[i + 1]
        den = a - 2 * b + c
        s = 0.5 * (a - c) / den if den != 0 else 0.0
        ts.append((i + s) * dt)
        vs.append(float(b - 0.25 * (a - c) * s))
    tol = prominence * max(float(np.ptp(y)), np.finfo(float).tiny)
    t, v = [ts[0]], [vs[0]]
    for ti, vi in zip(ts[1:], vs[1:], strict=True):
        if abs(vi - v[-1]) < tol:
            continue
        if len(v) >= 2 and (vi - v[-1]) * (v[-1] - v[-2]) > 0:  # same direction: extend
            t[-1], v[-1] = ti, vi
            continue
        t.append(ti)
        v.append(vi)
    return np.asarray(t), np.asarray(v)


MIN_EXTREMA = 3
"""Extrema (t = 0 included) a logarithmic decrement needs: two successive swings."""


def oscillation(y: np.ndarray, dt: float) -> dict[str, float | list]:
    """Frequency, logarithmic decrement and centre of a signal from its extrema
    (`extrema`).

    The decrement is measured on the swings between successive extrema, s_i = |v_(i+1) -
    v_i|: delta = 2 mean_i ln(s_i / s_(i+1)) (two swings a cycle). For a damped linear
    oscillation about any value c, v_i - c = (-r)^i (v_0 - c), so s_(i+1) / s_i = r, the
    very ratio of the half-cycle deviations from c: the decrement about the motion's own
    centre, without having to know it. That is the physics every method is measured by
    alike: a method's static solve (`Simulator.equilibrium`) is not where its trajectory
    settles when its steps differ from its static model (a refined NNWarp's steps follow
    full FEM to 0.02 % on the beam's drop while two static iterations stop at a tip of
    4.526 against full FEM's 4.840: deviations from it gave the refined row 0.78 x full
    FEM's decrement; over 8 s its swings' centre is full FEM's, 4.850, and its decrement
    1.000 x full FEM's), and a late-time mean is off while the motion has not settled
    (3 s hold about one swing of the beam). Two swings need `MIN_EXTREMA` extrema: with fewer
    the decrement (and centre) is NaN, not one ratio of deviations from a guessed
    equilibrium, which any error of that equilibrium moves at first order.

    Parameters
    ----------
    y : (T+1,) samples from t = 0.
    dt : sampling interval (s).

    Returns
    -------
    {"frequency" (Hz, NaN with one extremum), "log_decrement" (NaN with fewer than
    `MIN_EXTREMA` extrema), "centre" (the value the last three extrema decay toward,
    (v_(k+1) + r v_k) / (1 + r) with r their swings' ratio; NaN likewise), "extrema_t",
    "extrema_v"}.
    """
    t, v = extrema(y, dt)
    freq = (len(t) - 1) / (2.0 * (t[-1] - t[0])) if len(t) >= 2 else math.nan
    dec = centre = math.nan
    if len(v) >= MIN_EXTREMA:
        swings = np.abs(np.diff(v))  # each > 0: `extrema` drops smaller swings
        dec = 2.0 * float(np.mean(np.log(swings[:-1] / swings[1:])))
        r = swings[-1] / swings[-2]
        centre = float((v[-2] + r * v[-3]) / (1.0 + r))
    return {
        "frequency": float(freq),
        "log_decrement": dec,
        "centre": centre,
        "extrema_t": t.tolist(),
        "extrema_v": v.tolist(),
    }


def _phase_lag(ref: dict, own: dict, at: float) -> float:
    """Own extremum time minus full FEM's, at full FEM's extremum nearest ``at`` (s)."""
    tf, tm = np.asarray(ref["extrema_t"]), np.asarray(own["extrema_t"])
    if len(tf) < 2:
        return math.nan
    j = int(np.argmin(np.abs(tf[1:] - at))) + 1
    return float(tm[j] - tf[j]) if j < len(tm) else math.nan


@dataclass
class _Trace:
    """What a run records of one method."""

    signal: list[float] = field(default_factory=list)
    errors: list[float] = field(default_factory=list)


def _simulate(
    sim: Simulator,
    setup: Setup,
    run: Run,
    node: int,
    on_frame: Callable[[int, np.ndarray], float],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Step one method through a run; (signal (T+1,3) of the node, errors (T,), seconds)."""
    forces = setup.forces()
    if run.scenario == "release":
        state = loaded_state(sim, forces)
        step_forces = np.zeros_like(forces)
    else:
        state = start_state(sim, forces)  # under Newmark: its consistent acceleration
        step_forces = forces
    trace = _Trace(signal=[np.asarray(state.u[node], dtype=np.float64).copy()])

    def record(k: int, before: State, new: State, f: np.ndarray) -> None:
        trace.signal.append(np.asarray(new.u[node], dtype=np.float64).copy())
        trace.errors.append(on_frame(k, new.u))

    # A released body starts with strain energy that the methods without a potential
    # energy do not report, so the kinetic-energy bound is left to the displacement limit.
    growth = None if run.scenario == "release" else 1e3
    result = run_simulation(
        sim, step_forces, run.frames, state=state, after_step=record, energy_growth=growth
    )
    return np.asarray(trace.signal), np.asarray(trace.errors), result.seconds


def run_case(
    case: Case,
    run: Run,
    variants: Sequence[Variant] | None = None,
    lag_at: float = 3.0,
    progress: Callable[[str], None] | None = None,
    mesh: tuple[TetMesh, np.ndarray] | None = None,
) -> dict:
    """One run of a case: full FEM, then every variant against it (module docstring).

    Parameters
    ----------
    case, run : the body and the run.
    variants : the rows; default `default_variants`.
    lag_at : the time (s) of the phase lag.
    progress : called with a line per method.
    mesh : (mesh, anchors) to use instead of ``case.mesh()`` (a test's tiny mesh).

    Returns
    -------
    dict: "case", "run", "mesh", "node", "direction" (3,), "time" (T+1,), "methods"
    (key -> "mean_error", "final_error", "frequency", "log_decrement", "centre",
    "phase_lag", "static_equilibrium", "ms_per_frame", "signal" (T+1,); "error" instead
    where the method failed), "full" (full FEM's row). Along "direction"; the decrement
    and centre come from the method's own trajectory (`oscillation`), the static
    equilibrium is the method's static solve, for reference.
    """
    variants = list(variants) if variants is not None else default_variants()
    mesh_, anchors = mesh if mesh is not None else case.mesh()
    setup = case.setup(mesh_, anchors, run)
    node = tip_node(mesh_, anchors)
    forces = setup.forces()

    t0 = time.perf_counter()
    full = build("full", setup)
    reference: list[np.ndarray] = []
    peak = [0.0]

    def keep(k: int, u: np.ndarray) -> float:
        reference.append(np.array(u, dtype=np.float64))
        peak[0] = max(peak[0], float(np.linalg.norm(u)))
        return 0.0

    full_xyz, _, full_s = _simulate(full, setup, run, node, keep)
    full_eq = full.equilibrium(forces)[0][node] if run.scenario == "drop" else None
    full.close()
    moved = full_xyz - full_xyz.mean(axis=0)
    direction = np.linalg.svd(moved, full_matrices=False)[2][0]
    if direction @ (full_xyz[-1] - full_xyz[0]) < 0 or (
        run.scenario == "release" and direction @ full_xyz[0] < 0
    ):
        direction = -direction
    if progress is not None:
        progress(f"  full FEM: {time.perf_counter() - t0:.1f} s")

    def row(xyz: np.ndarray, eq_xyz: np.ndarray | None, seconds: np.ndarray) -> dict:
        y = xyz @ direction
        eq = 0.0 if eq_xyz is None else float(np.asarray(eq_xyz) @ direction)
        return {
            **oscillation(y, run.dt),
            "static_equilibrium": eq,
            "ms_per_frame": 1e3 * float(np.median(seconds)) if len(seconds) else math.nan,
            "signal": y.tolist(),
        }

    full_row = row(full_xyz, full_eq, full_s)
    full_row.update(mean_error=0.0, final_error=0.0, phase_lag=0.0)
    methods: dict[str, dict] = {}
    for v in variants:
        t0 = time.perf_counter()
        sim = build(v.method, setup, v.options())

        def error(k: int, u: np.ndarray) -> float:
            ref = reference[k]
            scale = peak[0] if run.scenario == "release" else float(np.linalg.norm(ref))
            return float(np.linalg.norm(u - ref)) / max(scale, 1e-300)

        try:
            xyz, errors, seconds = _simulate(sim, setup, run, node, error)
        except Exception as exc:  # a method that blows up is a result, not a crash
            methods[v.key] = {"error": f"{type(exc).__name__}: {exc}"}
            sim.close()
            if progress is not None:
                progress(f"  {v.key}: failed ({type(exc).__name__})")
            continue
        eq = sim.equilibrium(forces)[0][node] if run.scenario == "drop" else None
        sim.close()
        r = row(xyz, eq, seconds)
        r.update(
            mean_error=float(errors.mean()),
            final_error=float(errors[-1]),
            phase_lag=_phase_lag(full_row, r, lag_at),
        )
        methods[v.key] = r
        if progress is not None:
            progress(
                f"  {v.key}: mean {100 * r['mean_error']:.2f}%, last"
                f" {100 * r['final_error']:.2f}%, {r['frequency']:.3f} Hz (full"
                f" {full_row['frequency']:.3f}), {time.perf_counter() - t0:.1f} s"
            )
    return {
        "case": asdict(case),
        "run": {**asdict(run), "frames": run.frames, "label": run.label},
        "mesh": {"name": mesh_.name, "nodes": mesh_.n_nodes, "tets": mesh_.n_tets},
        "young": setup.body.young,
        "node": node,
        "direction": direction.tolist(),
        "time": (np.arange(run.frames + 1) * run.dt).tolist(),
        "full": full_row,
        "methods": methods,
    }


GOAL_RUN = Run("drop", "implicit-euler", 0.01, 3.0)
"""The run of issue 19's goal command (`nnwarp compare beam --young 2e3 --rayleigh 1,0.01
--frames 300 --damping tangent`): implicit Euler, dt = 0.01 s, 300 frames."""


def suite(quick: bool = False, tiny: bool = False) -> list[tuple[Case, list[Run]]]:
    """The suite's cases and runs.

    Full: the beam (E = 2e3, Rayleigh (1, 0.01), tangent damping) and a T (level 0.25)
    under Newmark and implicit Euler at dt = 1/30 and 1/150 s, both scenarios, 3 s (the
    beam also `GOAL_RUN`);
    the dragon (level 0.1) under both integrators at 1/30 s, gravity drop, 3 s (full FEM
    takes about 1.5 s a frame on it). Quick: the beam only, Newmark and implicit Euler
    at 1/30 s, both scenarios, 3 s. Tiny (the tests'): a 12 x 2 x 2 box, Newmark at 1/30
    s, both scenarios, 0.5 s.
    """
    if tiny:
        box = Case("box", resolution=(12, 2, 2))
        return [(box, [Run(s, "newmark", 1 / 30, 0.5) for s in SCENARIOS])]
    beam = Case("beam")
    if quick:
        runs = [Run(s, i, 1 / 30, 3.0) for s in SCENARIOS for i in ("newmark", "implicit-euler")]
        return [(beam, runs)]
    runs = [
        Run(s, i, dt, 3.0)
        for s in SCENARIOS
        for i in ("newmark", "implicit-euler")
        for dt in (1 / 30, 1 / 150)
    ]
    return [
        (beam, [GOAL_RUN, *runs]),
        (Case("T", young=None, level=0.25), runs),
        (
            Case("dragon", young=None, level=0.1),
            [Run("drop", i, 1 / 30, 3.0) for i in ("newmark", "implicit-euler")],
        ),
    ]


def plot_run(result: dict, path: str | Path) -> Path:
    """Overlaid trajectories (PNG): the tracked node's displacement along full FEM's
    principal direction over time, full FEM and every method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.asarray(result["time"])
    fig, ax = plt.subplots(figsize=(9, 4.2))
    ax.plot(t, result["full"]["signal"], color="k", lw=2.2, label="full FEM")
    for i, (key, r) in enumerate(result["methods"].items()):
        if "signal" not in r:
            continue
        ls = "-" if key.startswith("nnwarp") else ":"
        ax.plot(
            t,
            r["signal"],
            color=f"C{i % 10}",
            ls=ls,
            lw=1.3,
            label=f"{key} ({100 * r['mean_error']:.1f}%)",
        )
    run, mesh = result["run"], result["mesh"]
    ax.set_title(f"{mesh['name']} ({mesh['tets']} tets), {run['label']}: node {result['node']}")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("displacement along the main motion")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2, loc="best")
    fig.tight_layout()
    path = Path(path)
    atomic_write_with(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
    plt.close(fig)
    return path


def run_name(result: dict) -> str:
    """A file-name stem for a run: ``beam-drop-newmark-30``."""
    run = result["run"]
    return f"{result['mesh']['name']}-{run['scenario']}-{run['integrator']}-{round(1 / run['dt'])}"


def summary_rows(results: Sequence[dict]) -> list[dict]:
    """One flat row per (run, method): errors, frequency, decrement and lag, and their
    ratios to full FEM's."""
    rows = []
    for res in results:
        f = res["full"]
        for key, r in res["methods"].items():
            base = {"run": run_name(res), "method": key}
            if "error" in r:
                rows.append({**base, "failed": r["error"]})
                continue
            rows.append(
                {
                    **base,
                    "mean_error": r["mean_error"],
                    "final_error": r["final_error"],
                    "frequency": r["frequency"],
                    "frequency_full": f["frequency"],
                    "log_decrement": r["log_decrement"],
                    "log_decrement_full": f["log_decrement"],
                    "phase_lag": r["phase_lag"],
                    "ms_per_frame": r["ms_per_frame"],
                }
            )
    return rows


def _pct(x: float) -> str:
    return "-" if not np.isfinite(x) else f"{100 * x:.1f}%"


def _num(x: float, fmt: str = ".3f") -> str:
    return "-" if not np.isfinite(x) else format(x, fmt)


def markdown_table(results: Sequence[dict]) -> str:
    """The suite as one Markdown table (a row per run and method)."""
    lines = [
        "| run | method | mean err | last err | Hz (full) | log dec. (full) | lag at 3 s |"
        " ms / frame |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for res in results:
        f = res["full"]
        for key, r in res["methods"].items():
            if "error" in r:
                lines.append(f"| {run_name(res)} | {key} | failed | | | | | |")
                continue
            lines.append(
                f"| {run_name(res)} | {key} | {_pct(r['mean_error'])} | {_pct(r['final_error'])}"
                f" | {_num(r['frequency'])} ({_num(f['frequency'])}) |"
                f" {_num(r['log_decrement'])} ({_num(f['log_decrement'])}) |"
                f" {_num(r['phase_lag'], '+.3f')} s | {_num(r['ms_per_frame'], '.2f')} |"
            )
    return "\n".join(lines)


def without_signals(result: dict) -> dict:
    """A run's result without its per-frame curves (for a compact JSON)."""
    out = _without(result, "time")
    out["full"] = _without(result["full"], "signal")
    out["methods"] = {k: _without(r, "signal") for k, r in result["methods"].items()}
    return out


def _without(d: dict, drop: str) -> dict:
    return {k: v for k, v in d.items() if k != drop}

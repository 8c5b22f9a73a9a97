"""Full nonlinear FEM (the ground truth) on the authors' beam and dragon: cost of a frame
and of each phase of a Newton iteration, the fused kernels against the numpy path.

A Neo-Hookean body (E = 1e4 Pa, nu = 0.3, density 1, stiff enough that gravity bends
the 6 x 1 x 1 beam by about a quarter of its length) falls from rest under gravity,
simulated by `FullSimulator` with implicit Euler, one step of dt = 1/30 s per frame.
Every step is a Newton solve (Wolfe line search, sparse Cholesky whose symbolic
analysis is done once) to a relative residual of 1e-5 (``--rtol``; at Newton's default
1e-6 the dragon's first step stalls: the line search compares energies whose round-off
exceeds the predicted decrease).

Each model is simulated by every path of ``--kernels`` in the same process, frame by
frame in turn, so they are timed under the same machine load: ``fused+lagged``, the
library's default for full FEM's time steps (the fused compiled kernels of
`nnwarp.fem.fused` for energy, forces, tangent and PSD projection, and the inexact
Newton whose iterations first try the factorization they hold as a conjugate-gradient
preconditioner, `nnwarp.solvers.newton.LAGGED`); ``fused`` (the same kernels, exact
Newton: one factorization an iteration); ``numpy`` (the numpy element passes,
`ElasticBody.fused` off, exact Newton: the full FEM of before). The frame table gives
per Newton iteration the tangent assembly, energy/gradient evaluations (line search),
numeric factorization (with the Hessian's conversion) and triangular solve, the
iterations per frame, the time of an iteration and of a frame, the solve the last
frame's Newton ran (`Cholesky.solver`), and the ratio to the paper's full nonlinear
simulation of its 54,796-tet dinosaur at 0.04 FPS (Luo et al. 2020, Sec. 6; METHOD.md
section 9). The phase table times each phase alone at the last frame's pose,
``--rounds`` times with the paths interleaved (medians): the tangent, the
PSD-projected tangent (what ``damping="tangent"`` assembles every step), energy and
forces, the numeric refactorization and the solve. The static table solves for the
equilibrium under gravity from rest (`solve_static`, one load step) with each path,
twice in turn, and keeps each path's faster solve.

    python benchmarks/nonlinear.py [--models beam,dragon] [--frames N]
        [--kernels fused+lagged,fused,numpy] [--damping rest|tangent] [--rayleigh A,B]
        [--rounds 5] [--no-static] [--blas-threads N] [--young 1e4] [--poisson 0.3]
        [--dt 0.0333] [--rtol 1e-5] [--json FILE]

--models: of beam, dragon, armadillo; --frames: frames per model (default: beam 10,
dragon and armadillo 5).
"""

from __future__ import annotations

import interrupt_guard  # noqa: F401 - first: Ctrl-C in the imports below is one line

# isort: split
import time
from contextlib import nullcontext

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

from common import (
    Figures,
    add_json_option,
    add_models_option,
    count,
    listed,
    load_model,
    names,
    number,
    parser,
    run,
)
from nnwarp.fem import fused
from nnwarp.fem.assembly import ElasticBody
from nnwarp.fem.loads import Gravity
from nnwarp.fem.materials import NeoHookean
from nnwarp.sim.full import FullSimulator, solve_static
from nnwarp.sim.integrators import ImplicitEuler
from nnwarp.solvers.newton import LAGGED, NewtonOptions, _with_diagonal

# Luo et al. 2020: full nonlinear FEM of the dinosaur (54,796 tets) ran at 0.04 FPS.
PAPER_FULL_FPS = 0.04
PAPER_FULL_TETS = 54796
# Frames simulated when --frames is not given: the dragon's Newton solves take seconds.
DEFAULT_FRAMES = {"beam": 10, "dragon": 5}
NEWTON_PHASES = ("hessian", "energy", "factorization", "solve", "cg", "linesearch")
PATHS = ("fused+lagged", "fused", "numpy")
"""The ``--kernels`` paths: element kernels, and "+lagged" for the lagged-factor Newton."""


def rayleigh_pair(text: str) -> tuple[float, float]:
    """An argparse type: "alpha,beta", two finite numbers >= 0."""
    return tuple(listed(number(0.0), 2)(text))


def newton_options(path: str, rtol: float) -> NewtonOptions:
    """The Newton options of a path: lagged-factor for "...+lagged", else exact."""
    return NewtonOptions(rtol=rtol, lagged=LAGGED if path.endswith("+lagged") else 0)


def make_sim(
    name: str,
    kernels: str,
    young: float,
    poisson: float,
    dt: float,
    rtol: float,
    damping: str,
    rayleigh: tuple[float, float] | None = None,
) -> tuple[FullSimulator, float]:
    """(simulator, set-up seconds) of one model with the fused or the numpy kernels.

    rayleigh : (alpha, beta); None: undamped, as the figures in docs/results.md were
        taken, or (0, 0.01) for ``damping="tangent"``, whose projected tangent needs
        beta > 0 to be assembled every step.
    """
    if rayleigh is None:
        rayleigh = (0.0, 0.0) if damping == "rest" else (0.0, 0.01)
    mesh, anchors = load_model(name)
    t0 = time.perf_counter()
    sim = FullSimulator(
        mesh,
        anchors,
        NeoHookean.from_young_poisson(young, poisson),
        density=1.0,
        integrator=ImplicitEuler(dt),
        rayleigh=rayleigh,
        newton=newton_options(kernels, rtol),
        damping=damping,
    )
    sim.body.fused = kernels.startswith("fused")
    return sim, time.perf_counter() - t0


def frames_row(sim: FullSimulator, name: str, kernels: str, setup: float) -> dict:
    """A row of figures for one simulator, filled by `step_all` (milliseconds)."""
    return {
        "model": name,
        "kernels": kernels,
        "nodes": sim.mesh.n_nodes,
        "tets": sim.mesh.n_tets,
        "dofs": sim.assembler.n_free,
        "damping": sim.damping,
        "rayleigh": list(sim.rayleigh),
        "setup_ms": 1e3 * setup,
        "_frame_s": [],
        "_iterations": [],
        "_phases": [],
    }


def step_all(sims: list[FullSimulator], rows: list[dict], frames: int, f: np.ndarray) -> None:
    """Step every simulator `frames` times, one frame of each in turn (same load)."""
    states = [sim.init_state() for sim in sims]
    for _ in range(frames):
        for k, sim in enumerate(sims):
            t = time.perf_counter()
            states[k] = sim.step(states[k], f)
            rows[k]["_frame_s"].append(time.perf_counter() - t)
            result = sim.last_result
            rows[k]["_iterations"].append(result.iterations)
            rows[k]["_phases"].append(
                {key: result.timings.get(key, 0.0) for key in (*NEWTON_PHASES, "damping_tangent")}
            )
    # numpy's pose is the reference of the "against numpy" lines (they compared each path
    # with the first of --kernels: fused+lagged with itself, always 0)
    numpy_at = next((k for k, r in enumerate(rows) if r.get("kernels") == "numpy"), None)
    for sim, state, row in zip(sims, states, rows, strict=True):
        if numpy_at is not None:
            ref = states[numpy_at].u
            row["relative_difference_to_numpy"] = float(
                np.linalg.norm(state.u - ref) / max(np.linalg.norm(ref), 1e-300)
            )
        row["_u"] = state.u
        row["max_displacement"] = float(np.linalg.norm(state.u, axis=1).max())
        # the paths solve the same steps: their last poses differ by the Newton tolerance
        row["relative_difference_to_first_path"] = float(
            np.linalg.norm(state.u - states[0].u) / max(np.linalg.norm(states[0].u), 1e-300)
        )
        row["backend"] = sim.factor.backend if sim.factor is not None else None
        row["solver"] = sim.factor.solver if sim.factor is not None else None


def finish_row(row: dict, rtol: float, dt: float, young: float, poisson: float) -> dict:
    """Turn a row's raw per-frame lists into per-iteration and per-frame figures.

    Frame 0 includes the symbolic analysis, so the steady figures are over the others:
    medians over those frames of each frame's seconds per Newton iteration (robust to a
    frame slowed by other jobs on a shared machine).
    """
    frame_s, iterations, phases = row.pop("_frame_s"), row.pop("_iterations"), row.pop("_phases")
    row.pop("_u")
    steady = slice(1, None) if len(frame_s) > 1 else slice(0, None)
    its = [max(1, n) for n in iterations[steady]]

    def per_iteration(values: list[float]) -> float:
        return 1e3 * float(np.median([v / n for v, n in zip(values, its, strict=True)]))

    frame = float(np.median(frame_s[steady]))
    row.update(
        {
            "frames": len(frame_s),
            "dt_s": dt,
            "young_pa": young,
            "poisson": poisson,
            "newton_rtol": rtol,
            "iterations": iterations,
            "iterations_per_frame": float(np.mean(iterations)),
            "iteration_ms": per_iteration(frame_s[steady]),
            **{
                f"{key}_ms_per_iteration": per_iteration([p[key] for p in phases[steady]])
                for key in NEWTON_PHASES
            },
            "damping_tangent_ms_per_frame": 1e3
            * float(np.median([p["damping_tangent"] for p in phases[steady]])),
            "first_frame_ms": 1e3 * frame_s[0],
            "frame_ms": 1e3 * frame,
            "fps": 1.0 / frame,
        }
    )
    # the sum of hessian and energy, the column of earlier runs
    row["assembly_ms_per_iteration"] = (
        row["hessian_ms_per_iteration"] + row["energy_ms_per_iteration"]
    )
    return row


def phase_times(sims: list[FullSimulator], rows: list[dict], rounds: int) -> list[dict]:
    """Each Newton phase alone at each simulator's last pose, interleaved (medians, ms)."""
    names = ("tangent", "tangent_projected", "energy_forces", "factorization", "solve")
    times = [{key: [] for key in names} for _ in sims]
    for _ in range(rounds):
        for k, sim in enumerate(sims):
            body, u = sim.body, rows[k]["_u"]
            clock = times[k]
            t = time.perf_counter()
            K = body.stiffness(u, project=False)
            clock["tangent"].append(time.perf_counter() - t)
            t = time.perf_counter()
            body.stiffness(u, project=True)
            clock["tangent_projected"].append(time.perf_counter() - t)
            t = time.perf_counter()
            body.energy_and_forces(u)
            clock["energy_forces"].append(time.perf_counter() - t)
            if sim.factor is None:  # no Newton iteration factored a Hessian
                clock["factorization"].append(float("nan"))
                clock["solve"].append(float("nan"))
                continue
            A = sim.assembler.linear_combination([(1.0, K), (1.0, sim.inertia)])
            t = time.perf_counter()
            sim.factor.refactor(_with_diagonal(A, 0.0))
            clock["factorization"].append(time.perf_counter() - t)
            b = sim.assembler.restrict(body.internal_forces(u))
            t = time.perf_counter()
            sim.factor.solve(b)
            clock["solve"].append(time.perf_counter() - t)
    out = []
    for sim, row, clock in zip(sims, rows, times, strict=True):
        out.append(
            {
                "model": row["model"],
                "kernels": row["kernels"],
                "rounds": rounds,
                **{f"{key}_ms": 1e3 * float(np.median(v)) for key, v in clock.items()},
                "projected_elements": sim.body.last_projected,
            }
        )
    return out


def static_rows(
    name: str, kernels: list[str], young: float, poisson: float, rtol: float, rounds: int = 2
) -> list:
    """Static equilibrium under gravity from rest (`solve_static`, one load step) with
    each kernel path, the paths in turn, `rounds` times; per path the round with the
    fastest iterations (the better figure on a shared machine), per-iteration ms."""
    mesh, anchors = load_model(name)
    material = NeoHookean.from_young_poisson(young, poisson)
    best: dict[str, dict] = {}
    for _ in range(rounds):
        for k in kernels:
            body = ElasticBody(mesh, material, anchors, density=1.0, fused=k.startswith("fused"))
            f = Gravity(density=1.0).nodal_forces(mesh.X, body.node_volume)
            t = time.perf_counter()
            u, result = solve_static(body, f, options=newton_options(k, rtol))
            total = time.perf_counter() - t
            n_it = max(1, result.iterations)
            row = {
                "model": name,
                "kernels": k,
                "rounds": rounds,
                "iterations": result.iterations,
                "solve_ms": 1e3 * total,
                # the first iteration's factorization includes the symbolic analysis
                "iteration_ms": 1e3 * total / n_it,
                **{
                    f"{key}_ms_per_iteration": 1e3 * result.timings[key] / n_it
                    for key in NEWTON_PHASES
                },
                "max_displacement": float(np.linalg.norm(u, axis=1).max()),
            }
            if k not in best or row["iteration_ms"] < best[k]["iteration_ms"]:
                best[k] = row
    return [best[k] for k in kernels]


def blas_threads() -> int | None:
    """The BLAS thread count in effect (OpenBLAS's, where loaded)."""
    counts = [i["num_threads"] for i in threadpool_info() if i.get("user_api") == "blas"]
    return max(counts) if counts else None


def print_tables(
    rows: list[dict],
    phases: list[dict],
    statics: list[dict],
    speedups: dict[str, dict],
    models: list[str],
    rounds: int,
) -> None:
    """The frame, phase and static tables of the rows done, and each fused path's speed-up
    over numpy (filled into ``speedups``)."""
    print(
        "| model | kernels | tets | dofs | iters/frame | tangent ms/it | energy ms/it "
        "| factor ms/it | solve ms/it | line search ms/it | iteration ms | frame ms (first) "
        "| FPS | x paper full (0.04 FPS) | solver |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['model']} | {r['kernels']} | {r['tets']} | {r['dofs']} "
            f"| {r['iterations_per_frame']:.1f} | {r['hessian_ms_per_iteration']:.1f} "
            f"| {r['energy_ms_per_iteration']:.1f} | {r['factorization_ms_per_iteration']:.1f} "
            f"| {r['solve_ms_per_iteration']:.2f} | {r['linesearch_ms_per_iteration']:.2f} "
            f"| {r['iteration_ms']:.1f} | {r['frame_ms']:.0f} ({r['first_frame_ms']:.0f}) "
            f"| {r['fps']:.2f} | x{r['speedup_vs_paper_full']:.1f} | {r['solver']} |"
        )
    print(
        f"(paper: full nonlinear FEM of the {PAPER_FULL_TETS}-tet dinosaur at {PAPER_FULL_FPS} "
        "FPS, i7-5960X 8 cores; compare the dragon, 51,850 tets)"
    )
    print(f"\nPhases alone at the last pose, median of {rounds} interleaved rounds (ms):")
    print(
        "| model | kernels | tangent | projected tangent (elements) | energy+forces "
        "| factorization | solve |"
    )
    print("|---|---|---|---|---|---|---|")
    for p in phases:
        counted = p["projected_elements"] >= 0  # the numpy path does not count them (-1)
        print(
            f"| {p['model']} | {p['kernels']} | {p['tangent_ms']:.1f} "
            f"| {p['tangent_projected_ms']:.1f} ({p['projected_elements'] if counted else '-'}) "
            f"| {p['energy_forces_ms']:.1f} | {p['factorization_ms']:.1f} | {p['solve_ms']:.2f} |"
        )
    if statics:
        print("\nStatic solve under gravity from rest, per Newton iteration (ms):")
        print(
            "| model | kernels | iterations | tangent | energy | factorization | solve "
            "| iteration | max displacement |"
        )
        print("|---|---|---|---|---|---|---|---|---|")
        for r in statics:
            print(
                f"| {r['model']} | {r['kernels']} | {r['iterations']} "
                f"| {r['hessian_ms_per_iteration']:.1f} | {r['energy_ms_per_iteration']:.1f} "
                f"| {r['factorization_ms_per_iteration']:.1f} "
                f"| {r['solve_ms_per_iteration']:.2f} | {r['iteration_ms']:.1f} "
                f"| {r['max_displacement']:.3f} |"
            )
    for name in models:
        by = {r["kernels"]: r for r in rows if r["model"] == name}
        for path in ("fused+lagged", "fused"):
            if {path, "numpy"} <= by.keys():
                it = by["numpy"]["iteration_ms"] / by[path]["iteration_ms"]
                frame = by["numpy"]["frame_ms"] / by[path]["frame_ms"]
                speedups[f"{name} {path}"] = {"iteration": it, "frame": frame}
                print(
                    f"{name}: {path} against numpy: Newton iteration x{it:.2f}, frame"
                    f" x{frame:.2f}; last poses differ by"
                    f" {by[path]['relative_difference_to_numpy']:.1e} (relative L2)"
                )


def main() -> None:
    ap = parser(__doc__)
    add_models_option(ap, "beam,dragon")
    ap.add_argument(
        "--frames", type=count(1), default=None, help="default: beam 10, dragon and armadillo 5"
    )
    ap.add_argument(
        "--kernels",
        type=names(PATHS, "kernel path"),
        default=",".join(PATHS) if fused.available() else "numpy",
        help="paths to time, in turn: fused+lagged (the default of full FEM's steps),"
        " fused (exact Newton), numpy (exact Newton, numpy element passes); default all",
    )
    ap.add_argument("--damping", choices=("rest", "tangent"), default="rest")
    ap.add_argument(
        "--rayleigh",
        type=rayleigh_pair,
        default=None,
        help="alpha,beta of the Rayleigh damping (default: 0,0; 0,0.01 with --damping "
        "tangent); benchmarks/runtime.py's set-up is --dt 0.01 --rayleigh 0.5,0.01 --rtol 1e-6",
    )
    ap.add_argument("--rounds", type=count(1), default=5, help="rounds of the phase table")
    ap.add_argument("--no-static", action="store_true", help="skip the static solves under gravity")
    ap.add_argument("--blas-threads", type=count(1), default=None, help="default: as the process")
    ap.add_argument(
        "--young", type=number(0.0, strict=True), default=1e4, help="Young's modulus, Pa"
    )
    ap.add_argument(
        "--poisson", type=number(-1.0, strict=True), default=0.3, help="Poisson's ratio, < 0.5"
    )
    ap.add_argument(
        "--dt",
        type=number(0.0, strict=True),
        default=1.0 / 30.0,
        help="time step (one a frame), s",
    )
    ap.add_argument(
        "--rtol",
        type=number(0.0, strict=True),
        default=1e-5,
        help="Newton tolerance; at 1e-6 the dragon's first frame stalls (energy round-off)",
    )
    add_json_option(ap)
    args = ap.parse_args()
    if args.poisson >= 0.5:
        ap.error(f"argument --poisson: must be < 0.5, got {args.poisson:g}")
    kernels = args.kernels
    rayleigh = args.rayleigh
    if any(k.startswith("fused") for k in kernels) and not fused.available():
        ap.error("argument --kernels: the fused paths need numba (the fast extra)")
    limit = threadpool_limits(args.blas_threads, "blas") if args.blas_threads else nullcontext()
    rows, phases, statics = [], [], []
    speedups: dict[str, dict] = {}
    report = Figures(
        "nonlinear",
        args.json,
        blas_threads=None,
        rows=rows,
        phases=phases,
        static=statics,
        speedup_vs_numpy=speedups,
        show=lambda: print_tables(rows, phases, statics, speedups, args.models, args.rounds),
    )
    with limit:
        report["blas_threads"] = blas_threads()
        for name in args.models:
            frames = args.frames or DEFAULT_FRAMES.get(name, 5)
            built = [
                make_sim(
                    name, k, args.young, args.poisson, args.dt, args.rtol, args.damping, rayleigh
                )
                for k in kernels
            ]
            sims = [sim for sim, _ in built]
            if any(k.startswith("fused") for k in kernels):  # compile, or load the cache
                sims[0].body.stiffness(project=True)
                sims[0].body.energy_and_forces(np.zeros((sims[0].mesh.n_nodes, 3)))
            model_rows = [
                frames_row(sim, name, k, t) for (sim, t), k in zip(built, kernels, strict=True)
            ]
            f = Gravity(density=1.0).nodal_forces(sims[0].mesh.X, sims[0].body.node_volume)
            step_all(sims, model_rows, frames, f)
            phases.extend(phase_times(sims, model_rows, args.rounds))
            for row in model_rows:
                row = finish_row(row, args.rtol, args.dt, args.young, args.poisson)
                row["paper_full_fps"] = PAPER_FULL_FPS
                row["paper_full_tets"] = PAPER_FULL_TETS
                row["speedup_vs_paper_full"] = row["fps"] / PAPER_FULL_FPS
                rows.append(row)
            if not args.no_static:
                statics.extend(static_rows(name, kernels, args.young, args.poisson, args.rtol))
    print_tables(rows, phases, statics, speedups, args.models, args.rounds)
    report.write()


if __name__ == "__main__":
    run(main)

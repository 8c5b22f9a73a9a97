"""NNWarp's frame with the fused per-node kernels against the numpy path, same run.

    python benchmarks/fused.py [--models beam,dragon] [--rounds 60]
        [--net-dtype float32|float64] [--json FILE]

Set-up of `benchmarks/runtime.py` (the shipped Neo-Hookean net, gravity, E = 1e4, implicit
Euler dt 0.01, Rayleigh (0.5, 0.01)), one BLAS thread (the run loop's choice). Three
simulators of the same model are stepped in turn, one frame each per round, so that a
busy moment of a shared machine falls on all of them alike:

- numpy: today's numpy path (`NNWarpSimulator(fused=False)`, numpy right-hand side);
- fused: the compiled kernels (`nnwarp.nn.fused`, `nnwarp.sim.fused_step`), serial;
- fused-parallel: the same with the warp's nodes split over numba's threads.

Each simulator first steps `WARMUP_FRAMES` untimed frames (caches, and the solve's
repacking and kernel probe, `nnwarp.evaluate.bench`). Per variant: the median frame
(minimum in brackets), its ratio to the solve ("frame / solve") and the numpy frame over
it ("x numpy": the speed-up over the numpy path, `speedup_vs_numpy` in the JSON), and
the solve its frames ran ("solver", `Cholesky.solver`). Each round also times one
pre-factorized solve alone ("solve"), the floor of a frame. Then the fused frame's parts
are timed one by one on the recorded states: force rotation, right-hand side, solve,
update (the new state, K u1), warp (curl, features, both net batches, clamping, warp
back: one kernel), guard (counting, fixed DOFs), and rest (the frame less those:
validation, the State objects). Medians, minima in brackets.
"""

from __future__ import annotations

import interrupt_guard  # noqa: F401 - first: Ctrl-C in the imports below is one line

# isort: split
import time

import numpy as np

from common import (
    Figures,
    add_json_option,
    add_models_option,
    check_json,
    count,
    load_model,
    parser,
    run,
)
from nnwarp.evaluate.bench import WARMUP_FRAMES, bench_setup
from nnwarp.nn import fused
from nnwarp.nn.nets import load_shipped_net
from nnwarp.sim.linear import check_forces
from nnwarp.sim.nnwarp import NNWarpSimulator
from nnwarp.sim.registry import build
from nnwarp.sim.simulator import BuildOptions
from nnwarp.sim.threads import one_blas_thread

VARIANTS = ("numpy", "fused", "fused-parallel")


def _variant(setup, net, dtype: str, name: str) -> NNWarpSimulator:  # noqa: ANN001
    sim = build("nnwarp", setup, BuildOptions(net=net, net_dtype=dtype))
    if name == "numpy":
        sim.per_node = None
        sim.linear._kernels = None
    else:
        sim.per_node = fused.FusedWarp(sim.frame, net, sim.net_dtype, name == "fused-parallel")
    return sim


def _parts(sim: NNWarpSimulator, states: list, f: np.ndarray) -> dict[str, list[float]]:
    """Seconds of each part of the fused step, replayed from each recorded state."""
    lin, kernels, warp = sim.linear, sim.linear._kernels, sim.per_node
    keys = ("rotation", "rhs", "solve", "update", "warp", "guard")
    out = {k: [] for k in keys}
    for state in states:
        ls = sim.linear_state(state)
        Ku0 = lin.K @ lin.assembler.restrict(ls.u)
        w0 = warp.curl(ls.u)
        t0 = time.perf_counter()
        fr = fused.rotate_by_curl(w0, check_forces(f, len(f)), transpose=True)
        t1 = time.perf_counter()
        rhs = kernels.rhs(fr, ls.u, ls.v, Ku0)
        t2 = time.perf_counter()
        u1 = lin.factor.solve(rhs)
        t3 = time.perf_counter()
        a, v, acc, _ = kernels.advance(u1, ls.u, ls.v, rhs)
        t4 = time.perf_counter()
        u, w, flags = warp(a, sim.static.array, sim.guard.coverage, True)
        t5 = time.perf_counter()
        mask = flags != 0
        mask[sim.anchors] = False
        u[sim.anchors] = a[sim.anchors]
        t6 = time.perf_counter()
        for k, dt in zip(keys, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t6 - t5), strict=True):
            out[k].append(dt)
    return out


def bench(name: str, rounds: int, dtype: str) -> dict:
    mesh, anchors = load_model(name)
    net = load_shipped_net("neo-hookean")
    setup = bench_setup(mesh, anchors)
    f = setup.forces()
    sims = {v: _variant(setup, net, dtype, v) for v in VARIANTS}
    states = {v: s.init_state() for v, s in sims.items()}
    frames = {v: [] for v in VARIANTS}
    solve, recorded = [], []
    with one_blas_thread():
        for v, sim in sims.items():
            for _ in range(WARMUP_FRAMES):
                states[v] = sim.step(states[v], f)
        rhs = sims["numpy"].linear.assembler.restrict(f)
        for _ in range(rounds):
            for v, sim in sims.items():
                if v == "fused":
                    recorded.append(states[v])
                t0 = time.perf_counter()
                states[v] = sim.step(states[v], f)
                frames[v].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            sims["numpy"].linear.factor.solve(rhs)
            solve.append(time.perf_counter() - t0)
        parts = _parts(sims["fused"], recorded, f)
    ms = lambda x: 1e3 * float(np.median(x))  # noqa: E731
    ms_min = lambda x: 1e3 * float(np.min(x))  # noqa: E731
    ref = states["numpy"].u
    row = {
        "model": name,
        "nodes": mesh.n_nodes,
        "net_dtype": dtype,
        "rounds": rounds,
        "solve_ms": ms(solve),
        "solve_ms_min": ms_min(solve),
        "frame_ms": {v: ms(t) for v, t in frames.items()},
        "frame_ms_min": {v: ms_min(t) for v, t in frames.items()},
        "ratio_frame_to_solve": {v: ms(t) / ms(solve) for v, t in frames.items()},
        "speedup_vs_numpy": {v: ms(frames["numpy"]) / ms(t) for v, t in frames.items()},
        "solver": {v: sim.linear.factor.solver for v, sim in sims.items()},
        "parts_ms": {k: ms(t) for k, t in parts.items()},
        "parts_ms_min": {k: ms_min(t) for k, t in parts.items()},
        "relative_difference_to_numpy": {
            v: float(np.linalg.norm(states[v].u - ref) / np.linalg.norm(ref)) for v in VARIANTS
        },
    }
    row["parts_ms"]["rest"] = max(row["frame_ms"]["fused"] - sum(row["parts_ms"].values()), 0.0)
    return row


def _solver(row: dict) -> str:
    """The solve of the variants' frames: one name where they agree, else each one's."""
    solvers = row["solver"]
    if len(set(solvers.values())) == 1:
        return next(iter(solvers.values()))
    return "; ".join(f"{v}: {s}" for v, s in solvers.items())


def print_tables(rows: list[dict]) -> None:
    """The frame table and the parts table of the rows done."""
    print(
        "| model | solve ms | "
        + " | ".join(f"{v} frame ms (frame / solve, x numpy)" for v in VARIANTS)
        + " | solver |"
    )
    print("|---|---|" + "---|" * len(VARIANTS) + "---|")
    for r in rows:
        cells = [
            f"{r['frame_ms'][v]:.2f} ({r['frame_ms_min'][v]:.2f}),"
            f" x{r['ratio_frame_to_solve'][v]:.2f}, x{r['speedup_vs_numpy'][v]:.2f}"
            for v in VARIANTS
        ]
        print(
            f"| {r['model']} | {r['solve_ms']:.2f} ({r['solve_ms_min']:.2f}) | "
            + " | ".join(cells)
            + f" | {_solver(r)} |"
        )
    print()
    keys = list(rows[0]["parts_ms"])
    print("| model (fused) | " + " | ".join(keys) + " |")
    print("|---|" + "---|" * len(keys))
    for r in rows:
        print(f"| {r['model']} | " + " | ".join(f"{r['parts_ms'][k]:.3f}" for k in keys) + " |")
    for r in rows:
        diff = ", ".join(f"{v} {d:.1e}" for v, d in r["relative_difference_to_numpy"].items())
        print(f"{r['model']}: relative difference of the last pose to numpy's: {diff}")


def main() -> None:
    ap = parser(__doc__)
    add_models_option(ap, "beam,dragon")
    ap.add_argument("--rounds", type=count(1), default=60, help="frames per variant, interleaved")
    ap.add_argument("--net-dtype", default="float32", choices=["float32", "float64"])
    add_json_option(ap)
    args = ap.parse_args()
    check_json(args.json)  # a bad --json is a usage error (exit 2) with numba or without
    if not fused.available():
        raise SystemExit("fused.py: error: numba is not installed: there is no fused path to time")
    report = Figures(
        "fused",
        args.json,
        warmup_frames=WARMUP_FRAMES,
        rows=[],
        show=lambda: print_tables(report.rows),
    )
    for m in args.models:
        report.rows.append(bench(m, args.rounds, args.net_dtype))
    print_tables(report.rows)
    report.write()


if __name__ == "__main__":
    run(main)

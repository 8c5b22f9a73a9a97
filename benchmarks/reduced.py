"""Modal reduction of NNWarp's linear step on the authors' dragon and armadillo: per
number of modes r, the modal analysis, the frame split into its parts, FPS beside
full-space NNWarp, and the error against full-space NNWarp and full Neo-Hookean FEM.

    python benchmarks/reduced.py [--models dragon,armadillo] [--r 10,20,40,80,160]
        [--frames 100] [--full-frames 30] [--reuse-modes] [--blas-threads N]
        [--net-dtype float32|float64] [--json FILE]

Set-up as in benchmarks/runtime.py: the shipped Neo-Hookean net, gravity, E = 1e4,
nu = 0.3, density 1, implicit Euler with dt = 0.01 s, Rayleigh (0.5, 0.01). Every NNWarp
run starts from rest after `WARMUP_FRAMES` discarded warm-up steps (caches, and the
full-space solve's repacking and kernel probe, `nnwarp.evaluate.bench`); the "solver"
column names the solve full-space NNWarp's frames ran (`Cholesky.solver`; the modal
step makes none).

- modal s: `linear_modes` (shift-invert Lanczos on the factor of K, plus the
  Rayleigh-Ritz polish); K's factorization is reported once per model ("K factor").
  With --reuse-modes the largest r is solved once and smaller bases are its leading
  columns (the time shown is then that one solve's).
- frame parts (median ms over the frames): rotation (R^T f), project (Phi^T f), modal
  (the O(r) update), reconstruct (a = Phi q with its velocity and acceleration), warp
  (curl, features, net, warp back); for full-space NNWarp, solve (rotation, right-hand
  side, triangular solves) and warp.
- errors: relative L2 over the whole run, sqrt(sum_t |u_t - u*_t|^2 / sum_t |u*_t|^2)
  ("run"), and at the last frame ("last"); against full-space NNWarp over the
  --frames run, against full Neo-Hookean FEM (`FullSimulator`, about 1 s a frame on
  the dragon) over the first --full-frames frames (its ms/frame is the median of the
  frames after the first, which also compiles and analyses, as in runtime.py).

FPS = 1 / median frame. Timings are printed, never asserted.
"""

from __future__ import annotations

import interrupt_guard  # noqa: F401 - first: Ctrl-C in the imports below is one line

# isort: split
import time

import numpy as np

from common import (
    DT,
    RAYLEIGH,
    Figures,
    add_json_option,
    add_models_option,
    count,
    listed,
    load_model,
    parser,
    run,
    run_errors,
    runtime_options,
)
from nnwarp.evaluate.bench import WARMUP_FRAMES
from nnwarp.fem.loads import Gravity
from nnwarp.fem.materials import material_by_name
from nnwarp.nn.nets import load_shipped_net
from nnwarp.sim.full import FullSimulator
from nnwarp.sim.integrators import ImplicitEuler
from nnwarp.sim.nnwarp import NNWarpSimulator
from nnwarp.sim.reduced import ReducedLinearSimulator, ReducedNNWarpSimulator

TARGET_FPS = 100.0


def mode_counts(text: str) -> list[int]:
    """An argparse type: a comma-separated list of numbers of modes, each >= 1 (sorted,
    duplicates dropped)."""
    return sorted(set(listed(count(1))(text)))


def run_timed(sim, f: np.ndarray, frames: int) -> tuple[np.ndarray, list[float], dict]:
    """(displacements (frames,n,3), step seconds, per-part second lists) from rest."""
    state = sim.init_state()
    for _ in range(WARMUP_FRAMES):  # caches, the solve's repacking and kernel probe
        state = sim.step(state, f)
    state = sim.init_state()
    us, times = [], []
    parts = {k: [] for k in sim.timings}
    for _ in range(frames):
        before = dict(sim.timings)
        t = time.perf_counter()
        state = sim.step(state, f)
        times.append(time.perf_counter() - t)
        for k in parts:
            parts[k].append(sim.timings[k] - before[k])
        us.append(state.u)
    return np.array(us), times, parts


def median_ms(values: list[float]) -> float:
    return 1e3 * float(np.median(values))


def bench(
    name: str, rs: list[int], frames: int, full_frames: int, reuse: bool, dtype, results: list
) -> dict:
    """One model's figures, appended to ``results`` as soon as they start (its rows
    then fill in as each r finishes, for the figures an interrupted run keeps)."""
    mesh, anchors = load_model(name)
    net = load_shipped_net("neo-hookean")
    common = runtime_options(dtype)
    full = NNWarpSimulator(mesh, anchors, net, **common)
    f = Gravity(density=1.0).nodal_forces(mesh.X, full.linear.body.node_volume)
    u_nn, times, parts = run_timed(full, f, frames)
    frame = median_ms(times)
    out = {
        "model": name,
        "nodes": mesh.n_nodes,
        "tets": mesh.n_tets,
        "dofs": full.linear.assembler.n_free,
        "frames": frames,
        "full_frames": full_frames,
        "nnwarp": {
            "factorization_ms": 1e3 * full.linear.factor_seconds,
            "frame_ms": frame,
            "frame_ms_min": 1e3 * float(np.min(times)),
            "parts_ms": {k: median_ms(v) for k, v in parts.items()},
            "fps": 1e3 / frame,
            "solver": full.linear.factor.solver,
        },
        "rows": [],
    }
    results.append(out)
    u_fem = None
    if full_frames > 0:
        fem = FullSimulator(
            mesh,
            anchors,
            material_by_name("neo-hookean", 1e4, 0.3),
            1.0,
            ImplicitEuler(DT),
            RAYLEIGH,
        )
        state, us, fem_times = fem.init_state(), [], []
        for _ in range(full_frames):
            t0 = time.perf_counter()
            state = fem.step(state, f)
            fem_times.append(time.perf_counter() - t0)
            us.append(state.u)
        # the first frame also compiles the kernels and analyses the tangent's pattern
        out["fem_frame_ms"] = median_ms(fem_times[1:] if full_frames > 1 else fem_times)
        u_fem = np.array(us)
        out["nnwarp"]["error_vs_fem"] = run_errors(u_nn[:full_frames], u_fem)
    sim = None
    shared = None
    if reuse:
        # One solve for the largest r; the lowest modes of it serve every smaller r.
        probe = ReducedNNWarpSimulator(mesh, anchors, net, max(rs), **common)
        shared = (probe.reduced.eigenvalues, probe.reduced.modes)
        shared_s = probe.modal_seconds
        out["k_factor_ms"] = 1e3 * probe.reduced.factor_seconds
        sim = probe
    for r in rs:
        modes = None if shared is None else (shared[0][:r], shared[1][:, :r])
        if sim is None:
            sim = ReducedNNWarpSimulator(mesh, anchors, net, r, modes=modes, **common)
            out["k_factor_ms"] = 1e3 * sim.reduced.factor_seconds
        else:
            # Same body and net: swap in the r-mode linear step (factor of K reused).
            sim.reduced = ReducedLinearSimulator(sim.linear, r, None, modes)
            sim.timings = {k: 0.0 for k in sim.timings}
        modal_s = shared_s if shared is not None else sim.modal_seconds
        u, times, parts = run_timed(sim, f, frames)
        frame = median_ms(times)
        row = {
            "r": r,
            "modal_s": modal_s,
            "lambda_max": float(sim.reduced.eigenvalues[-1]),
            "frame_ms": frame,
            "frame_ms_min": 1e3 * float(np.min(times)),
            "parts_ms": {k: median_ms(v) for k, v in parts.items()},
            "fps": 1e3 / frame,
            "fps_ratio": out["nnwarp"]["frame_ms"] / frame,
            "solver": "none (modal step)",
            "error_vs_nnwarp": run_errors(u, u_nn),
        }
        if u_fem is not None:
            row["error_vs_fem"] = run_errors(u[:full_frames], u_fem)
        out["rows"].append(row)
    # The warp's cost does not depend on r, but on a shared machine its noise can
    # decide a median against the target; the best-frame figure is reported beside it.
    # "smallest r" is the cheapest basis at the target; "largest r" the most accurate one
    # still at it (FPS falls as r grows).
    for key, ms in (("", "frame_ms"), ("_best", "frame_ms_min")):
        fast = [row["r"] for row in out["rows"] if 1e3 / row[ms] >= TARGET_FPS]
        out[f"smallest_r_at_target_fps{key}"] = min(fast, default=None)
        out[f"largest_r_at_target_fps{key}"] = max(fast, default=None)
    return out


def _err(e: dict | None) -> str:
    return "-" if e is None else f"{100 * e['run']:.2f} / {100 * e['last']:.2f}"


def print_table(results: list[dict]) -> None:
    print(
        "| model | r | modal s | frame ms (min) | rotation | project | modal | reconstruct"
        " | warp | FPS | x NNWarp FPS | solver | err vs NNWarp % (run / last)"
        " | err vs FEM % (run / last) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for res in results:
        nn = res["nnwarp"]
        p = nn["parts_ms"]
        print(
            f"| {res['model']} | full ({res['dofs']} DOFs) | - |"
            f" {nn['frame_ms']:.2f} ({nn['frame_ms_min']:.2f}) | solve {p['solve']:.2f} | - | - |"
            f" - | {p['warp']:.2f} | {nn['fps']:.0f} | 1.0 | {nn['solver']} | 0 |"
            f" {_err(nn.get('error_vs_fem'))} |"
        )
        for row in res["rows"]:
            p = row["parts_ms"]
            print(
                f"| {res['model']} | {row['r']} | {row['modal_s']:.1f} |"
                f" {row['frame_ms']:.2f} ({row['frame_ms_min']:.2f}) | {p['rotation']:.2f} |"
                f" {p['project']:.2f} | {p['modal']:.3f} | {p['reconstruct']:.2f} |"
                f" {p['warp']:.2f} | {row['fps']:.0f} | {row['fps_ratio']:.2f} | {row['solver']} |"
                f" {_err(row['error_vs_nnwarp'])} | {_err(row.get('error_vs_fem'))} |"
            )
    print()
    for res in results:
        fem = (
            f"full FEM {res['fem_frame_ms']:.0f} ms/frame over {res['full_frames']} frames"
            if "fem_frame_ms" in res
            else "full FEM not run (--full-frames 0)"
        )
        line = (
            f"{res['model']}: {res['tets']} tets; K factor {res.get('k_factor_ms', 0):.0f} ms;"
            f" {fem}:"
        )
        print(line)
        for key, what in (("", "median"), ("_best", "best")):
            if f"smallest_r_at_target_fps{key}" not in res:  # stopped before its last r
                continue
            if res[f"smallest_r_at_target_fps{key}"] is None:
                print(f"- {what} frame: no r tried reaches {TARGET_FPS:.0f} FPS")
                continue
            for end in ("smallest", "largest"):
                r = res[f"{end}_r_at_target_fps{key}"]
                row = next(row for row in res["rows"] if row["r"] == r)
                fps = 1e3 / row["frame_ms" if key == "" else "frame_ms_min"]
                print(
                    f"- {what} frame, {end} r at >= {TARGET_FPS:.0f} FPS: r = {r} ({fps:.0f}"
                    f" FPS), error vs NNWarp {_err(row['error_vs_nnwarp'])} %, vs FEM"
                    + (f" {_err(row['error_vs_fem'])} %" if row.get("error_vs_fem") else " not run")
                )


def main() -> None:
    ap = parser(__doc__)
    add_models_option(ap, "dragon,armadillo")
    ap.add_argument(
        "--r", type=mode_counts, default="10,20,40,80,160", help="comma-separated numbers of modes"
    )
    ap.add_argument("--frames", type=count(1), default=100, help="frames per NNWarp run")
    ap.add_argument(
        "--full-frames", type=count(0), default=30, help="full Neo-Hookean FEM frames (0: skip)"
    )
    ap.add_argument(
        "--reuse-modes",
        action="store_true",
        help="solve the largest r once and use its leading modes for smaller r",
    )
    ap.add_argument(
        "--blas-threads",
        type=count(1),
        default=None,
        help="limit BLAS/OpenMP threads (threadpoolctl)",
    )
    ap.add_argument("--net-dtype", default="float32", choices=["float32", "float64"])
    add_json_option(ap)
    args = ap.parse_args()
    if args.full_frames > args.frames:
        ap.error("--full-frames cannot exceed --frames (errors compare the same frames)")
    results: list[dict] = []
    report = Figures(
        "reduced",
        args.json,
        blas_threads=args.blas_threads,
        net_dtype=args.net_dtype,
        dt=DT,
        rayleigh=RAYLEIGH,
        warmup_frames=WARMUP_FRAMES,
        results=results,
        show=lambda: print_table(results),
    )
    if args.blas_threads:
        from threadpoolctl import threadpool_limits

        threadpool_limits(limits=args.blas_threads)
    dtype = np.float32 if args.net_dtype == "float32" else np.float64
    for m in args.models:
        bench(m, args.r, args.frames, args.full_frames, args.reuse_modes, dtype, results)
    print_table(results)
    report.write()


if __name__ == "__main__":
    run(main)

"""NNWarp runtime per frame on the authors' beam, dragon and armadillo, split into its
parts, beside the paper's CPU FPS (333 / 16 / 15) and one full Neo-Hookean frame.

    python benchmarks/runtime.py [--models beam,dragon,armadillo] [--frames 100]
        [--full-frames 2] [--blas-threads N] [--net-dtype float32|float64]
        [--solve-dtype float32|float64] [--device {cpu,cuda}] [--no-substructured]
        [--json FILE]

Set-up: the shipped Neo-Hookean net, gravity, E = 1e4, nu = 0.3, density 1, implicit
Euler with dt = 0.01 s, Rayleigh (0.5, 0.01). Full FEM's frames are timed after one
untimed frame (its first frame also compiles its kernels and analyses its tangent's
pattern: 337 ms against 9 ms on the beam), as NNWarp's are after `WARMUP_FRAMES`. A
frame is `NNWarpSimulator.step`, timed in a run that keeps no states (as a user's run);
its parts are timed again one by one on the states of a second, short run:

- rotation: Rodrigues R^T f from the curl the previous warp computed (the force
  rotation; `NNWarpSimulator` caches that curl);
- solve: the pre-factorized triangular solves;
- curl, features (7 inputs + alignment Q), net (the zero-consistent correction
  g(x) - g(x_0) with clamping: one MLP call on 2n rows), warp back (a + r Q^T y);
- rhs: the inertial right-hand side (lumped M products; under implicit Euler the
  beta K u0 term comes from the previous solve, see `LinearSimulator.step`, and its
  update after the solve is counted here);
- rest: the frame minus those parts (restrict/expand, integrator update, validation,
  state construction).

With numba installed the step runs the fused kernels (`nnwarp.nn.fused`,
`nnwarp.sim.fused_step`): the curl, features, net and warp back are then one pass over
the nodes, timed as "warp" (curl, features and net are 0), and "rhs" is the compiled
right-hand side and update. That pass also rotates the load back at the new pose for the
next step and the dynamics fix's load turn, so the frame's own rotation is a cache hit:
"rotation" is 0 and its cost is in "warp".

The step's factor is stored in float32 for the compiled solves (`BuildOptions.solve_dtype`,
the library's default; their sums stay float64): --solve-dtype float64 times the float64
factor. The "solver" column names the solve the frames ran (`Cholesky.solver`: the compiled
supernodal sweeps of `nnwarp.solvers.supernodal` on one or two threads, or CHOLMOD's own
solve), with CHOLMOD's own solve of the same right-hand sides timed beside it. The first
line printed is the machine's streaming memory bandwidth (`common.memory_bandwidth`):
the solves stream their factor, so compare runs at the same bandwidth.

The dragon and armadillo are also run substructured on the authors' domains
(`SubstructuredSimulator`; --no-substructured skips it), once in one process and once
with the domains split over two (`workers=2`: the second group steps in a worker process
on the other core, `nnwarp.substructure.parallel`): frame time split into the forces
into the frames (with the fictitious forces), the stacked NNWarp step of all domains,
fitting the frames root first, and the interface forces.

Medians over the frames are printed (minima in parentheses and in the JSON, the
better figure on a shared, loaded machine).

--device runs the step in torch on that device (`nnwarp.sim.nnwarp_torch`; cpu: the torch
path on the CPU), its parts timed by `TorchNNWarpSimulator.profile` with the device
synchronized after each; without it, the numpy step (the default).
"""

from __future__ import annotations

import interrupt_guard  # noqa: F401 - first: Ctrl-C in the imports below is one line

# isort: split
import time

import numpy as np

from common import (
    DOMAIN_FILES,
    PAPER,
    Figures,
    add_json_option,
    add_models_option,
    count,
    load_domains,
    load_model,
    parser,
    run,
)
from nnwarp.evaluate.bench import WARMUP_FRAMES, bench_setup
from nnwarp.nn.nets import load_shipped_net
from nnwarp.sim.nnwarp import NNWarpSimulator
from nnwarp.sim.registry import build
from nnwarp.sim.run import run_simulation
from nnwarp.sim.simulator import BuildOptions
from nnwarp.sim.state import State
from nnwarp.sim.threads import step_threads
from nnwarp.substructure.simulate import build_substructured

NET_DTYPE = ["float32"]  # set from --net-dtype
SOLVE_DTYPE = ["float32"]  # set from --solve-dtype
BLAS_THREADS: list[int | None] = [None]  # set from --blas-threads (None: the simulator's)
DEVICE: list[str | None] = [None]  # set from --device (None: the numpy step)
PART_STATES = 30
"""States of a second run on which the parts of a frame are timed one by one."""


def _parts(sim: NNWarpSimulator, states: list, f: np.ndarray) -> dict[str, float]:
    """Median seconds of each part of a step over the recorded states."""
    if sim.per_node is not None and sim.linear._kernels is not None:
        return _fused_parts(sim, states, f)
    lin = sim.linear
    asm = lin.assembler
    keys = ("rotation", "rhs", "solve", "curl", "features", "net", "warp")
    t = {k: [] for k in keys}
    for state in states:
        ls = sim.linear_state(state)
        # The step reuses the curl of the pose it warped last (NNWarpSimulator's cache)
        # and K u0 of the pose it solved for last (LinearSimulator's cache).
        sim._curl_cache = (ls.u, sim.frame.curl(ls.u))
        lin._stiffness_cache = (ls.u, lin.K @ asm.restrict(ls.u))
        t0 = time.perf_counter()
        fr = sim._rotate_forces(ls.u, f)
        t1 = time.perf_counter()
        u0, v0, a0 = lin.free_state(ls)
        rhs = lin.right_hand_side(ls, fr, (u0, v0, a0))
        t2 = time.perf_counter()
        x1 = lin.factor.solve(rhs)
        t3 = time.perf_counter()
        a = asm.expand(x1)
        lin.remember_stiffness_product(State(a, ls.v, ls.acc), rhs, x1)
        t4 = time.perf_counter()
        w = sim.frame.curl(a)
        t5 = time.perf_counter()
        x, Q = sim.frame.inputs(a, sim.static, w)
        t6 = time.perf_counter()
        y = sim.frame.correction(sim.net, x, sim.coverage, sim.net_dtype)
        t7 = time.perf_counter()
        sim.frame.warp(Q, a, y)
        t8 = time.perf_counter()
        parts = (t1 - t0, t2 - t1 + t4 - t3, t3 - t2, t5 - t4, t6 - t5, t7 - t6, t8 - t7)
        for k, dt in zip(keys, parts, strict=True):
            t[k].append(dt)
    return {k: float(np.median(v)) for k, v in t.items()}, {
        k: float(np.min(v)) for k, v in t.items()
    }


def _fused_parts(sim: NNWarpSimulator, states: list, f: np.ndarray) -> tuple[dict, dict]:
    """`_parts` of the fused step: its kernels one by one on the recorded states."""
    lin, kernels, warp = sim.linear, sim.linear._kernels, sim.per_node
    keys = ("rotation", "rhs", "solve", "curl", "features", "net", "warp")
    t = {k: [] for k in (*keys, "backend_solve")}
    for state in states:
        ls = sim.linear_state(state)
        Ku0 = lin.K @ lin.assembler.restrict(ls.u)
        w0 = warp.curl(ls.u)
        # The step's rotation is the one its previous warp made beside the curl (`FusedWarp`
        # with forces): a cache hit in the frame, its cost inside "warp" below.
        fr = warp.rotate(w0, f, transpose=True)
        t0 = t1 = time.perf_counter()
        rhs = kernels.rhs(fr, ls.u, ls.v, Ku0)
        t2 = time.perf_counter()
        x1 = lin.factor.solve(rhs)
        t3 = time.perf_counter()
        a = kernels.advance(x1, ls.u, ls.v, rhs)[0]
        t4 = time.perf_counter()
        warp(a, sim.static.array, sim.guard.coverage, sim.guard.clamp_range is not None, f)
        t5 = time.perf_counter()
        parts = (t1 - t0, t2 - t1 + t4 - t3, t3 - t2, 0.0, 0.0, 0.0, t5 - t4)
        for k, dt in zip(keys, parts, strict=True):
            t[k].append(dt)
        t6 = time.perf_counter()
        lin.factor.solve_backend(rhs)  # the same solve by the backend alone, for the ratio
        t["backend_solve"].append(time.perf_counter() - t6)
    return {k: float(np.median(v)) for k, v in t.items()}, {
        k: float(np.min(v)) for k, v in t.items()
    }


def _device_parts(sim, states: list, f: np.ndarray) -> tuple[dict, dict]:
    """Median and minimum seconds of the parts of the torch step over the states."""
    keys = ("rotation", "rhs", "solve", "curl", "features", "net", "warp")
    runs = [sim.profile(s, f)[1] for s in states]
    t = {k: [r[k] for r in runs] for k in keys}
    return {k: float(np.median(v)) for k, v in t.items()}, {
        k: float(np.min(v)) for k, v in t.items()
    }


def _warp_kernel(sim: NNWarpSimulator, device: str | None = None) -> str:
    """Which warp the frames ran: the fused kernel, "serial" or "parallel" (numba's
    threads), as `nnwarp.nn.fused.KernelChoice` picked it; "numpy" without the fused path;
    "torch (<device>)" for the torch step of --device."""
    if device is not None:
        return f"torch ({device})"
    fast = getattr(sim, "per_node", None)
    if fast is None:
        return "numpy"
    if fast.parallel == "auto":
        return "parallel (chosen)" if fast.choice.chosen else "serial (chosen)"
    return "parallel" if fast.parallel else "serial"


def bench(name: str, frames: int, full_frames: int) -> dict:
    mesh, anchors = load_model(name)
    net = load_shipped_net("neo-hookean")
    t0 = time.perf_counter()
    setup = bench_setup(mesh, anchors)
    device = "cpu" if DEVICE[0] is None else ("torch-cpu" if DEVICE[0] == "cpu" else DEVICE[0])
    sim = build(
        "nnwarp",
        setup,
        BuildOptions(net=net, net_dtype=NET_DTYPE[0], solve_dtype=SOLVE_DTYPE[0], device=device),
    )
    setup_s = time.perf_counter() - t0
    f = setup.forces()
    if BLAS_THREADS[0] is not None:  # else the simulator's own choice (nnwarp.sim.threads)
        sim.blas_threads = BLAS_THREADS[0]
    warm = run_simulation(sim, f, WARMUP_FRAMES)  # caches, the solve's repacking and probe
    # The frames are timed as a user's run steps them, keeping no states: kept states make
    # every frame take fresh memory from the system (measured on the dragon: 9.3-9.7 against
    # 8.6-8.9 ms a frame). The parts are timed on the states of a second run.
    timed = run_simulation(sim, f, frames, state=warm.state)
    step_times = timed.seconds
    states: list[State] = []
    keep = lambda k, before, new, g: states.append(before)  # noqa: E731
    run_simulation(sim, f, min(frames, PART_STATES), state=timed.state, after_step=keep)
    step = float(np.median(step_times))
    with step_threads(sim):  # the parts under the same thread count as the frames
        parts, parts_min = (_parts if DEVICE[0] is None else _device_parts)(sim, states, f)
    backend_solve = parts.pop("backend_solve", None)
    parts_min.pop("backend_solve", None)
    parts["rest"] = max(step - sum(parts.values()), 0.0)
    step_min = float(np.min(step_times))
    parts_min["rest"] = max(step_min - sum(parts_min.values()), 0.0)
    row = {
        "model": name,
        "nodes": mesh.n_nodes,
        "tets": mesh.n_tets,
        "dofs": sim.linear.assembler.n_free,
        "backend": sim.linear.backend if DEVICE[0] is None else f"cholespy ({DEVICE[0]})",
        "setup_ms": 1e3 * setup_s,
        "factorization_ms": 1e3 * sim.linear.factor_seconds,
        "frame_ms": 1e3 * step,
        "frame_ms_mean": 1e3 * float(np.mean(step_times)),
        "frame_ms_min": 1e3 * step_min,
        "parts_ms": {k: 1e3 * v for k, v in parts.items()},
        "parts_ms_min": {k: 1e3 * v for k, v in parts_min.items()},
        "fps": 1.0 / step,
        "fps_best": 1.0 / step_min,
        "paper_fps_cpu": PAPER[name]["fps_cpu"],
        "warp_kernel": _warp_kernel(sim, DEVICE[0]),
        "solver": sim.linear.factor.solver if DEVICE[0] is None else "cholespy",
    }
    if backend_solve is not None:  # the backend's own solve of the same right-hand sides
        row["backend_solve_ms"] = 1e3 * backend_solve
    row["fps_ratio_to_paper"] = row["fps"] / row["paper_fps_cpu"]
    if full_frames > 0:
        full = build("full", setup)
        fs = full.step(full.init_state(), f)  # untimed: its kernels' compile, the analysis
        times = []
        for _ in range(full_frames):
            t = time.perf_counter()
            fs = full.step(fs, f)
            times.append(time.perf_counter() - t)
        row["full_frame_ms"] = 1e3 * float(np.median(times))
        row["full_newton_iterations"] = int(full.last_result.iterations)
        row["speedup_vs_full"] = row["full_frame_ms"] / row["frame_ms"]
    return row


def bench_substructured(name: str, frames: int, full_row: dict, workers: int = 1) -> dict:
    """The same set-up run substructured on the authors' domains (`SubstructuredSimulator`),
    in one process or split over two (`workers`)."""
    mesh, anchors = load_model(name)
    domains = load_domains(name, mesh, anchors)
    t0 = time.perf_counter()
    setup = bench_setup(mesh, anchors)
    options = BuildOptions(
        net=load_shipped_net("neo-hookean"), net_dtype=NET_DTYPE[0], solve_dtype=SOLVE_DTYPE[0]
    )
    sim = build_substructured(setup, options, domains, workers)
    setup_s = time.perf_counter() - t0
    f = setup.forces()
    state = sim.init_state()
    for _ in range(WARMUP_FRAMES):
        state = sim.step(state, f)
    before = dict(sim.timings)
    step_times = []
    for _ in range(frames):
        t = time.perf_counter()
        state = sim.step(state, f)
        step_times.append(time.perf_counter() - t)
    sim.close()
    step = float(np.median(step_times))
    parts = {k: 1e3 * (sim.timings[k] - before[k]) / frames for k in sim.timings}
    row = {
        "model": f"{name} (substructured)",
        "workers": workers,
        "blas_threads": sim.blas_threads,
        "domains": domains.n_domains,
        "nodes": mesh.n_nodes,
        "stacked_nodes": sim.stacked.mesh.n_nodes,
        "tets": mesh.n_tets,
        "setup_ms": 1e3 * setup_s,
        "factorization_ms": 1e3 * sim.factor_seconds,
        "frame_ms": 1e3 * step,
        "frame_ms_min": 1e3 * float(np.min(step_times)),
        "parts_ms_mean": parts,
        "fps": 1.0 / step,
        "fps_best": 1.0 / float(np.min(step_times)),
        "paper_fps_cpu": PAPER[name]["fps_cpu"],
        "full_space_frame_ms": full_row["frame_ms"],
    }
    row["fps_ratio_to_paper"] = row["fps"] / row["paper_fps_cpu"]
    if "full_frame_ms" in full_row:
        row["full_frame_ms"] = full_row["full_frame_ms"]
        row["speedup_vs_full"] = full_row["full_frame_ms"] / row["frame_ms"]
    return row


ROW_HEADER = (
    "| model | tets | frame ms (min) | rotation | solve | curl | features | net | warp | rest"
    " | rhs | FPS (paper, ratio) | full frame ms | speed-up vs full | warp kernel | solver |\n"
    + "|---" * 16
    + "|"
)
SUBSTRUCTURED_HEADER = (
    "| model | processes | domains | stacked nodes | frame ms (min) | forces | nnwarp |"
    " frames | interface | FPS (paper, ratio) | full-space frame ms | speed-up vs full |\n"
    + "|---" * 12
    + "|"
)


def _row_line(r: dict) -> str:
    """The table line of a full-space row of `bench`."""
    p = r["parts_ms"]
    solver = r["solver"]
    if "backend_solve_ms" in r and solver.startswith("compiled"):
        solver += f" ({r['backend_solve_ms']:.2f} ms by {r['backend']} alone)"
    full = (
        f"{r['full_frame_ms']:.0f} | x{r['speedup_vs_full']:.0f}"
        if "full_frame_ms" in r
        else "- | -"
    )
    return (
        f"| {r['model']} | {r['tets']} | {r['frame_ms']:.2f} ({r['frame_ms_min']:.2f}) |"
        f" {p['rotation']:.2f} |"
        f" {p['solve']:.2f} | {p['curl']:.2f} | {p['features']:.2f} | {p['net']:.2f} |"
        f" {p['warp']:.2f} | {p['rest']:.2f} | {p['rhs']:.2f} |"
        f" {r['fps']:.0f} ({r['paper_fps_cpu']},"
        f" x{r['fps_ratio_to_paper']:.2g}) | {full} | {r['warp_kernel']} | {solver} |"
    )


def _substructured_line(r: dict) -> str:
    """The table line of a row of `bench_substructured`."""
    p = r["parts_ms_mean"]
    full = f"x{r['speedup_vs_full']:.0f}" if "speedup_vs_full" in r else "-"
    return (
        f"| {r['model']} | {r['workers']} | {r['domains']} | {r['stacked_nodes']} |"
        f" {r['frame_ms']:.2f} ({r['frame_ms_min']:.2f}) | {p['forces']:.2f} |"
        f" {p['nnwarp']:.2f} | {p['frames']:.2f} | {p['interface']:.2f} |"
        f" {r['fps']:.0f} ({r['paper_fps_cpu']}, x{r['fps_ratio_to_paper']:.2g}) |"
        f" {r['full_space_frame_ms']:.2f} | {full} |"
    )


def main() -> None:
    ap = parser(__doc__)
    add_models_option(ap, "beam,dragon,armadillo")
    ap.add_argument("--frames", type=count(1), default=100, help="NNWarp frames timed")
    ap.add_argument(
        "--full-frames", type=count(0), default=2, help="full FEM frames timed (0: skip)"
    )
    ap.add_argument(
        "--blas-threads",
        type=count(1),
        default=None,
        help="BLAS threads of the full-space NNWarp step (default: the simulator's choice,"
        " one); a substructured step holds each process to one, whatever is given",
    )
    ap.add_argument(
        "--net-dtype",
        default="float32",
        choices=["float32", "float64"],
        help="precision of the network evaluation",
    )
    ap.add_argument(
        "--solve-dtype",
        default="float32",
        choices=["float32", "float64"],
        help="how the step's factor is stored for the compiled solves (sums in float64)",
    )
    ap.add_argument(
        "--device",
        default=None,
        choices=["cpu", "cuda"],
        help="run the step in torch on this device (default: the numpy step)",
    )
    ap.add_argument(
        "--no-substructured",
        action="store_true",
        help="skip the substructured runs of the models with domains (dragon, armadillo)",
    )
    add_json_option(ap)
    args = ap.parse_args()
    NET_DTYPE[0] = args.net_dtype
    SOLVE_DTYPE[0] = args.solve_dtype
    DEVICE[0] = args.device
    BLAS_THREADS[0] = args.blas_threads
    rows: list[dict] = []
    sub_rows: list[dict] = []
    report = Figures(
        "runtime",
        args.json,
        blas_threads=args.blas_threads,
        net_dtype=args.net_dtype,
        solve_dtype=args.solve_dtype,
        full_warmup_frames=1,
        **({"device": args.device} if args.device else {}),
        rows=rows,
        substructured_rows=sub_rows,
    )
    memory = report.machine["memory_gb_s"]
    print(f"memory: {memory:.1f} GB/s (one core streaming 80 MB)", flush=True)
    # Each row is printed as it is done, so that a Ctrl-C keeps the rows measured.
    print(ROW_HEADER, flush=True)
    for m in args.models:
        rows.append(bench(m, args.frames, args.full_frames))
        print(_row_line(rows[-1]), flush=True)
    if not args.no_substructured and DEVICE[0] is None:
        for r in rows:
            for workers in (1, 2) if r["model"] in DOMAIN_FILES else ():
                if not sub_rows:
                    print("\n" + SUBSTRUCTURED_HEADER, flush=True)
                sub_rows.append(bench_substructured(r["model"], args.frames, r, workers))
                print(_substructured_line(sub_rows[-1]), flush=True)
    report.write()


if __name__ == "__main__":
    run(main)

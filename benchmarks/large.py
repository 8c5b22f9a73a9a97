"""NNWarp at scale: an authors' model refined 1:8 past the paper's largest (the maple
bonsai, 255,552 tets in 1,771 domains), run in full space, modally reduced and
substructured, with set-up, factorization, frame split, FPS against full-space NNWarp
and the paper's bonsai, peak memory and the error of the fast runs against full-space
NNWarp.

    python benchmarks/large.py [--model dragon|armadillo] [--levels 1] [--frames 30]
        [--r 40] [--methods full-space,reduced,substructured] [--blas-threads N]
        [--json FILE]

The model is refined ``--levels`` times by `nnwarp.mesh.refine.refine` (the dragon once:
51,850 -> 414,800 tets); the anchors follow `refine_anchors` (an anchored patch stays
anchored) and every child tet inherits its parent's domain in the authors' decomposition
(the stray tets `Domains.from_file` moves are moved first). Set-up as in
benchmarks/runtime.py: the shipped Neo-Hookean net (float32 inference), gravity, E = 1e4,
nu = 0.3, density 1, implicit Euler with dt = 0.01 s, Rayleigh (0.5, 0.01).

Methods, each in a fresh subprocess so its peak memory is its own (full-space first when
it is run: it is the reference of the FPS ratio and of the errors; without it both are
left out, and a line says so):

- full-space: `NNWarpSimulator`, one Cholesky factor of the whole system;
- reduced: `ReducedNNWarpSimulator` with --r modes (shift-invert Lanczos on a factor of
  K, the only factor it makes: its full-space system matrix is never stepped, so never
  factorized, `ReducedNNWarpSimulator.steps_full_space`);
- substructured: `SubstructuredSimulator` on the inherited domains, one block-diagonal
  factor of the stacked domains.

Reported per method: set-up s (constructing the simulator, domains included for the
substructured run), factor s (the Cholesky factorization inside it; for reduced the
factor of K), modal s (reduced only), median ms per frame split into solve (force
rotation + linear step, or the modal projection, update and reconstruction), warp
(curl, features, net, warp back) and rest (the frame less both: state bookkeeping, and
for the substructured run the frame forces, frame fits and interface forces), FPS =
1 / median frame, its ratio to full-space NNWarp's and to the paper's bonsai
(`PAPER["maple bonsai"]`, 5 FPS on the CPU), the solve the frames ran (`Cholesky.solver`;
none for the modal step), peak RSS (``ru_maxrss`` of the subprocess, taken before the
factor is inspected; in brackets the RSS still held after set-up: the factors, operators
and mesh, without the set-up's transients) and nnz(L) of the one CHOLMOD factor held
(for reduced, that of K; 8-byte values, so MB = 8 nnz / 2^20; CHOLMOD's supernodal
storage is a little larger). Errors: relative L2 of the displacements against full-space
NNWarp over all frames, sqrt(sum_t |u_t - u*_t|^2 / sum_t |u*_t|^2) ("run"), and at the
last frame ("last").

Every run starts from rest after `WARMUP_FRAMES` discarded warm-up steps (caches, and the
pre-factorized solve's repacking and kernel probe, `nnwarp.evaluate.bench`). Timings are
printed, never asserted; the 1-minute load average around each method's frames is
printed, as the machine may be shared.
"""

from __future__ import annotations

import interrupt_guard  # noqa: F401 - first: Ctrl-C in the imports below is one line

# isort: split
import argparse
import json
import os
import resource
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from common import (
    DOMAIN_FILES,
    DT,
    PAPER,
    RAYLEIGH,
    Figures,
    add_json_option,
    count,
    load_domains,
    load_model,
    names,
    parser,
    run,
    run_errors,
    runtime_options,
)
from nnwarp.errors import NNWarpError
from nnwarp.evaluate.bench import WARMUP_FRAMES
from nnwarp.fem.loads import Gravity
from nnwarp.mesh.refine import refine, refine_anchors
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.nn.nets import load_shipped_net
from nnwarp.sim.nnwarp import NNWarpSimulator
from nnwarp.sim.reduced import ReducedNNWarpSimulator
from nnwarp.substructure.domains import Domains
from nnwarp.substructure.simulate import SubstructuredSimulator

METHODS = ("full-space", "reduced", "substructured")
BONSAI = "maple bonsai"
"""The paper's largest model (`PAPER`), whose CPU FPS the FPS column is compared to."""


def refined_model(name: str, levels: int) -> dict:
    """The model refined ``levels`` times, with its anchors and inherited domain labels.

    Returns
    -------
    {"mesh": TetMesh, "anchors": (k,) int64, "labels": (m,) int64 domain of each tet,
    "coarse_tets", "coarse_nodes", "refine_s"}.
    """
    mesh, anchors = load_model(name)
    labels = np.asarray(load_domains(name, mesh, anchors).labels)
    out = {"coarse_tets": mesh.n_tets, "coarse_nodes": mesh.n_nodes}
    t0 = time.perf_counter()
    for _ in range(levels):
        anchors = refine_anchors(mesh, anchors)
        mesh, labels = refine(mesh, labels, name=f"{mesh.name}+")
    out["refine_s"] = time.perf_counter() - t0
    return {**out, "mesh": mesh, "anchors": anchors, "labels": labels}


def _peak_mb() -> float:
    """Peak resident set size of this process so far, MiB (Linux ru_maxrss is KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _rss_mb() -> float | None:
    """Current resident set size of this process, MiB (None where /proc is missing)."""
    try:
        pages = int(Path("/proc/self/statm").read_text().split()[1])
    except (OSError, IndexError, ValueError):
        return None
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def _factor_nnz(factor: object) -> int | None:
    """nnz(L) of a CHOLMOD-backed `Cholesky` (None for another backend).

    CHOLMOD exposes L only as a simplicial copy, so this converts the factor in place
    and copies it: call it after the timings and the peak memory are taken.
    """
    if getattr(factor, "backend", None) != "cholmod":
        return None
    return int(factor._factor.L().nnz)


def build(method: str, model: dict, r: int) -> tuple[object, dict]:
    """(simulator, set-up figures) of one method on the refined model."""
    mesh, anchors = model["mesh"], model["anchors"]
    net = load_shipped_net("neo-hookean")
    common = runtime_options(np.float32)
    t0 = time.perf_counter()
    info: dict = {}
    if method == "full-space":
        sim = NNWarpSimulator(mesh, anchors, net, **common)
        info["factor_s"] = [sim.linear.factor_seconds]
        info["dofs"] = sim.linear.assembler.n_free
    elif method == "reduced":
        sim = ReducedNNWarpSimulator(mesh, anchors, net, r, **common)
        info["factor_s"] = [sim.reduced.factor_seconds]
        info["modal_s"] = sim.modal_seconds
        info["r"] = sim.r
        info["dofs"] = sim.linear.assembler.n_free
    elif method == "substructured":
        domains = Domains.from_labels(mesh, model["labels"], anchors)
        info["domains_s"] = time.perf_counter() - t0
        info["domains"] = domains.n_domains
        sim = SubstructuredSimulator(mesh, anchors, domains, net, **common)
        info["factor_s"] = [sim.inner.linear.factor_seconds]
        info["dofs"] = sim.inner.linear.assembler.n_free
        info["stacked_nodes"] = sim.stacked.mesh.n_nodes
    else:  # pragma: no cover - argparse restricts the choice
        raise ValueError(f"unknown method {method!r}")
    info["setup_s"] = time.perf_counter() - t0
    return sim, info


def _split_timers(sim: object) -> dict[str, float]:
    """Accumulated (solve, warp) seconds of a simulator's NNWarp step."""
    inner = sim.inner if isinstance(sim, SubstructuredSimulator) else sim
    return {"solve": inner.timings["solve"], "warp": inner.timings["warp"]}


def run_frames(
    sim: object, f: np.ndarray, frames: int, warmup: int = WARMUP_FRAMES
) -> tuple[np.ndarray, dict]:
    """Displacements (frames,n,3) from rest and per-frame medians of the split (ms), after
    ``warmup`` steps (caches, first-call allocations, the solve's repacking and kernel
    probe)."""
    state = sim.init_state()
    for _ in range(warmup):
        state = sim.step(state, f)
    state = sim.init_state()
    us = np.empty((frames, sim.mesh.n_nodes, 3))
    parts = {"frame": [], "solve": [], "warp": []}
    for i in range(frames):
        before = _split_timers(sim)
        t = time.perf_counter()
        state = sim.step(state, f)
        parts["frame"].append(time.perf_counter() - t)
        after = _split_timers(sim)
        for k in ("solve", "warp"):
            parts[k].append(after[k] - before[k])
        us[i] = state.u
    frame = np.array(parts["frame"])
    rest = frame - np.array(parts["solve"]) - np.array(parts["warp"])
    ms = {k: 1e3 * float(np.median(v)) for k, v in parts.items()}
    ms["rest"] = 1e3 * float(np.median(rest))
    ms["frame_min"] = 1e3 * float(frame.min())
    return us, ms


def _solver(method: str, sim: object) -> str:
    """The solve the frames ran (`Cholesky.solver`); the modal step makes none (and
    asking its linear simulator for the factor would factorize the system matrix)."""
    if method == "reduced":
        return "none (modal step)"
    linear = (sim.inner if isinstance(sim, SubstructuredSimulator) else sim).linear
    return linear.factor.solver


def worker(args: argparse.Namespace) -> None:
    """One method in this process: writes ``<out>/<method>.json`` and ``.npy``.

    Ctrl-C reaches the whole foreground process group: the worker ignores it and the
    parent, which reports it, ends the worker (SIGTERM, whose default ends it quietly).
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if args.blas_threads:
        from threadpoolctl import threadpool_limits

        threadpool_limits(limits=args.blas_threads)
    model = refined_model(args.model, args.levels)
    mesh: TetMesh = model["mesh"]
    sim, info = build(args.worker, model, args.r)
    info["setup_peak_rss_mb"] = _peak_mb()
    info["rss_after_setup_mb"] = _rss_mb()
    f = Gravity(density=1.0).nodal_forces(mesh.X, mesh.node_volumes)
    load_before = os.getloadavg()[0]
    u, ms = run_frames(sim, f, args.frames)
    info["load_avg_1min"] = [load_before, os.getloadavg()[0]]
    row = {
        "method": args.worker,
        "model": args.model,
        "levels": args.levels,
        "nodes": mesh.n_nodes,
        "tets": mesh.n_tets,
        "anchors": len(model["anchors"]),
        "full_dofs": 3 * (mesh.n_nodes - len(model["anchors"])),
        "coarse_tets": model["coarse_tets"],
        "coarse_nodes": model["coarse_nodes"],
        "refine_s": model["refine_s"],
        **info,
        "frames": args.frames,
        "ms": ms,
        "fps": 1e3 / ms["frame"],
        "paper_bonsai_fps_cpu": PAPER[BONSAI]["fps_cpu"],
        "fps_ratio_to_paper_bonsai": 1e3 / ms["frame"] / PAPER[BONSAI]["fps_cpu"],
        "solver": _solver(args.worker, sim),
        "peak_rss_mb": _peak_mb(),
        "max_u": float(np.linalg.norm(u, axis=2).max()),
    }
    # The reduced run factors only K, for the modal analysis (its full-space system
    # matrix is never solved, so never factorized): one factor held by every method.
    linear = (sim.inner if isinstance(sim, SubstructuredSimulator) else sim).linear
    factor = linear._static_factor if args.worker == "reduced" else linear.factor  # noqa: SLF001
    nnz = _factor_nnz(factor)
    if nnz is not None:
        row["factor_nnz"] = nnz
        row["factor_mb"] = 8.0 * nnz / 2**20
        row["factors_held"] = 1
    out = Path(args.out)
    np.save(out / f"{args.worker}.npy", u)
    (out / f"{args.worker}.json").write_text(json.dumps(row, indent=2))


def spawn(method: str, args: argparse.Namespace, out: Path) -> dict:
    """Run one method in a fresh interpreter and read back its figures; on Ctrl-C or
    SIGTERM (KeyboardInterrupt, `common.run`) the worker is ended before this returns."""
    cmd = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--worker",
        method,
        "--out",
        str(out),
        "--model",
        args.model,
        "--levels",
        str(args.levels),
        "--frames",
        str(args.frames),
        "--r",
        str(args.r),
    ]
    if args.blas_threads:
        cmd += ["--blas-threads", str(args.blas_threads)]
    t0 = time.perf_counter()
    # The child starts with SIGINT ignored (inherited through exec, and kept by Python),
    # so a Ctrl-C during its imports prints nothing there either.
    before = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        proc = subprocess.Popen(cmd)
    finally:
        signal.signal(signal.SIGINT, before)
    try:
        rc = proc.wait()
    except BaseException:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        raise
    if rc != 0:
        # a library error for `run`: the rows done are printed and written, not lost
        raise NNWarpError(f"the {method} run failed (exit status {rc})")
    row = json.loads((out / f"{method}.json").read_text())
    row["process_s"] = time.perf_counter() - t0
    return row


def print_table(rows: list[dict]) -> None:
    first = rows[0]
    print(
        f"{first['model']} refined {first['levels']}x: {first['coarse_tets']} ->"
        f" {first['tets']} tets, {first['coarse_nodes']} -> {first['nodes']} nodes,"
        f" {first['anchors']} anchors, {first['full_dofs']} free DOFs;"
        f" refinement {first['refine_s']:.2f} s; {first['frames']} frames"
    )
    print()
    full = next((r for r in rows if r["method"] == "full-space"), None)
    if full is None:
        print(
            "full-space NNWarp was not run (not in --methods): no x full-space FPS and no"
            " error against it"
        )
    print(
        "| method | DOFs | set-up s | factor s | modal s | frame ms (min) | solve | warp"
        f" | rest | FPS | x full-space FPS | x paper bonsai FPS ({PAPER[BONSAI]['fps_cpu']})"
        " | solver"
        " | peak RSS MB (held) | nnz(L) M (MB) | err vs full % (run / last) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    loads = []
    for r in rows:
        ms = r["ms"]
        name = r["method"]
        if name == "reduced":
            name += f" (r = {r['r']})"
        elif name == "substructured":
            name += f" ({r['domains']} domains)"
        factor = " + ".join(f"{s:.1f}" for s in r["factor_s"])
        modal = f"{r['modal_s']:.1f}" if "modal_s" in r else "-"
        nnz = "-"
        if "factor_nnz" in r:
            nnz = f"{r['factor_nnz'] / 1e6:.1f} ({r['factor_mb']:.0f})"
        ratio = "-" if "fps_ratio_to_full_space" not in r else f"{r['fps_ratio_to_full_space']:.2f}"
        held_mb = "-" if r["rss_after_setup_mb"] is None else f"{r['rss_after_setup_mb']:.0f}"
        err = r.get("error_vs_full")
        err = (
            "0 (reference)"
            if r["method"] == "full-space"
            else ("-" if err is None else f"{100 * err['run']:.2f} / {100 * err['last']:.2f}")
        )
        print(
            f"| {name} | {r['dofs']} | {r['setup_s']:.1f} | {factor} | {modal} |"
            f" {ms['frame']:.1f} ({ms['frame_min']:.1f}) | {ms['solve']:.1f} |"
            f" {ms['warp']:.1f} | {ms['rest']:.1f} | {r['fps']:.1f} | {ratio} |"
            f" {r['fps_ratio_to_paper_bonsai']:.2f} | {r['solver']} |"
            f" {r['peak_rss_mb']:.0f} ({held_mb}) | {nnz} | {err} |"
        )
        loads.append(f"{r['method']} {r['load_avg_1min'][0]:.1f}-{r['load_avg_1min'][1]:.1f}")
    print()
    print("1-min load average before-after the frames: " + ", ".join(loads))


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--model", default="dragon", choices=sorted(DOMAIN_FILES))
    ap.add_argument("--levels", type=count(0), default=1, help="1:8 refinements of the model")
    ap.add_argument("--frames", type=count(1), default=30, help="timed frames per method")
    ap.add_argument("--r", type=count(1), default=40, help="modes of the reduced run")
    ap.add_argument(
        "--methods",
        type=names(METHODS, "method"),
        default=",".join(METHODS),
        help="comma-separated, of " + ", ".join(METHODS),
    )
    ap.add_argument(
        "--blas-threads",
        type=count(1),
        default=None,
        help="limit BLAS/OpenMP threads (threadpoolctl)",
    )
    add_json_option(ap)
    ap.add_argument("--worker", default=None, choices=METHODS, help=argparse.SUPPRESS)
    ap.add_argument("--out", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker is not None:
        worker(args)
        return
    # full-space first: the reference of the FPS ratio and of the errors
    methods = sorted(dict.fromkeys(args.methods), key=lambda m: m != "full-space")
    report = Figures(
        "large",
        args.json,
        command=" ".join(["python", "benchmarks/large.py", *sys.argv[1:]]),
        blas_threads=args.blas_threads,
        net_dtype="float32",
        dt=DT,
        rayleigh=RAYLEIGH,
        warmup_frames=WARMUP_FRAMES,
        full_space_run="full-space" in methods,
        rows=[],
        show=lambda: print_table(report.rows),
    )
    rows = report.rows
    with tempfile.TemporaryDirectory(prefix="nnwarp-large-") as tmp:
        out = Path(tmp)
        for m in methods:
            row = spawn(m, args, out)
            if m != "full-space" and "full-space" in methods:
                ref = rows[0]
                row["fps_ratio_to_full_space"] = row["fps"] / ref["fps"]
                row["error_vs_full"] = run_errors(
                    np.load(out / f"{m}.npy"), np.load(out / "full-space.npy")
                )
            elif m == "full-space":
                row["fps_ratio_to_full_space"] = 1.0
            rows.append(row)
    print_table(rows)
    report.write()


if __name__ == "__main__":
    run(main)

"""How NNWarp's frame cost grows with the mesh: from the beam to the refined dragon.

    python benchmarks/scaling.py [--models beam,bar,armadillo,dragon,armadillo+,dragon+]
        [--frames 30] [--json FILE] [--svg FILE]

Each model runs full-space NNWarp (the shipped Neo-Hookean net in float32, gravity,
E = 1e4, nu = 0.3, density 1, implicit Euler dt = 0.01 s, Rayleigh (0.5, 0.01), one BLAS
thread) for ``--frames`` frames from rest after `WARMUP_FRAMES` warm-up steps (the
pre-factorized solve is repacked for the compiled sweeps after
`nnwarp.solvers.cholesky.COMPILE_AFTER` solves and its kernel chosen on the next ones:
`nnwarp.solvers.supernodal`), in this one process, one model after the other. Models:
``beam`` (the training beam, 24 x 4 x 4 cells), ``bar`` (the same box at 48 x 8 x 8),
the authors' ``armadillo`` and ``dragon``, and ``armadillo+`` / ``dragon+``, each
refined once 1:8 (`benchmarks/large.py`'s `refined_model`; the dragon's 13,749 nodes
become about 95k).

Per model: the median frame (ms), its split by the simulator's own timers into the
linear step (force rotation and the pre-factorized solve) and the warp (curl, features,
net, warp back), the median of the bare triangular solve pair alone (the factor applied
to a fixed right-hand side: a frame's floor), the per-node part = frame - bare solve,
and the solve the frames ran (`Cholesky.solver`). Printed: the table, the frame over the
solve (the race the frame runs against its floor), and a least-squares fit of the
per-node part against the node count (ns per node and the fit's R^2): the per-node part
is linear in the nodes when R^2 is near 1. ``--svg`` writes the plot (frame, solve and
per-node part against nodes, log-log) as a text SVG for docs/results.md.
"""

from __future__ import annotations

import interrupt_guard  # noqa: F401 - first: Ctrl-C in the imports below is one line

# isort: split
import time

import numpy as np

from common import Figures, add_json_option, count, names, parser, run
from large import refined_model, run_frames
from nnwarp.evaluate.bench import WARMUP_FRAMES
from nnwarp.fem.loads import Gravity
from nnwarp.files import check_output_file
from nnwarp.mesh.load import beam_like
from nnwarp.sim.registry import build
from nnwarp.sim.setup import Body, Setup, Stepping
from nnwarp.sim.simulator import BuildOptions
from nnwarp.sim.threads import one_blas_thread

MODELS = ("beam", "bar", "armadillo", "dragon", "armadillo+", "dragon+")
STEPPING = Stepping("implicit-euler", 0.01, (0.5, 0.01))


def model_mesh(name: str) -> tuple[object, np.ndarray]:
    """(mesh, anchors) of a `MODELS` name."""
    if name == "beam":
        return beam_like("box", (24, 4, 4))
    if name == "bar":
        return beam_like("box", (48, 8, 8))
    base = name.rstrip("+")
    if base not in ("armadillo", "dragon"):
        raise SystemExit(f"unknown model {name!r}; choose from {', '.join(MODELS)}")
    model = refined_model(base, 1 if name.endswith("+") else 0)
    return model["mesh"], model["anchors"]


def bare_solve_ms(sim: object, repeat: int = 15) -> float:
    """Median ms of the linear model's factor applied to one fixed right-hand side."""
    factor = sim.linear.factor
    rhs = np.random.default_rng(0).normal(size=sim.linear.assembler.n_free)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        factor.solve(rhs)
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def measure(name: str, frames: int) -> dict:
    """One model's row (see the module docstring)."""
    mesh, anchors = model_mesh(name)
    setup = Setup(Body(mesh, anchors, young=1e4), STEPPING, (Gravity(),))
    t0 = time.perf_counter()
    sim = build("nnwarp", setup, BuildOptions(net_dtype="float32"))
    setup_s = time.perf_counter() - t0
    with one_blas_thread():
        _, ms = run_frames(sim, setup.forces(), frames, WARMUP_FRAMES)
        solve = bare_solve_ms(sim)
    return {
        "model": name,
        "nodes": mesh.n_nodes,
        "tets": mesh.n_tets,
        "setup_s": setup_s,
        "frame_ms": ms["frame"],
        "linear_step_ms": ms["solve"],
        "warp_ms": ms["warp"],
        "bare_solve_ms": solve,
        "per_node_ms": ms["frame"] - solve,
        "frame_over_solve": ms["frame"] / solve,
        "solver": sim.linear.factor.solver,
    }


def fit(rows: list[dict]) -> dict:
    """Least squares per_node_ms = a + b nodes: b in ns per node, and R^2."""
    n = np.array([r["nodes"] for r in rows], dtype=float)
    y = np.array([r["per_node_ms"] for r in rows])
    A = np.stack([np.ones_like(n), n], axis=1)
    (a, b), *_ = np.linalg.lstsq(A, y, rcond=None)
    ss = float(((y - (a + b * n)) ** 2).sum())
    total = float(((y - y.mean()) ** 2).sum())
    r2 = 1.0 - ss / total if total > 0 else float("nan")  # NaN: null in the JSON
    return {"ms_at_zero": float(a), "ns_per_node": 1e6 * float(b), "r2": r2}


def write_svg(rows: list[dict], path: str) -> None:
    """The log-log plot of frame, bare solve and per-node part against nodes."""
    import matplotlib

    matplotlib.use("Agg")
    matplotlib.rcParams["svg.fonttype"] = "none"  # text as text: a small file
    import matplotlib.pyplot as plt

    n = [r["nodes"] for r in rows]
    fig, ax = plt.subplots(figsize=(6, 4))
    for key, label in (
        ("frame_ms", "frame"),
        ("bare_solve_ms", "pre-factorized solve"),
        ("per_node_ms", "per-node part (frame - solve)"),
    ):
        ax.loglog(n, [r[key] for r in rows], "o-", label=label)
    for r in rows:
        ax.annotate(
            r["model"],
            (r["nodes"], r["frame_ms"]),
            fontsize=7,
            xytext=(3, 3),
            textcoords="offset points",
        )
    ax.set_xlabel("nodes")
    ax.set_ylabel("ms a frame (median)")
    ax.set_title("NNWarp full space, one process, one BLAS thread")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, format="svg", metadata={"Date": None})
    print(f"wrote {path}")


def main(argv: list[str] | None = None) -> int:
    p = parser(__doc__)
    p.add_argument(
        "--models",
        type=names(MODELS),
        default=",".join(MODELS),
        help="comma-separated, of " + ", ".join(MODELS),
    )
    p.add_argument("--frames", type=count(1), default=30, help="timed frames per model")
    add_json_option(p, "the rows and the fit")
    p.add_argument("--svg", default=None, help="write the plot here (SVG)")
    args = p.parse_args(argv)
    if args.svg is not None:
        check_output_file(args.svg, "--svg")
    report = Figures("scaling", args.json, warmup_frames=WARMUP_FRAMES, rows=[], fit=None)
    rows = report.rows
    for name in args.models:
        row = measure(name, args.frames)
        rows.append(row)
        print(
            f"{name}: {row['nodes']} nodes, frame {row['frame_ms']:.2f} ms, solve"
            f" {row['bare_solve_ms']:.2f} ms, per-node {row['per_node_ms']:.2f} ms",
            flush=True,
        )
    print(
        "\n| model | nodes | tets | frame ms | linear step ms | warp ms | bare solve ms |"
        " per-node ms | frame / solve | solver |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['model']} | {r['nodes']:,} | {r['tets']:,} | {r['frame_ms']:.2f} |"
            f" {r['linear_step_ms']:.2f} | {r['warp_ms']:.2f} | {r['bare_solve_ms']:.2f} |"
            f" {r['per_node_ms']:.2f} | {r['frame_over_solve']:.2f} | {r['solver']} |"
        )
    line = report["fit"] = fit(rows) if len(rows) >= 3 else None
    if line is not None:
        print(
            f"\nper-node part = {line['ms_at_zero']:.3f} ms + {line['ns_per_node']:.1f} ns x"
            f" nodes (R^2 = {line['r2']:.4f})"
        )
    else:
        print("\nno fit of the per-node part: it needs at least 3 models")
    if args.svg:
        write_svg(rows, args.svg)
    report.write()
    return 0


if __name__ == "__main__":
    run(main)

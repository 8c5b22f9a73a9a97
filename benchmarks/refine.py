"""Refinement on demand (`nnwarp.sim.refine`): convergence and cost on the authors' beam
and dragon under gravity at the generalization suite's deformation levels.

Static: NNWarp's pose refined iteration by iteration toward full FEM's equilibrium (the
relative L2 error and residual after each iteration: the convergence curves). Cost, from
one run on the same mesh: a linear frame, an NNWarp frame, NNWarp frames refined by 1 and
by 3 iterations, one step iteration (timed by the refiner, `RefineInfo.seconds`; and half
the difference of those frames) and one static iteration.
Dynamics: 60 frames of NNWarp, refined NNWarp and linear against full FEM, Rayleigh
(1, 0.01) (mean relative L2 error).

    python benchmarks/refine.py [--models beam,dragon] [--levels 0.1,0.25] [--iterations 20]
        [--frames 60] [--json FILE] [--out DIR]

--models: the authors' models (beam, dragon, armadillo); --levels: linear elasticity's
largest displacement as a share of the model's diagonal (each > 0).
"""

from __future__ import annotations

import interrupt_guard  # noqa: F401 - first: Ctrl-C in the imports below is one line

# isort: split
import time
from pathlib import Path

import numpy as np

from common import (
    Figures,
    add_json_option,
    add_models_option,
    count,
    levels,
    load_model,
    parser,
    run,
)
from nnwarp.evaluate.bench import WARMUP_FRAMES
from nnwarp.evaluate.compare import CompareConfig, build_simulator, simulate
from nnwarp.evaluate.generalization import young_for_level
from nnwarp.evaluate.metrics import relative_l2
from nnwarp.fem.assembly import ElasticBody
from nnwarp.fem.loads import Gravity
from nnwarp.fem.materials import material_by_name
from nnwarp.files import check_output_folder
from nnwarp.sim.full import solve_static
from nnwarp.sim.refine import RefineOptions


def _median_ms(sim, forces, frames: int) -> float:
    """Median ms a frame over ``frames`` frames after `WARMUP_FRAMES` warm-up frames (a
    fresh simulator's first frames try its kernels: the beam's frame read 9.9 ms, 1.7
    warm)."""
    simulate(sim, forces, WARMUP_FRAMES)
    _, seconds, _ = simulate(sim, forces, frames)
    return 1e3 * float(np.median(seconds))


def bench(model: str, level: float, iterations: int, frames: int) -> dict:
    mesh, anchors = load_model(model)
    forces = Gravity((0.0, -9.8, 0.0), 1.0).nodal_forces(mesh.X, mesh.node_volumes)
    E = young_for_level(mesh, anchors, forces, level)
    body = ElasticBody(mesh, material_by_name("neo-hookean", E, 0.3), anchors, 1.0)
    u_full, _ = solve_static(body, forces)
    base = dict(young=E, gravity=(0.0, -9.8, 0.0), rayleigh=(1.0, 0.01), net_dtype="float32")
    nn = build_simulator("nnwarp", mesh, anchors, CompareConfig(**base))
    u0, a0, _ = nn.quasi_static(forces)
    starts = nn.static_starts(forces, a0, u0)  # the refinement's starts
    curve = [relative_l2(nn.refine_static(dict(starts), forces, 0), u_full)]
    nn.refine_static(starts, forces, 0)
    t0 = time.perf_counter()
    nn.refine_static(
        starts,
        forces,
        RefineOptions(iterations=iterations, tol=0.0, retry=0.0),
        on_iteration=lambda u: curve.append(relative_l2(u, u_full)),
    )
    static_s = time.perf_counter() - t0
    info = nn.last_refine
    row = {
        "model": model,
        "nodes": mesh.n_nodes,
        "level": level,
        "young": E,
        "start": info.start,
        "start_errors": {k: relative_l2(v, u_full) for k, v in starts.items()},
        "static_error": curve,
        "static_residual": info.residuals,
        "static_ms_per_iteration": 1e3 * static_s / max(info.iterations, 1),
        "static_iteration_ms": 1e3 * info.seconds / max(info.iterations, 1),
        "static_evaluations": info.evaluations,
    }
    # Frame costs, one sitting: linear, NNWarp, NNWarp refined by 1 and 3 iterations.
    lin = build_simulator("linear", mesh, anchors, CompareConfig(**base))
    row["linear_ms"] = _median_ms(lin, forces, 20)
    row["nnwarp_ms"] = _median_ms(nn, forces, 20)
    for k in (1, 3):
        sim = build_simulator("nnwarp", mesh, anchors, CompareConfig(**base, refine=k))
        sim.refiner  # noqa: B018 - set up outside the timed frames
        row[f"refined{k}_ms"] = _median_ms(sim, forces, 20)
    # The step iteration timed by the refiner itself (RefineInfo.seconds: its frames and
    # iterations, without the step's set-up), over 20 steps of the x3 simulator.
    per_iteration, state = [], sim.init_state()
    for _ in range(20):
        state = sim.step(state, forces)
        done = sim.last_refine
        if done.iterations:
            per_iteration.append(done.seconds / done.iterations)
    row["ms_per_step_iteration"] = 1e3 * float(np.median(per_iteration or [np.nan]))
    row["iteration_over_linear"] = row["ms_per_step_iteration"] / row["linear_ms"]
    # The same from the frames, x3 - x1 over two (both run under one BLAS thread, see
    # nnwarp.sim.refine.one_blas_thread): noisy where a step's set-up (a tangent
    # assembly under the tangent damping) dominates the frame.
    row["step_iteration_by_difference_ms"] = (row["refined3_ms"] - row["refined1_ms"]) / 2.0
    # Dynamics against full FEM.
    full = build_simulator("full", mesh, anchors, CompareConfig(**base))
    ref, _, _ = simulate(full, forces, frames)
    for name, k in (("linear", 0), ("nnwarp", 0), ("refined", 3)):
        method = "linear" if name == "linear" else "nnwarp"
        sim = build_simulator(method, mesh, anchors, CompareConfig(**base, refine=k))
        us, _, _ = simulate(sim, forces, frames)
        errors = [relative_l2(u, r) for u, r in zip(us, ref, strict=True)]
        row[f"dynamic_{name}"] = float(np.mean(errors))
    return row


def plot(rows: list[dict], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for r in rows:
        label = f"{r['model']} {100 * r['level']:g}%"
        axes[0].semilogy(100 * np.maximum(r["static_error"], 1e-6), marker="o", label=label)
        axes[1].semilogy(r["static_residual"], marker="o", label=label)
    axes[0].set_ylabel("relative L2 error vs full FEM (%)")
    axes[1].set_ylabel("relative residual")
    for ax in axes:
        ax.set_xlabel("refinement iteration")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main() -> None:
    """Run every model and level; print the curves and costs, plot, write the JSON."""
    p = parser(__doc__)
    add_models_option(p, "beam,dragon")
    p.add_argument(
        "--levels", type=levels, default="0.1,0.25", help="comma-separated levels, each > 0"
    )
    p.add_argument("--iterations", type=count(1), default=20, help="static refinement iterations")
    p.add_argument("--frames", type=count(1), default=60, help="frames of the dynamics run")
    add_json_option(p, "the rows")
    p.add_argument("--out", default="out/refine", help="folder for convergence.png")
    args = p.parse_args()
    out = check_output_folder(args.out, "--out")
    report = Figures("refine", args.json, rows=[])
    rows = report.rows
    for model in args.models:
        for level in args.levels:
            r = bench(model, level, args.iterations, args.frames)
            rows.append(r)
            curve = " ".join(f"{100 * e:.2f}" for e in r["static_error"][:11])
            print(
                f"{model} {100 * level:g}% (E={r['young']:.4g}, start {r['start']}): static error"
                f" by iteration (%): {curve}\n  linear {r['linear_ms']:.2f} ms, NNWarp"
                f" {r['nnwarp_ms']:.2f} ms, refined x1 {r['refined1_ms']:.2f} ms, x3"
                f" {r['refined3_ms']:.2f} ms; one step iteration {r['ms_per_step_iteration']:.2f}"
                f" ms = {r['iteration_over_linear']:.2f} x a linear frame (from the frames"
                f" {r['step_iteration_by_difference_ms']:.2f} ms); one static iteration"
                f" {r['static_iteration_ms']:.1f} ms ({r['static_ms_per_iteration']:.1f} ms with"
                f" the starts and repair)\n  dynamics, mean error over"
                f" {args.frames} frames: linear {100 * r['dynamic_linear']:.2f}%, NNWarp"
                f" {100 * r['dynamic_nnwarp']:.2f}%, refined x3 {100 * r['dynamic_refined']:.3f}%",
                flush=True,
            )
    print(f"wrote {plot(rows, out / 'convergence.png')}")
    report.write()


if __name__ == "__main__":
    run(main)

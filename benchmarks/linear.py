"""Factorization and one linear step on the authors' beam, dragon and armadillo,
beside the paper's Table 1 (factorization 6.9 / 307 / 403 ms, solve < 1 / 15 / 15 ms).

    python benchmarks/linear.py [--models beam,dragon,armadillo] [--steps 50] [--json FILE]
"""

from __future__ import annotations

import interrupt_guard  # noqa: F401 - first: Ctrl-C in the imports below is one line

# isort: split
import time

import numpy as np

from common import (
    PAPER,
    Figures,
    add_json_option,
    add_models_option,
    count,
    load_model,
    parser,
    run,
    timed,
)
from nnwarp.fem.loads import Gravity
from nnwarp.sim.integrators import ImplicitEuler
from nnwarp.sim.linear import LinearSimulator


def bench(name: str, steps: int) -> dict:
    mesh, anchors = load_model(name)
    t0 = time.perf_counter()
    sim = LinearSimulator(
        mesh,
        anchors,
        young=120.0,
        poisson=0.3,
        density=1.0,
        integrator=ImplicitEuler(0.01),
        rayleigh=(0.04, 0.04),
    )
    setup = time.perf_counter() - t0
    f = Gravity(density=1.0).nodal_forces(mesh.X, sim.body.node_volume)
    rhs = np.ones(sim.system.shape[0])
    solve = min(timed(lambda: sim.factor.solve(rhs))[0] for _ in range(steps))
    state = sim.init_state()
    step_times = []
    for _ in range(steps):
        t = time.perf_counter()
        state = sim.step(state, f)
        step_times.append(time.perf_counter() - t)
    paper = PAPER[name]
    factorization_ms = 1e3 * sim.factor_seconds
    return {
        "model": name,
        "nodes": mesh.n_nodes,
        "tets": mesh.n_tets,
        "dofs": sim.assembler.n_free,
        "backend": sim.backend,
        "setup_ms": 1e3 * setup,
        "factorization_ms": factorization_ms,
        "solve_ms": 1e3 * solve,
        "step_ms": 1e3 * float(np.median(step_times)),
        "paper_factorization_ms": paper["factorization_ms"],
        "paper_solve_ms": paper["solve_ms"],
        "factorization_ratio": factorization_ms / paper["factorization_ms"],
    }


def main() -> None:
    ap = parser(__doc__)
    add_models_option(ap, "beam,dragon,armadillo")
    ap.add_argument(
        "--steps",
        type=count(1),
        default=50,
        help="solves and steps timed (the fastest solve, the median step)",
    )
    add_json_option(ap)
    args = ap.parse_args()
    report = Figures("linear", args.json, rows=[])
    rows = report.rows
    for m in args.models:
        rows.append(bench(m, args.steps))
        r = rows[-1]
        print(
            f"{m}: factorization {r['factorization_ms']:.1f} ms, step {r['step_ms']:.2f} ms",
            flush=True,
        )
    print(
        "| model | tets | backend | factorization ms (paper, ratio) | solve ms (paper) "
        "| step ms | step FPS |"
    )
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['model']} | {r['tets']} | {r['backend']} | {r['factorization_ms']:.1f} "
            f"({r['paper_factorization_ms']}, x{r['factorization_ratio']:.2f}) | "
            f"{r['solve_ms']:.2f} ({r['paper_solve_ms']}) | {r['step_ms']:.2f} | "
            f"{1e3 / r['step_ms']:.0f} |"
        )
    report.write()


if __name__ == "__main__":
    run(main)

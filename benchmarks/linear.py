"""Factorization and one linear step on the authors' beam, dragon and armadillo,
beside the paper's Table 1 (factorization 6.9 / 307 / 403 ms, solve < 1 / 15 / 15 ms).

    python benchmarks/linear.py [--models beam,dragon,armadillo] [--steps 50] [--json FILE]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from common import PAPER, load_model, machine, write_json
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
    solve = min(_time(lambda: sim.factor.solve(rhs)) for _ in range(steps))
    state = sim.init_state()
    step_times = []
    for _ in range(steps):
        t = time.perf_counter()
        state = sim.step(state, f)
        step_times.append(time.perf_counter() - t)
    return {
        "model": name,
        "nodes": mesh.n_nodes,
        "tets": mesh.n_tets,
        "dofs": sim.assembler.n_free,
        "backend": sim.backend,
        "setup_ms": 1e3 * setup,
        "factorization_ms": 1e3 * sim.factor_seconds,
        "solve_ms": 1e3 * solve,
        "step_ms": 1e3 * float(np.median(step_times)),
    }


def _time(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", default="beam,dragon,armadillo")
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--json", default=None, help="write the figures to this JSON file")
    args = ap.parse_args()
    rows = [bench(m, args.steps) for m in args.models.split(",")]
    print(
        "| model | tets | backend | factorization ms (paper, ratio) | solve ms (paper) "
        "| step ms | step FPS |"
    )
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        p = PAPER[r["model"]]
        r["paper_factorization_ms"] = p["factorization_ms"]
        r["paper_solve_ms"] = p["solve_ms"]
        r["factorization_ratio"] = r["factorization_ms"] / p["factorization_ms"]
        print(
            f"| {r['model']} | {r['tets']} | {r['backend']} | {r['factorization_ms']:.1f} "
            f"({p['factorization_ms']}, x{r['factorization_ratio']:.2f}) | "
            f"{r['solve_ms']:.2f} ({p['solve_ms']}) | {r['step_ms']:.2f} | "
            f"{1e3 / r['step_ms']:.0f} |"
        )
    write_json(args.json, {"benchmark": "linear", "machine": machine(), "rows": rows})


if __name__ == "__main__":
    main()

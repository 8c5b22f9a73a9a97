"""Full nonlinear FEM (the ground truth) on the authors' beam and dragon: cost of a frame.

A Neo-Hookean body (E = 1e4 Pa, nu = 0.3, density 1, stiff enough that gravity bends
the 6 x 1 x 1 beam by about a quarter of its length) falls from rest under gravity,
simulated by `FullSimulator` with implicit Euler, one step of dt = 1/30 s per frame.
Every step is a Newton solve (Wolfe line search, sparse Cholesky whose symbolic
analysis is done once) to a relative residual of 1e-5 (``--rtol``; at Newton's default
1e-6 the dragon's first step stalls: the line search compares energies whose round-off
exceeds the predicted decrease); the table gives, per Newton iteration, the assembly (energy,
forces and tangent, line search included), numeric factorization and triangular solve
times, the iterations per frame, the time of a frame and its FPS, and the ratio to the
paper's full nonlinear simulation of its 54,796-tet dinosaur at 0.04 FPS (Luo et al.
2020, Sec. 6; METHOD.md section 9).

    python benchmarks/nonlinear.py [--models beam,dragon] [--frames N] [--json FILE]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from common import load_model, machine, write_json
from nnwarp.fem.loads import Gravity
from nnwarp.fem.materials import NeoHookean
from nnwarp.sim.full import FullSimulator
from nnwarp.sim.integrators import ImplicitEuler
from nnwarp.solvers.newton import NewtonOptions

# Luo et al. 2020: full nonlinear FEM of the dinosaur (54,796 tets) ran at 0.04 FPS.
PAPER_FULL_FPS = 0.04
PAPER_FULL_TETS = 54796
# Frames simulated when --frames is not given: the dragon's Newton solves take seconds.
DEFAULT_FRAMES = {"beam": 10, "dragon": 3}


def bench(
    name: str, frames: int, young: float, poisson: float, dt: float, rtol: float = 1e-5
) -> dict:
    """Simulate `frames` frames of one model and collect per-iteration timings.

    Parameters
    ----------
    name : model name in `common.MODELS`.
    frames : number of time steps (one per frame).
    young, poisson : Neo-Hookean material (Pa, -).
    dt : time step in seconds.
    rtol : Newton's relative residual tolerance (against the force scale).

    Returns
    -------
    dict of figures (milliseconds unless the key says otherwise).
    """
    mesh, anchors = load_model(name)
    t0 = time.perf_counter()
    sim = FullSimulator(
        mesh,
        anchors,
        NeoHookean.from_young_poisson(young, poisson),
        density=1.0,
        integrator=ImplicitEuler(dt),
        rayleigh=(0.0, 0.0),  # undamped, as the figures in docs/results.md were taken
        newton=NewtonOptions(rtol=rtol),
    )
    setup = time.perf_counter() - t0
    f = Gravity(density=1.0).nodal_forces(mesh.X, sim.body.node_volume)
    state = sim.init_state()
    frame_s, iterations = [], []
    phases = {"assembly": 0.0, "factorization": 0.0, "solve": 0.0, "linesearch": 0.0}
    for _ in range(frames):
        t = time.perf_counter()
        state = sim.step(state, f)
        frame_s.append(time.perf_counter() - t)
        result = sim.last_result
        iterations.append(result.iterations)
        for key in phases:
            phases[key] += result.timings.get(key, 0.0)
    n_it = max(1, sum(iterations))
    # Frame 0 includes the symbolic analysis; the steady frame cost is the median of the rest.
    steady = float(np.median(frame_s[1:])) if frames > 1 else frame_s[0]
    return {
        "model": name,
        "nodes": mesh.n_nodes,
        "tets": mesh.n_tets,
        "dofs": sim.assembler.n_free,
        "backend": sim.factor.backend if sim.factor is not None else None,
        "frames": frames,
        "dt_s": dt,
        "young_pa": young,
        "poisson": poisson,
        "newton_rtol": rtol,
        "setup_ms": 1e3 * setup,
        "iterations": iterations,
        "iterations_per_frame": float(np.mean(iterations)),
        "assembly_ms_per_iteration": 1e3 * phases["assembly"] / n_it,
        "factorization_ms_per_iteration": 1e3 * phases["factorization"] / n_it,
        "solve_ms_per_iteration": 1e3 * phases["solve"] / n_it,
        "linesearch_ms_per_iteration": 1e3 * phases["linesearch"] / n_it,
        "first_frame_ms": 1e3 * frame_s[0],
        "frame_ms": 1e3 * steady,
        "fps": 1.0 / steady,
        "max_displacement": float(np.linalg.norm(state.u, axis=1).max()),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", default="beam,dragon")
    ap.add_argument("--frames", type=int, default=None, help="default: beam 10, dragon 3")
    ap.add_argument("--young", type=float, default=1e4, help="Young's modulus, Pa")
    ap.add_argument("--poisson", type=float, default=0.3)
    ap.add_argument("--dt", type=float, default=1.0 / 30.0, help="time step (one a frame), s")
    ap.add_argument(
        "--rtol",
        type=float,
        default=1e-5,
        help="Newton tolerance; at 1e-6 the dragon's first frame stalls (energy round-off)",
    )
    ap.add_argument("--json", default=None, help="write the figures to this JSON file")
    args = ap.parse_args()
    rows = []
    for name in args.models.split(","):
        frames = args.frames or DEFAULT_FRAMES.get(name, 3)
        rows.append(bench(name, frames, args.young, args.poisson, args.dt, args.rtol))
    print(
        "| model | tets | dofs | iters/frame | assembly ms/it | factor ms/it | solve ms/it "
        "| frame ms (first) | FPS | x paper full (0.04 FPS) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        r["paper_full_fps"] = PAPER_FULL_FPS
        r["paper_full_tets"] = PAPER_FULL_TETS
        r["speedup_vs_paper_full"] = r["fps"] / PAPER_FULL_FPS
        print(
            f"| {r['model']} | {r['tets']} | {r['dofs']} | {r['iterations_per_frame']:.1f} | "
            f"{r['assembly_ms_per_iteration']:.1f} | {r['factorization_ms_per_iteration']:.1f} | "
            f"{r['solve_ms_per_iteration']:.2f} | {r['frame_ms']:.0f} "
            f"({r['first_frame_ms']:.0f}) | {r['fps']:.2f} | "
            f"x{r['speedup_vs_paper_full']:.1f} |"
        )
    print(
        f"(paper: full nonlinear FEM of the {PAPER_FULL_TETS}-tet dinosaur at {PAPER_FULL_FPS} "
        "FPS, i7-5960X 8 cores; compare the dragon, 51,850 tets)"
    )
    write_json(args.json, {"benchmark": "nonlinear", "machine": machine(), "rows": rows})


if __name__ == "__main__":
    main()

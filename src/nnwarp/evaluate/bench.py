"""The paper's Table 1 (time performance) re-measured on the authors' models.

Luo et al. 2020, Table 1 (Intel i7-5960X 8 cores, GTX 970, Eigen's SimplicialLLT):
per model, the pre-factorization of the linear system matrix, one pre-factorized
solve, the NNWarp correction on the CPU, and the CPU / GPU frame rates. `PAPER` holds
those figures (the one copy in the project; `benchmarks/common.py` imports it).

`bench_model` measures the same quantities here for one of `MODELS` with the shipped
Neo-Hookean net, gravity, E = 1e4, nu = 0.3, density 1, implicit Euler dt = 0.01 s,
Rayleigh (0.5, 0.01):

- factorization: a fresh `Cholesky` of the linear system matrix (median of repeats);
- solve: the triangular solves of one step (median over the frames);
- correction: `NNWarpSimulator.warp`: curl, features, net, warp back (median);
- frame: one `NNWarpSimulator.step` (force rotation + solve + correction), FPS = 1/frame.

The paper runs its dragon and armadillo as 14 and 15 substructured domains, each warped
in its parent's frame. The columns above run NNWarp on the whole mesh in one frame (the
same linear solve, a cheaper correction), so they compare the solver and the per-node
work; the models with the authors' domain files (`DOMAIN_FILES`) are also run
substructured on those domains (`SubstructuredSimulator`, by default split over two
processes), whose FPS is the one to set beside the paper's.
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import numpy as np

from nnwarp.data.poses import TRAINING_YOUNG
from nnwarp.errors import ParameterError
from nnwarp.mesh.anchors import anchors_from_file
from nnwarp.mesh.io import read_mesh
from nnwarp.mesh.shipped import mesh_path
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.nn.nets import load_shipped_net
from nnwarp.sim.registry import build
from nnwarp.sim.run import run_simulation
from nnwarp.sim.setup import DT, INTEGRATOR, Body, Setup, Stepping
from nnwarp.sim.simulator import BuildOptions
from nnwarp.sim.state import State
from nnwarp.solvers.cholesky import Cholesky
from nnwarp.substructure.domains import Domains
from nnwarp.substructure.simulate import build_substructured

AUTHORS = "nnwarp-authors"
"""Name of the authors' mesh folder, found by `nnwarp.mesh.shipped.mesh_path`
(``$NNWARP_MESHES/nnwarp-authors``, else the copy shipped in the package)."""

MODELS: dict[str, tuple[str, str]] = {
    "beam": ("dummybar.1", "dummybar.1.constraint.txt"),
    "dragon": ("dragon.1", "dragon3.1.constraint.txt"),
    "armadillo": ("armadillo.1", "armadillo.1.constraint.txt"),
}
"""name -> (mesh basename, anchor DOF file) in the authors' folder."""

DOMAIN_FILES: dict[str, str] = {
    "dragon": "dragon4.domains.txt",
    "armadillo": "armadilo4.domains.txt",
}
"""The authors' substructuring domains of the models that have them."""

PAPER: dict[str, dict[str, float]] = {
    "beam": {
        "tets": 2629,
        "domains": 1,
        "factorization_ms": 6.9,
        "solve_ms": 1.0,  # "< 1 ms" in the paper: an upper bound
        "nnwarp_ms": 1.5,
        "fps_cpu": 333,
        "fps_gpu": 666,
    },
    "dragon": {
        "tets": 51850,
        "domains": 14,
        "factorization_ms": 307.0,
        "solve_ms": 15.0,
        "nnwarp_ms": 15.0,
        "fps_cpu": 16,
        "fps_gpu": 22,
    },
    "armadillo": {
        "tets": 52278,
        "domains": 15,
        "factorization_ms": 403.0,
        "solve_ms": 15.0,
        "nnwarp_ms": 18.0,
        "fps_cpu": 15,
        "fps_gpu": 21,
    },
    "dinosaur": {
        "tets": 54796,
        "domains": 14,
        "factorization_ms": 334.0,
        "solve_ms": 18.0,
        "nnwarp_ms": 15.0,
        "fps_cpu": 18,
        "fps_gpu": 24,
    },
    "bunny": {
        "tets": 24956,
        "domains": 4,
        "factorization_ms": 273.0,
        "solve_ms": 10.0,
        "nnwarp_ms": 7.0,
        "fps_cpu": 33,
        "fps_gpu": 43,
    },
    "maple bonsai": {
        "tets": 255552,
        "domains": 1771,
        "factorization_ms": 1556.0,
        "solve_ms": 83.0,
        "nnwarp_ms": 109.0,
        "fps_cpu": 5,
        "fps_gpu": 10,
    },
}
"""Luo et al. 2020, Table 1 (milliseconds, frames per second)."""

RAYLEIGH = (0.5, 0.01)
"""Rayleigh damping of the timed runs."""

WARMUP_FRAMES = 30
"""Frames stepped before the timed ones: caches, first-use allocations, and the
pre-factorized solve's repacking for the compiled sweeps (after
`nnwarp.solvers.cholesky.COMPILE_AFTER` solves) and its kernel probe (15 solves,
`nnwarp.solvers.supernodal`), so that the timed frames run the kernel kept."""

SPLIT_FRAMES = 30
"""Frames of `bench_model`'s second run, on which the solve and the correction are timed
apart."""


def bench_setup(mesh: TetMesh, anchors: np.ndarray) -> Setup:
    """The timed set-up: gravity, E = 1e4 (the training set-up), nu 0.3, density 1,
    implicit Euler dt = 0.01 s, Rayleigh `RAYLEIGH`."""
    body = Body(mesh, anchors, young=TRAINING_YOUNG)
    return Setup(body, Stepping(INTEGRATOR, DT, RAYLEIGH))


def load_model(name: str, folder: str | Path | None = None) -> tuple[TetMesh, np.ndarray]:
    """(mesh, anchor nodes (k,)) of one of the authors' `MODELS`."""
    if name not in MODELS:
        raise ParameterError(f"unknown model {name!r}; choose from {', '.join(MODELS)}")
    folder = Path(folder) if folder is not None else mesh_path(AUTHORS)
    base, anchors = MODELS[name]
    mesh = read_mesh(folder / base, name=name)
    return mesh, anchors_from_file(folder / anchors, mesh)


def _median_seconds(fn, repeat: int) -> float:  # noqa: ANN001 - a no-argument callable
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def bench_model(
    name: str,
    frames: int = 100,
    factor_repeats: int = 3,
    folder: str | Path | None = None,
    net: object | None = None,
    workers: int | None = 2,
    net_dtype: str = "float32",
) -> dict:
    """Table 1's figures for one model, beside the paper's.

    Parameters
    ----------
    name : a `MODELS` name.
    frames : NNWarp frames timed (after `WARMUP_FRAMES` warm-up frames; the median is
        reported, so caches, first-use allocations and a busy moment do not count).
    factor_repeats : fresh factorizations timed (median).
    folder : the authors' mesh folder, default ``mesh_path(AUTHORS)``.
    net : the network, default the shipped Neo-Hookean net.
    workers : processes of the substructured run of a model with `DOMAIN_FILES` (1 or
        2); None skips it.
    net_dtype : the net's precision, "float32" (default: the fast path, as
        benchmarks/runtime.py times it; poses within ~1e-7 of float64) or "float64".

    Returns
    -------
    dict with "model", "nodes", "tets", "dofs", "backend", "solver" (`Cholesky.solver`),
    "factorization_ms", "solve_ms", "correction_ms", "frame_ms", "fps", "paper" (the
    `PAPER` row) and "ratio" (ours / paper for each of factorization, solve, correction
    and FPS: below 1 is faster for the times, above 1 is faster for FPS); with a
    substructured run also "substructured" ({"domains", "workers", "frame_ms", "fps"})
    and its FPS ratio "ratio"["fps_substructured"].
    """
    if frames < 1:
        raise ParameterError(f"frames must be >= 1, got {frames}")
    mesh, anchors = load_model(name, folder)
    net = net if net is not None else load_shipped_net("neo-hookean")
    setup = bench_setup(mesh, anchors)
    sim = build("nnwarp", setup, BuildOptions(net=net, net_dtype=net_dtype))
    lin = sim.linear
    f = setup.forces()
    factor_s = _median_seconds(lambda: Cholesky(lin.system, lin.backend), factor_repeats)
    rhs = lin.assembler.restrict(f)
    solve_t, corr_t = [], []

    def split(k: int, before: State, new: State, forces: np.ndarray) -> None:
        """Time the step's solve and its correction again, apart (outside the frame)."""
        t0 = time.perf_counter()
        lin.factor.solve(rhs)
        t1 = time.perf_counter()
        sim.warp(new.aux["u_linear"])
        solve_t.append(t1 - t0)
        corr_t.append(time.perf_counter() - t1)

    warm = run_simulation(sim, f, WARMUP_FRAMES)
    # The frames are timed in a run of their own, as a user's run steps them (no pose
    # warped again between two frames); the solve and the correction apart on a second,
    # short run, as `benchmarks/runtime.py` times its parts.
    timed = run_simulation(sim, f, frames, state=warm.state)
    step_t = timed.seconds
    run_simulation(sim, f, min(frames, SPLIT_FRAMES), state=timed.state, after_step=split)
    frame = float(np.median(step_t))
    row = {
        "model": name,
        "nodes": mesh.n_nodes,
        "tets": mesh.n_tets,
        "dofs": lin.assembler.n_free,
        "backend": f"{lin.backend} ({lin.factor.mode})"
        if lin.backend == "cholmod"
        else lin.backend,
        "solver": lin.factor.solver,
        "net_dtype": net_dtype,  # (float32 and float64 timings read alike)
        "factorization_ms": 1e3 * factor_s,
        "solve_ms": 1e3 * float(np.median(solve_t)),
        "correction_ms": 1e3 * float(np.median(corr_t)),
        "frame_ms": 1e3 * frame,
        "fps": 1.0 / frame,
    }
    paper = PAPER[name]
    row["paper"] = dict(paper)
    row["ratio"] = {
        "factorization": row["factorization_ms"] / paper["factorization_ms"],
        "solve": row["solve_ms"] / paper["solve_ms"],
        "correction": row["correction_ms"] / paper["nnwarp_ms"],
        "fps": row["fps"] / paper["fps_cpu"],
    }
    if workers is not None and name in DOMAIN_FILES:
        sub = _bench_substructured(
            mesh, anchors, net, folder, DOMAIN_FILES[name], frames, workers, net_dtype
        )
        row["substructured"] = sub
        row["ratio"]["fps_substructured"] = sub["fps"] / paper["fps_cpu"]
    return row


def _bench_substructured(
    mesh: TetMesh,
    anchors: np.ndarray,
    net: object,
    folder: str | Path | None,
    domain_file: str,
    frames: int,
    workers: int,
    net_dtype: str = "float32",
) -> dict:
    """Median frame of `SubstructuredSimulator` on the authors' domains, same set-up."""
    folder = Path(folder) if folder is not None else mesh_path(AUTHORS)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the authors' files have a few stray tets
        domains = Domains.from_file(mesh, folder / domain_file, anchors)
    setup = bench_setup(mesh, anchors)
    options = BuildOptions(net=net, net_dtype=net_dtype)
    with build_substructured(setup, options, domains, workers) as sim:
        f = setup.forces()
        warm = run_simulation(sim, f, WARMUP_FRAMES)
        times = run_simulation(sim, f, frames, state=warm.state).seconds
    frame = float(np.median(times))
    return {
        "domains": domains.n_domains,
        "workers": workers,
        "frame_ms": 1e3 * frame,
        "fps": 1 / frame,
    }


def markdown_table(rows: list[dict]) -> str:
    """Table 1 as Markdown: each measured figure beside the paper's and the ratio."""

    def cell(ours: float, theirs: float, ratio: float, fmt: str = ".2f") -> str:
        return f"{ours:{fmt}} ({theirs:g}, x{ratio:.2f})"

    lines = [
        "| model | tets | factorization ms | solve ms | correction ms (CPU) | frame ms | FPS CPU"
        " | substructured: domains, processes, frame ms | FPS substructured |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        p, q = r["paper"], r["ratio"]
        sub, sub_fps = "-", "-"
        if "substructured" in r:
            s = r["substructured"]
            sub = f"{s['domains']} ({p['domains']:g}), {s['workers']}, {s['frame_ms']:.2f}"
            sub_fps = f"{s['fps']:.0f} ({p['fps_cpu']:g}, x{q['fps_substructured']:.2f})"
        lines.append(
            f"| {r['model']} | {r['tets']} ({p['tets']}) |"
            f" {cell(r['factorization_ms'], p['factorization_ms'], q['factorization'], '.1f')} |"
            f" {cell(r['solve_ms'], p['solve_ms'], q['solve'])} |"
            f" {cell(r['correction_ms'], p['nnwarp_ms'], q['correction'])} |"
            f" {r['frame_ms']:.2f} |"
            f" {r['fps']:.0f} ({p['fps_cpu']:g}, x{q['fps']:.2f}) | {sub} | {sub_fps} |"
        )
    lines += [
        "",
        "Each cell: ours (paper's Table 1, ratio ours / paper; for FPS the ratio is ours /"
        " paper, above 1 is faster). Paper: i7-5960X 8 cores; paper's beam solve is"
        " '< 1 ms'. The paper's dragon and armadillo FPS are of substructured runs: the"
        " last column is the one to compare.",
    ]
    solvers = [
        f"{r['model']}: {r['backend']}, solve {r['solver']}, net {r.get('net_dtype', 'float32')}"
        for r in rows
        if "solver" in r
    ]
    if solvers:
        lines.append("Solves (`Cholesky.solver`): " + "; ".join(solvers) + ".")
    return "\n".join(lines)

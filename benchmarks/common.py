"""Shared set-up for the benchmarks: the authors' Table 1 models and the paper's figures."""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
AUTHORS = ROOT.parent / "shared" / "meshes" / "nnwarp-authors"

# name: (mesh basename, anchor DOF file)
MODELS = {
    "beam": ("dummybar.1", "dummybar.1.constraint.txt"),
    "dragon": ("dragon.1", "dragon3.1.constraint.txt"),
    "armadillo": ("armadillo.1", "armadillo.1.constraint.txt"),
}

# Luo et al. 2020, Table 1 (Intel i7-5960X, 8 cores; GTX 970).
PAPER = {
    "beam": {
        "tets": 2629,
        "factorization_ms": 6.9,
        "solve_ms": 1.0,
        "nnwarp_ms": 1.5,
        "fps_cpu": 333,
        "fps_gpu": 666,
    },
    "dragon": {
        "tets": 51850,
        "factorization_ms": 307.0,
        "solve_ms": 15.0,
        "nnwarp_ms": 15.0,
        "fps_cpu": 16,
        "fps_gpu": 22,
    },
    "armadillo": {
        "tets": 52278,
        "factorization_ms": 403.0,
        "solve_ms": 15.0,
        "nnwarp_ms": 18.0,
        "fps_cpu": 15,
        "fps_gpu": 21,
    },
}


def load_model(name: str):
    """(mesh, anchor nodes) of one of the authors' models."""
    from nnwarp.mesh.io import anchor_nodes_from_dofs, read_anchor_dofs, read_mesh

    base, anchors = MODELS[name]
    mesh = read_mesh(AUTHORS / base, name=name)
    nodes = anchor_nodes_from_dofs(read_anchor_dofs(AUTHORS / anchors), mesh.n_nodes)
    return mesh, nodes


def timed(fn, repeat: int = 1) -> tuple[float, object]:
    """(median seconds, last result) of `repeat` calls of fn()."""
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out


def machine() -> dict:
    return {
        "platform": platform.platform(),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
    }


def write_json(path: str | None, payload: dict) -> None:
    if path:
        Path(path).write_text(json.dumps(payload, indent=2))
        print(f"wrote {path}")

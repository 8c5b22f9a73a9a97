"""Shared set-up for the benchmarks: the authors' Table 1 models and the paper's figures."""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from nnwarp.evaluate.bench import DOMAIN_FILES, MODELS, PAPER
from nnwarp.mesh.shipped import mesh_path

__all__ = [
    "AUTHORS",
    "DOMAIN_FILES",
    "MODELS",
    "PAPER",
    "load_domains",
    "load_model",
    "machine",
    "memory_bandwidth",
    "timed",
    "write_json",
]

ROOT = Path(__file__).resolve().parents[1]
AUTHORS = mesh_path("nnwarp-authors")
"""The authors' meshes: $NNWARP_MESHES/nnwarp-authors, else the copy shipped in nnwarp."""

# The paper's Table 1 and the authors' model files live in the package (one copy).


def load_model(name: str):
    """(mesh, anchor nodes) of one of the authors' models."""
    from nnwarp.mesh.io import anchor_nodes_from_dofs, read_anchor_dofs, read_mesh

    base, anchors = MODELS[name]
    mesh = read_mesh(AUTHORS / base, name=name)
    nodes = anchor_nodes_from_dofs(read_anchor_dofs(AUTHORS / anchors), mesh.n_nodes)
    return mesh, nodes


def load_domains(name: str, mesh, anchors):
    """The authors' `Domains` of one model (see `DOMAIN_FILES`)."""
    from nnwarp.substructure.domains import Domains

    return Domains.from_file(mesh, AUTHORS / DOMAIN_FILES[name], anchors)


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
        "memory_gb_s": memory_bandwidth(),
    }


def memory_bandwidth(megabytes: int = 80, repeat: int = 7) -> float:
    """GB/s of one core streaming an array far larger than the caches (numpy's sum, best
    of `repeat`): the pre-factorized solves stream their factor, so their times follow
    this figure, which on this shared machine moved from 19 to 10 GB/s within an hour."""
    a = np.ones(megabytes * 2**20 // 8)
    best = min(timed(a.sum)[0] for _ in range(repeat))
    return a.nbytes / best / 1e9


def write_json(path: str | None, payload: dict) -> None:
    if path:
        Path(path).write_text(json.dumps(payload, indent=2))
        print(f"wrote {path}")

"""Shared fixtures: paths to the meshes shipped in the package (`nnwarp.mesh.shipped`;
``$NNWARP_MESHES`` overrides them), and a small random network for simulator tests."""

from __future__ import annotations

import os
import sys
from pathlib import Path

# NNWARP_HIDE_NUMBA=1 runs the tests as if numba (the optional ``fast`` extra) were not
# installed: ``import numba`` then raises ImportError, so `nnwarp.compiled.numba` is None
# and the library takes its numpy paths; the tests of the compiled kernels skip. In this
# process before any nnwarp import; in the processes the tests start (the CLI's, the
# benchmarks', substructuring's workers) through a failing stand-in first on PYTHONPATH.
if os.environ.get("NNWARP_HIDE_NUMBA") == "1":
    sys.modules["numba"] = None  # type: ignore[assignment]
    _hide = str(Path(__file__).parent / "fixtures" / "no_numba")
    os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [_hide, os.environ.get("PYTHONPATH")]))

import pytest

from nnwarp.mesh.shipped import find_mesh, mesh_path, mesh_roots


def random_net(seed: int, zero_output: bool = False):  # noqa: ANN201 - an MLP
    """A 7 -> 16 -> 16 -> 3 tanh net with random weights; with ``zero_output`` its last
    layer is zero, so it outputs exactly 0 (NNWarp then is the force-rotated linear step)."""
    import numpy as np

    from nnwarp.nn.mlp import MLP

    rng = np.random.default_rng(seed)
    sizes = (7, 16, 16, 3)
    W = [rng.normal(scale=0.5, size=(o, i)) for i, o in zip(sizes[:-1], sizes[1:], strict=True)]
    b = [rng.normal(scale=0.1, size=o) for o in sizes[1:]]
    if zero_output:
        W[-1] = np.zeros_like(W[-1])
        b[-1] = np.zeros_like(b[-1])
    return MLP(
        weights=tuple(W),
        biases=tuple(b),
        x_mean=np.zeros(7),
        x_std=np.ones(7),
        y_mean=np.zeros(3),
        y_std=np.full(3, 0.05),
    )


def random_low_rank_mass(n_nodes: int, nodes, seed: int):  # noqa: ANN001, ANN201
    """A random rank-6 `LowRankMass` U C U^T on the DOFs of ``nodes`` of an n-node body
    (substructuring's rigid added mass has this form)."""
    import numpy as np
    import scipy.sparse as sp

    from nnwarp.sim.linear import LowRankMass

    rng = np.random.default_rng(seed)
    dofs = (3 * np.asarray(nodes)[:, None] + np.arange(3)).ravel()
    U = sp.csr_matrix(
        (rng.normal(size=6 * len(dofs)), (np.repeat(dofs, 6), np.tile(np.arange(6), len(dofs)))),
        shape=(3 * n_nodes, 6),
    )
    B = rng.normal(size=(6, 6))
    return LowRankMass(U, B @ B.T)


MESHES = mesh_path("nnwarp-authors").parent
"""The first mesh folder with the authors' meshes: ``$NNWARP_MESHES`` or the shipped copy."""
AUTHORS = mesh_path("nnwarp-authors")
CLASSIC = mesh_path("classic")


def mesh_or_skip(name: str) -> Path:
    """The path of an optional mesh file (`nnwarp.mesh.shipped.find_mesh`), or skip the test
    naming what is missing and where it was looked for."""
    found = find_mesh(name)
    if found is None:
        folders = ", ".join(str(r) for r in mesh_roots())
        pytest.skip(f"optional mesh {name} is not in {folders} (set NNWARP_MESHES)")
    return found


@pytest.fixture(scope="session")
def authors_beam():
    """The authors' 2,629-tet training beam and its anchor nodes."""
    from nnwarp.mesh.io import anchor_nodes_from_dofs, read_anchor_dofs, read_mesh

    mesh = read_mesh(AUTHORS / "dummybar.1")
    anchors = anchor_nodes_from_dofs(
        read_anchor_dofs(AUTHORS / "dummybar.1.constraint.txt"), mesh.n_nodes
    )
    return mesh, anchors


SOFT_E, SOFT_NU = 300.0, 0.3
"""A soft Neo-Hookean beam: gravity bends the 6-unit beam by about its length."""


@pytest.fixture(scope="module")
def soft_beam():
    """(mesh, anchors, Neo-Hookean material, gravity nodal forces (n,3)) of a coarse
    6 x 1 x 1 beam anchored at its +x end, E = 300, nu = 0.3, density 1."""
    from nnwarp.fem.loads import Gravity
    from nnwarp.fem.materials import NeoHookean
    from nnwarp.mesh.anchors import anchors_where
    from nnwarp.mesh.generate import box_beam

    mesh = box_beam(size=(6.0, 1.0, 1.0), resolution=(12, 2, 2))
    anchors = anchors_where(mesh, "x > 2.9")
    material = NeoHookean.from_young_poisson(SOFT_E, SOFT_NU)
    f = Gravity().nodal_forces(mesh.X, mesh.node_volumes)
    return mesh, anchors, material, f

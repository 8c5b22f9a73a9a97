"""Local repair of inverted elements (`nnwarp.sim.repair`)."""

from __future__ import annotations

import numpy as np
import pytest

from nnwarp.errors import ParameterError
from nnwarp.fem.assembly import ElasticBody
from nnwarp.fem.materials import NeoHookean
from nnwarp.mesh.generate import voxel_mesh
from nnwarp.sim.full import solve_static
from nnwarp.sim.repair import RepairOptions, repair_inversions


@pytest.fixture(scope="module")
def bent():
    """A 10 x 2 x 2 bar clamped at x = 0, sagging under gravity: (body, forces, u*) with
    u* full FEM's equilibrium."""
    mesh = voxel_mesh(np.ones((10, 2, 2), dtype=bool), split="mirrored")
    anchors = np.flatnonzero(mesh.X[:, 0] < 1e-9)
    body = ElasticBody(mesh, NeoHookean.from_young_poisson(2e3, 0.3), anchors, 1.0)
    forces = np.zeros((mesh.n_nodes, 3))
    forces[:, 1] = -9.8 * mesh.node_volumes
    u, _ = solve_static(body, forces, options=None, load_steps=4)
    return body, forces, u


def _inverted(body: ElasticBody, u: np.ndarray) -> int:
    return int((np.linalg.det(body.deformation_gradients(u)) < 0.1).sum())


def _interior_node(body: ElasticBody) -> int:
    X = body.mesh.X
    return int(np.argmin(np.linalg.norm(X - [5.0, 1.0, 1.0], axis=1)))


def test_a_pushed_node_is_put_back_on_the_equilibrium(bent) -> None:  # noqa: ANN001
    body, forces, u_star = bent
    u = u_star.copy()
    u[_interior_node(body)] += [0.0, 2.5, 0.0]  # through its neighbours: elements invert
    assert _inverted(body, u) > 0
    fixed, info = repair_inversions(body, u, forces)
    assert info.applied and info.inverted_before > 0 and info.inverted_after == 0
    assert _inverted(body, fixed) == 0
    # everything outside the region was at equilibrium, so the region's minimizer is
    # full FEM's pose
    err = np.linalg.norm(fixed - u_star) / np.linalg.norm(u_star)
    assert err < 1e-5, err
    assert 0 < info.nodes < body.mesh.n_nodes and info.converged


def test_nodes_outside_the_region_and_the_anchors_stay(bent) -> None:  # noqa: ANN001
    body, forces, u_star = bent
    u = u_star.copy()
    node = _interior_node(body)
    u[node] += [0.0, 2.5, 0.0]
    fixed, info = repair_inversions(body, u, forces, RepairOptions(rings=0))
    moved = np.flatnonzero(np.linalg.norm(fixed - u, axis=1) > 0)
    assert node in moved and info.applied
    assert np.all(fixed[body.anchors] == u[body.anchors])
    # rings=0: only the nodes of the inverted elements may move
    J = np.linalg.det(body.deformation_gradients(u))
    allowed = np.unique(body.mesh.tets[J < 0.1])
    assert np.isin(moved, allowed).all()
    assert info.nodes <= allowed.size


def test_a_round_that_leaves_inverted_elements_is_followed_by_another(bent) -> None:  # noqa: ANN001
    body, forces, u_star = bent
    u = u_star.copy()
    u[_interior_node(body)] += [0.0, 3.0, 0.0]
    short = {"rings": 0, "max_iter": 2}  # a solve cut off before it mends every element
    once, one = repair_inversions(body, u, forces, RepairOptions(rounds=1, **short))
    assert one.applied and 0 < one.inverted_after < one.inverted_before == 16
    assert _inverted(body, once) == one.inverted_after
    again, more = repair_inversions(body, u, forces, RepairOptions(rounds=3, **short))
    assert more.rounds == 2 and more.inverted_after == 0 and _inverted(body, again) == 0
    assert more.iterations > one.iterations and more.nodes > one.nodes
    # the second round starts where the first ended: its result is the first's, repaired
    then, _ = repair_inversions(body, once, forces, RepairOptions(rounds=1, **short))
    np.testing.assert_array_equal(again, then)


def test_a_pose_with_no_inverted_element_is_returned_as_it_is(bent) -> None:  # noqa: ANN001
    body, forces, u_star = bent
    fixed, info = repair_inversions(body, u_star, forces)
    np.testing.assert_array_equal(fixed, u_star)
    assert not info.applied and info.inverted_before == 0 and info.nodes == 0


def test_a_heavy_proximal_term_keeps_the_pose_near_its_start(bent) -> None:  # noqa: ANN001
    body, forces, u_star = bent
    u = u_star.copy()
    node = _interior_node(body)
    u[node] += [0.0, 2.5, 0.0]
    light, _ = repair_inversions(body, u, forces)
    heavy, _ = repair_inversions(body, u, forces, proximal=np.full(body.mesh.n_nodes, 1e9))
    assert np.linalg.norm(heavy - u) < 1e-2 * np.linalg.norm(light - u)


def test_bad_inputs_are_named(bent) -> None:  # noqa: ANN001
    body, forces, u_star = bent
    with pytest.raises(ParameterError, match="pose u"):
        repair_inversions(body, u_star[:3], forces)
    with pytest.raises(ParameterError, match="forces"):
        repair_inversions(body, u_star, np.full_like(forces, np.nan))
    with pytest.raises(ParameterError, match="proximal"):
        repair_inversions(body, u_star, forces, proximal=-np.ones(len(u_star)))
    for bad in ({"j_bad": 0.0}, {"rings": -1}, {"max_iter": 0}, {"rtol": 0.0}, {"rounds": 0}):
        with pytest.raises(ParameterError, match="repair"):
            RepairOptions(**bad)

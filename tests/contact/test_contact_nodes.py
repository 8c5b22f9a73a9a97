"""ContactSimulator checks its arguments when it is built: contact nodes must index the
mesh (a negative index is not counted from the end), and one collider may be passed
without a list."""

from __future__ import annotations

import numpy as np
import pytest

from nnwarp.contact.colliders import Plane
from nnwarp.contact.simulator import ContactSimulator, contact_nodes
from nnwarp.errors import ParameterError
from nnwarp.mesh.load import load_mesh
from nnwarp.sim.registry import build
from nnwarp.sim.setup import Body, Setup

FLOOR = Plane([0.0, -1.3, 0.0], [0.0, 1.0, 0.0], friction=0.5)


@pytest.fixture(scope="module")
def setup() -> Setup:
    mesh, anchors = load_mesh("beam", None, (6, 2, 2))
    return Setup(Body(mesh, anchors, young=2e3))


@pytest.mark.parametrize("nodes", [[-1], [0, 10**6], np.array([3, -5])])
def test_nodes_outside_the_mesh_are_refused_at_construction(setup, nodes) -> None:
    n = setup.mesh.n_nodes
    bad = [v for v in np.asarray(nodes).tolist() if not 0 <= v < n][0]
    with pytest.raises(ParameterError, match=rf"^nodes: contact node {bad} .*\[0, {n - 1}\]"):
        ContactSimulator(build("linear", setup), [FLOOR], nodes=nodes)


@pytest.mark.parametrize("nodes", [[0.5], [[0, 1]], [True, False], [10**30], "0"])
def test_nodes_that_are_not_integer_indices_are_refused(setup, nodes) -> None:
    with pytest.raises(ParameterError, match=r"^nodes: the contact nodes must be a 1-D list"):
        ContactSimulator(build("linear", setup), [FLOOR], nodes=nodes)


def test_valid_nodes_are_kept_and_stepped(setup) -> None:
    n = setup.mesh.n_nodes
    sim = ContactSimulator(build("linear", setup), [FLOOR], nodes=[n - 1, 0, n - 1])
    assert sim.response.nodes.tolist() == [0, n - 1]
    state = sim.step(sim.init_state(), setup.forces())
    assert np.isfinite(state.u).all()
    empty = ContactSimulator(build("linear", setup), [FLOOR], nodes=[])
    assert empty.response.nodes.size == 0


def test_a_single_collider_is_taken_as_a_list_of_one(setup) -> None:
    sim = ContactSimulator(build("linear", setup), FLOOR)
    assert sim.colliders == (FLOOR,)
    assert np.array_equal(sim.response.nodes, contact_nodes(sim.sim))
    sim.step(sim.init_state(), setup.forces())


@pytest.mark.parametrize("colliders", [5, "floor", None])
def test_colliders_that_are_not_colliders_are_refused(setup, colliders) -> None:
    with pytest.raises(ParameterError, match=r"^colliders: must be a collider or a list"):
        ContactSimulator(build("linear", setup), colliders)
    with pytest.raises(ParameterError, match=r"collider #1 is not a Collider: int"):
        ContactSimulator(build("linear", setup), [5])

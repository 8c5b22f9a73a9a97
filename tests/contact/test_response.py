"""The projection of penetrating nodes: normal push, Coulomb friction, several colliders."""

from __future__ import annotations

import numpy as np
import pytest

from nnwarp.contact.colliders import Box, Plane, Sphere
from nnwarp.contact.response import ContactResponse
from nnwarp.errors import ParameterError


def _one_node(collider, x1, slide):
    response = ContactResponse([collider], np.array([0]))
    return response.correct(np.array([x1], dtype=float), np.array([slide], dtype=float))


def test_frictionless_node_goes_straight_up_to_the_plane():
    delta, report = _one_node(Plane([0, 0, 0], [0, 1, 0]), [0.3, -0.1, 0.2], [0.5, -0.2, 0.0])
    np.testing.assert_allclose(delta[0], [0.0, 0.1, 0.0])
    assert report.depth == pytest.approx(0.1) and report.nodes.tolist() == [0]


def test_friction_sticks_a_small_slide_and_slows_a_large_one():
    plane = Plane([0, 0, 0], [0, 1, 0], friction=0.5)
    # depth 0.1: the cone allows a tangential correction of 0.05
    stuck, _ = _one_node(plane, [0.0, -0.1, 0.0], [0.04, -0.1, 0.0])
    np.testing.assert_allclose(stuck[0], [-0.04, 0.1, 0.0])
    sliding, _ = _one_node(plane, [0.0, -0.1, 0.0], [0.3, -0.1, 0.4])
    np.testing.assert_allclose(sliding[0], [-0.05 * 0.6, 0.1, -0.05 * 0.8])


def test_nodes_outside_are_left_alone_and_a_corner_ends_outside_both():
    floor = Plane([0, 0, 0], [0, 1, 0])
    wall = Box([1.0, -1.0, -1.0], [2.0, 1.0, 1.0])
    response = ContactResponse([floor, wall, Sphere([5.0, 5.0, 5.0], 1.0)], np.arange(3))
    x1 = np.array([[0.0, 0.5, 0.0], [1.05, -0.02, 0.0], [-3.0, -0.2, 0.0]])
    delta, report = response.correct(x1, np.zeros((3, 3)))
    assert np.all(delta[0] == 0) and report.nodes.tolist() == [1, 2]
    x = x1 + delta
    assert floor.signed_distance(x)[0].min() >= -1e-12
    assert wall.signed_distance(x)[0].min() >= -1e-12
    assert report.depth == pytest.approx(0.2)


def test_only_the_candidate_nodes_are_moved():
    response = ContactResponse([Plane([0, 0, 0], [0, 1, 0])], np.array([1]))
    x1 = np.array([[0.0, -1.0, 0.0], [0.0, -0.5, 0.0]])
    delta, _ = response.correct(x1, np.zeros((2, 3)))
    assert np.all(delta[0] == 0) and delta[1, 1] == pytest.approx(0.5)


def test_bad_input_is_refused():
    with pytest.raises(ParameterError, match="not a Collider"):
        ContactResponse(["floor"], np.arange(2))
    with pytest.raises(ParameterError, match="node indices"):
        ContactResponse([Plane([0, 0, 0], [0, 1, 0])], np.array([0.5]))


def test_a_node_pushed_from_one_collider_into_another_is_pushed_out_again():
    """One pass left a node between two overlapping spheres 0.14 inside the first; the
    sweeps end it outside both."""
    a, b = Sphere([0, 0, 0], 1.0), Sphere([1.5, 0, 0], 1.0)
    x1 = np.array([[0.75, 0.3, 0.0]])
    delta, report = ContactResponse([a, b], np.arange(1)).correct(x1, np.zeros((1, 3)))
    x = x1 + delta
    assert min(a.signed_distance(x)[0][0], b.signed_distance(x)[0][0]) >= -1e-9
    assert report.remaining.size == 0 and report.remaining_depth == 0.0


@pytest.mark.parametrize("flip", [False, True])
def test_a_node_no_push_can_free_is_reported_not_left_silently(flip):
    """A block sunk 2 cm into the floor: its nearest face from a node just inside its
    side is the one in the floor, so the pushes cycle; the node is reported."""
    floor = Plane([0, 0, 0], [0, 1, 0])
    block = Box([1.0, -0.02, -1.0], [2.0, 1.0, 1.0])
    colliders = [block, floor] if flip else [floor, block]
    x1 = np.array([[1.1, 0.005, 0.0], [0.5, -0.1, 0.0]])
    delta, report = ContactResponse(colliders, np.arange(2)).correct(x1, np.zeros((2, 3)))
    assert report.remaining.tolist() == [0]
    assert report.remaining_depth == pytest.approx(0.02)
    np.testing.assert_allclose((x1 + delta)[1], [0.5, 0.0, 0.0])  # the other one is out


def test_held_components_are_left_alone():
    """A roller node (z held) reaches a slanted floor along y alone; one held in y and z
    cannot leave it along x, and is reported."""
    floor = Plane([0, 0, 0], [0, 1, 1])
    held = np.array([[False, False, True], [False, True, True]])
    x1 = np.array([[0.0, -0.1, 0.0], [1.0, -0.1, 0.0]])
    response = ContactResponse([floor], np.arange(2), held)
    delta, report = response.correct(x1, np.zeros((2, 3)))
    assert delta[0, 2] == 0 and np.all(delta[1] == 0)
    np.testing.assert_allclose(delta[0], [0.0, 0.1, 0.0], atol=1e-12)
    assert report.remaining.tolist() == [1]
    assert report.remaining_depth == pytest.approx(0.1 / np.sqrt(2))
    with pytest.raises(ParameterError, match=r"held must be \(2,3\) bool"):
        ContactResponse([floor], np.arange(2), held[:1])

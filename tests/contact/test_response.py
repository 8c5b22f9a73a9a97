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

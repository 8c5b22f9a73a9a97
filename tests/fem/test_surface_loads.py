"""Traction and pressure: forces per rest area on boundary triangles, lumped to corners;
and every load's input checks (`nnwarp.fem.loads`)."""

from __future__ import annotations

import numpy as np
import pytest

from nnwarp.errors import ParameterError
from nnwarp.fem.loads import (
    CircularField,
    DirectionalField,
    Gravity,
    PointForces,
    Pressure,
    Traction,
    load_forces,
)
from nnwarp.mesh.generate import box_beam, quarter_annulus


def test_traction_total_is_traction_times_area() -> None:
    mesh = box_beam((3.0, 2.0, 0.5), (6, 4, 2), center=(1.5, 0.0, 0.0))
    t = (0.3, -2.0, 1.5)
    f = Traction("x > 2.999", t).mesh_forces(mesh)
    np.testing.assert_allclose(f.sum(axis=0), np.array(t) * 2.0 * 0.5, rtol=1e-12)
    loaded = np.flatnonzero(np.abs(f).sum(axis=1) > 0)
    assert np.all(mesh.X[loaded, 0] > 2.999)  # only the face's nodes carry it


def test_pressure_pushes_along_the_inward_normal() -> None:
    mesh = box_beam((1.0, 1.0, 1.0), (2, 2, 2), center=(0.0, 0.0, 0.0))
    f = Pressure("x > 0.499", 4.0).mesh_forces(mesh)
    np.testing.assert_allclose(f.sum(axis=0), [-4.0, 0.0, 0.0], atol=1e-12)
    everywhere = Pressure("x > -9", 4.0).mesh_forces(mesh)  # a closed surface: no net force
    np.testing.assert_allclose(everywhere.sum(axis=0), 0.0, atol=1e-12)


def test_pressure_on_the_inner_wall_of_a_quarter_tube() -> None:
    mesh = quarter_annulus(1.0, 2.0, 0.5, (2, 64, 1))
    f = load_forces(Pressure("r < 1.000001", 3.0), mesh)
    # a quarter of the wall pushed outward: p h a along +x and along +y (chords: ~1e-4)
    np.testing.assert_allclose(f.sum(axis=0), [1.5, 1.5, 0.0], rtol=1e-3, atol=1e-12)


def test_surface_loads_are_named_when_misused() -> None:
    mesh = box_beam((1.0, 1.0, 1.0), (2, 2, 2))
    with pytest.raises(ParameterError, match="selects no boundary triangle"):
        Traction("x > 5", (1.0, 0.0, 0.0)).mesh_forces(mesh)
    with pytest.raises(ParameterError, match="surface load"):
        Pressure("x > 0", 1.0).nodal_forces(mesh.X, mesh.node_volumes)
    with pytest.raises(ParameterError, match="cannot parse"):
        Traction("q > 1", (1.0, 0.0, 0.0)).mesh_forces(mesh)


CUBE = box_beam((2.0, 1.0, 1.0), (2, 1, 1))
"""12 nodes."""

BAD_LOADS = [
    # was taken: forces of 3e299 (the solves then overflowed: "force_scale must be finite")
    (Gravity((0.0, -1e300, 0.0)), r"gravity g must be at most 1e\+30 m/s\^2 in length"),
    (Gravity((0.0, -9.81)), r"gravity g must be a 3-vector, got \(0.0, -9.81\)"),  # (n,2) forces
    (Gravity(-9.81), r"gravity g must be a 3-vector, got -9.81"),  # IndexError
    (Gravity("down"), r"gravity g must be a 3-vector, got 'down'"),  # ValueError of float()
    (Gravity(density=-1.0), r"gravity's density must be a finite number > 0, got -1.0"),  # up
    (Gravity(density=0.0), r"gravity's density must be a finite number > 0, got 0.0"),
    (Gravity(density=1e300), r"gravity's density must be at most 1e\+30 kg/m\^3"),
    (Gravity(density="1"), r"gravity's density must be a number, got '1'"),  # taken as 1
    (DirectionalField((0.0, -1.0)), r"force direction must be a 3-vector, got \(0.0, -1.0\)"),
    (DirectionalField((0, -1, 0), 1e300), r"force magnitude must be at most 1e\+60 N/m\^3"),
    (DirectionalField((0, -1, 0), "big"), r"force magnitude must be a real number, got 'big'"),
    (CircularField((np.nan, 0, 0), (1, 0, 0)), r"circular field center must be a finite 3-vector"),
    (CircularField((0, 0), (1, 0, 0)), r"circular field center must be a 3-vector, got \(0, 0\)"),
    (CircularField((0, 0, 0), (1, 0, 0), -1e300), r"force magnitude must be at most 1e\+60"),
    (PointForces(np.array([1.7]), np.array([0, 1.0, 0])), r"node indices must be integers"),
    (PointForces(CUBE.X[:, 0] > 0.9, np.array([0, 1.0, 0])), r"for a mask use np.flatnonzero"),
    (PointForces(np.array([12]), np.array([0, 1.0, 0])), r"point-force node 12 is out of range"),
    (PointForces(np.array([1, 2]), np.ones((2, 2))), r"point forces must have shape \(2, 3\)"),
    (PointForces(np.array([1]), np.array([0, 1e300, 0])), r"point force on node 1 must be at"),
    (PointForces(np.array([1]), np.array([0, np.nan, 0])), r"point forces must be finite"),
    (Traction("x > 0.9", (0, -1e300, 0)), r"traction must be at most 1e\+30 Pa in length"),
    (Pressure("x > 0.9", 1e300), r"pressure must be at most 1e\+30 Pa"),
    (Pressure("x > 0.9", "high"), r"pressure must be a real number, got 'high'"),
]


@pytest.mark.parametrize(("load", "match"), BAD_LOADS)
def test_a_bad_load_is_named(load, match: str) -> None:
    """Each was taken (a huge, flipped or misread load: wrong forces without a word) or
    failed inside numpy; the scene files checked these, the classes did not."""
    with pytest.raises(ParameterError, match=match):
        load_forces(load, CUBE)


def test_a_huge_gravity_still_has_a_direction() -> None:
    """NNWarp's features take only g's direction (tests/nn/test_features.py)."""
    np.testing.assert_allclose(Gravity((0.0, -1e308, 0.0)).unit_direction, [0.0, -1.0, 0.0])
    f = load_forces(Gravity((0.0, -1e30, 0.0), density=1e30), CUBE)  # the bounds are taken
    assert np.isfinite(f).all()


def test_a_circular_field_on_a_tiny_body_still_pushes_it():
    """The on-axis floor is relative to the body's radii: an absolute 1e-12 gave a body
    1e-13 across no force at all; scaled, the field is the same up to the volumes."""
    from nnwarp.mesh.generate import box_beam

    big = box_beam(size=(3.0, 1.0, 1.0), resolution=(3, 1, 1))
    field = CircularField((0.0, 0.0, 0.0), (1.0, 0.0, 0.0))
    f = field.nodal_forces(big.X, big.node_volumes) / big.node_volumes[:, None]
    tiny = 1e-13 * big.X
    g = field.nodal_forces(tiny, big.node_volumes) / big.node_volumes[:, None]
    np.testing.assert_allclose(g, f, atol=1e-12)
    assert np.abs(np.linalg.norm(f, axis=1) - 1.0).max() < 1e-12  # no node on the axis

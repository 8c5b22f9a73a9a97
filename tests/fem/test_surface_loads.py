"""Traction and pressure: forces per rest area on boundary triangles, lumped to corners."""

from __future__ import annotations

import numpy as np
import pytest

from nnwarp.errors import ParameterError
from nnwarp.fem.loads import Pressure, Traction, load_forces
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

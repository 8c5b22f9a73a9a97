"""The buckling detector: a clamped column under axial compression buckles past Euler's
load, not below it, and not in tension; full FEM leaves the linear branch exactly when
the detector says so."""

from __future__ import annotations

import numpy as np
import pytest

from nnwarp.evaluate.metrics import relative_l2
from nnwarp.fem.assembly import ElasticBody
from nnwarp.fem.materials import material_by_name
from nnwarp.mesh.anchors import anchors_where
from nnwarp.mesh.generate import box_beam
from nnwarp.sim.full import solve_static
from nnwarp.sim.linear import LinearSimulator
from nnwarp.sim.stability import linear_stability

E = 1e4
LENGTH = 6.0


@pytest.fixture(scope="module")
def column():
    mesh = box_beam((LENGTH, 1.0, 1.0), (18, 3, 3))
    anchors = anchors_where(mesh, f"x > {LENGTH / 2 - 1e-6}")
    return ElasticBody(mesh, material_by_name("neo-hookean", E, 0.3), anchors, 1.0)


def axial(body: ElasticBody, q: float) -> np.ndarray:
    """A uniform body force q per unit volume along +x: toward the clamp, compression."""
    f = np.zeros((body.mesh.n_nodes, 3))
    f[:, 0] = q * body.mesh.node_volumes
    return f


def euler(q: float) -> float:
    """Euler's critical factor of a clamped-free column under its own axial load q:
    (q L)_cr = 7.837 E I / L^2, I = 1/12 (unit square section)."""
    return 7.837 * E / 12.0 / LENGTH**2 / (q * LENGTH)


def test_column_buckles_past_eulers_load_and_not_below(column):
    q = 100.0
    s = linear_stability(column, axial(column, q))
    # coarse linear tets are stiffer in bending than the beam theory
    assert euler(q) < s.load_factor < 1.4 * euler(q)
    assert s.buckles and "buckles" in s.reason
    # the mode is a sideways bow: its largest component is transverse, at the free end
    tip = np.argmax(np.linalg.norm(s.mode, axis=1))
    assert column.mesh.X[tip, 0] < -LENGTH / 2 + 1e-6
    assert np.abs(s.mode[:, 0]).max() < 0.3 * np.abs(s.mode[:, 1:]).max()
    safe = linear_stability(column, axial(column, 0.5 * q * s.load_factor))
    assert safe.load_factor == pytest.approx(2.0, rel=1e-3)  # the factor scales with 1 / load
    assert not safe.buckles and safe.reason == ""
    # tension does not buckle before far beyond the load
    assert linear_stability(column, axial(column, -q)).load_factor > 3.0


def test_full_fem_leaves_the_linear_branch_where_the_detector_says(column):
    q_cr = 100.0 * linear_stability(column, axial(column, 100.0)).load_factor
    linear = LinearSimulator(column.mesh, column.anchors, E, 0.3)
    tip = column.mesh.X[:, 0] < -LENGTH / 2 + 1e-6
    off, bow = {}, {}
    for factor in (0.8, 1.5):
        f = axial(column, factor * q_cr)
        u, _ = solve_static(column, f)
        off[factor] = relative_l2(linear.static_solve(f), u)
        c = u[tip].mean(axis=0)  # the free end's centre: sideways against shortened
        bow[factor] = float(np.linalg.norm(c[1:]) / abs(c[0]))
    assert off[0.8] < 0.03 and bow[0.8] < 0.01  # below: straight, linear ~ full FEM
    assert off[1.5] > 0.5 and bow[1.5] > 0.5  # beyond: bowed sideways, linear far off

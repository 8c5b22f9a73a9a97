"""NNWarp's static fixed point a = K^-1 R(a)^T f: the safeguard keeps it on the branch
connected to rest, and leaves the iteration unchanged where it rejects no move."""

from __future__ import annotations

import numpy as np

from nnwarp.evaluate.compare import CompareConfig, build_simulator
from nnwarp.evaluate.generalization import _shape, load_field, young_for_level


def _rotated(kind: str, load: str, level: float):
    """The force-rotated linear simulator (zero net) of a small beam shape, the load at
    the suite's level, and its linear pose."""
    model = _shape(kind, (12, 2, 2))
    mesh, anchors = model.mesh, model.anchors
    field = load_field(load, mesh)
    f = field.nodal_forces(mesh.X, mesh.node_volumes)
    E = young_for_level(mesh, anchors, f, level)
    config = CompareConfig(material="neo-hookean", young=E, poisson=0.3, net_dtype="float64")
    sim = build_simulator("rotated", mesh, anchors, config, None)
    sim.set_field(field)
    return sim, f, sim.linear.static_solve(f)


def _plain(sim, f, iterations=300, tol=1e-9):
    """The iteration without the safeguard (as before it)."""
    a = np.zeros_like(f)
    omega, previous = 1.0, np.inf
    for _ in range(iterations):
        step = sim.linear.static_solve(sim._rotate_forces(a, f)) - a
        change = np.linalg.norm(step) / max(np.linalg.norm(a + step), 1e-300)
        if change > 0.9 * previous and omega > 1.0 / 32:
            omega *= 0.5
        previous = change
        a = a + omega * step
        if change <= tol:
            break
    return a


def test_a_pulled_twisted_beam_stays_on_the_branch_of_rest():
    sim, f, lin = _rotated("twisted", "-x", 0.25)
    runaway = _plain(sim, f)
    # without the safeguard the iteration is thrown onto a spurious fixed point
    assert np.linalg.norm(runaway) > 10 * np.linalg.norm(lin)
    _, a, info = sim.quasi_static(f)
    assert info["rejected"] >= 1
    assert info["converged"]
    assert abs(np.linalg.norm(a) / np.linalg.norm(lin) - 1.0) < 0.02
    assert np.linalg.norm(a - lin) < 0.1 * np.linalg.norm(lin)


def test_the_safeguard_leaves_a_contracting_iteration_unchanged():
    sim, f, _ = _rotated("T", "gravity", 0.25)
    _, a, info = sim.quasi_static(f)
    assert info["rejected"] == 0 and info["converged"]
    np.testing.assert_array_equal(a, _plain(sim, f))

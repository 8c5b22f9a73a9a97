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


def test_a_simulator_built_for_static_solves_factorizes_its_step_only_when_it_steps():
    """`BuildOptions(static=True)`: the static pose (and its refinement) without the step
    matrix's factor; a step then makes it and moves as a simulator built to step does."""
    from nnwarp.mesh.generate import box_beam
    from nnwarp.sim.registry import build
    from nnwarp.sim.setup import Body, Setup
    from nnwarp.sim.simulator import BuildOptions

    mesh = box_beam((3.0, 1.0, 1.0), (9, 3, 3))
    end = np.flatnonzero(mesh.X[:, 0] > mesh.X[:, 0].max() - 1e-9)
    setup = Setup(Body(mesh, end, "neo-hookean", 2e3, 0.3))
    f = setup.forces()
    for method in ("nnwarp", "rotated", "linear"):
        static = build(method, setup, BuildOptions(net_dtype="float64", static=True))
        stepping = build(method, setup, BuildOptions(net_dtype="float64"))
        linear = getattr(static, "linear", static)
        u, _ = static.equilibrium(f)
        assert linear._factor is None, method
        np.testing.assert_array_equal(u, stepping.equilibrium(f)[0])
        if method == "nnwarp":
            static.refine_static({"warp": u}, f, 2)
            assert linear._factor is None
        a, b = static.init_state(), stepping.init_state()
        for _ in range(3):
            a, b = static.step(a, f), stepping.step(b, f)
        assert linear._factor is not None
        np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-12 * np.abs(b.u).max())


def test_converged_means_the_last_step_is_within_the_tolerance():
    """``converged`` held at 1e3 tol: three iterations at tol 1e-3 read converged with a
    last relative step of 0.31. It holds at max(tol, FIXED_POINT_FLOOR) now (the floor:
    a float32 warp's noise, which the default tol of 1e-9 never reaches)."""
    from nnwarp.sim.nnwarp import FIXED_POINT_FLOOR

    sim, f, _ = _rotated("T", "gravity", 0.25)
    _, cut = sim.rotated_fixed_point(f, iterations=3, tol=1e-3)
    assert cut["residual"] > 1e-3 and not cut["converged"]
    _, done = sim.rotated_fixed_point(f)
    assert done["residual"] <= FIXED_POINT_FLOOR and done["converged"]

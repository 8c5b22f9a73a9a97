"""Prescribed displacements (moving constraints): exact fields of a pulled bar, the
nonlinear homogeneous stretch, dynamics that reach the static pose, energy conservation
once the motion holds, and the methods that refuse them."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq

from nnwarp.errors import ParameterError
from nnwarp.fem.materials import material_by_name
from nnwarp.mesh.anchors import anchors_where, component_dofs, constraint_nodes
from nnwarp.mesh.generate import box_beam
from nnwarp.sim.integrators import Newmark
from nnwarp.sim.linear import LinearSimulator
from nnwarp.sim.prescribed import Motion, Prescribed, PrescribedDisplacements
from nnwarp.sim.registry import build
from nnwarp.sim.setup import Body, Setup, Stepping
from nnwarp.sim.simulator import BuildOptions

E, NU, L = 1e4, 0.3, 3.0


def pulled_bar(stretch: float, material: str = "linear", ramp: float = 0.0) -> Setup:
    """A 3 x 1 x 1 bar on three symmetry planes whose x = 3 face is moved by
    ``stretch * L`` along x; no load."""
    mesh = box_beam((L, 1.0, 1.0), (6, 2, 2), center=(L / 2, 0.5, 0.5))
    dofs = np.concatenate(
        [
            component_dofs(constraint_nodes(mesh, "x < 1e-9"), "x"),
            component_dofs(constraint_nodes(mesh, "y < 1e-9"), "y"),
            component_dofs(constraint_nodes(mesh, "z < 1e-9"), "z"),
        ]
    )
    end = constraint_nodes(mesh, f"x > {L - 1e-9}")
    pull = Prescribed(end, Motion(translation=(stretch * L, 0.0, 0.0), ramp=ramp), "x")
    body = Body(
        mesh, np.zeros(0, dtype=np.int64), material, E, NU, fixed_dofs=dofs, prescribed=(pull,)
    )
    return Setup(body, Stepping(dt=0.01, rayleigh=(4.0, 0.01)), loads=())


def test_motion_ramps_from_rest_and_rotates_rigidly() -> None:
    m = Motion((1.0, 0.0, 0.0), axis=(0, 0, 2), angle=np.pi / 2, center=(1, 0, 0), ramp=2.0)
    assert (m.fraction(0.0), m.fraction(1.0), m.fraction(5.0)) == (0.0, 0.5, 1.0)
    assert Motion(ramp=0.0).fraction(1e-9) == 1.0
    X = np.array([[2.0, 0.0, 0.0], [1.0, 1.0, 3.0]])
    x = X + m.displacement(X)
    np.testing.assert_allclose(x, [[2.0, 1.0, 0.0], [1.0, 0.0, 3.0]], atol=1e-12)
    np.testing.assert_allclose(m.displacement(X, 0.0), 0.0)
    half = X + m.displacement(X, 1.0)  # a quarter turn halved, and half the shift
    assert np.linalg.norm(half[0] - half[1]) == pytest.approx(np.linalg.norm(X[0] - X[1]))


def test_bad_motions_are_named() -> None:
    with pytest.raises(ParameterError, match="axis"):
        Motion(angle=1.0)
    with pytest.raises(ParameterError, match="ramp"):
        Motion(ramp=-1.0)
    X = np.zeros((4, 3))
    twice = [Prescribed(np.array([1]), Motion()), Prescribed(np.array([1]), Motion(), "y")]
    with pytest.raises(ParameterError, match="DOF 4 .*prescribed by two"):
        PrescribedDisplacements(X, twice)
    with pytest.raises(ParameterError, match="node 7"):
        PrescribedDisplacements(X, [Prescribed(np.array([7]), Motion())])


def test_linear_static_pull_is_the_exact_uniaxial_field() -> None:
    eps = 0.01
    setup = pulled_bar(eps)
    assert setup.body.moving is not None and len(setup.body.moving) == 9
    u = build("linear", setup).equilibrium(np.zeros((setup.mesh.n_nodes, 3)))[0]
    X = setup.mesh.X
    exact = np.stack([eps * X[:, 0], -NU * eps * X[:, 1], -NU * eps * X[:, 2]], axis=1)
    np.testing.assert_allclose(u, exact, rtol=0, atol=1e-12)


def test_full_fem_static_pull_is_the_homogeneous_nonlinear_stretch() -> None:
    stretch = 0.4  # lambda = 1.4, far from linear
    setup = pulled_bar(stretch, "neo-hookean")
    u = build("full", setup).equilibrium(np.zeros((setup.mesh.n_nodes, 3)))[0]
    material = material_by_name("neo-hookean", E, NU)
    lam = 1.0 + stretch

    def lateral_stress(mu: float) -> float:
        return float(material.pk1(np.diag([lam, mu, mu])[None])[0, 1, 1])

    mu = brentq(lateral_stress, 0.5, 1.0)
    X = setup.mesh.X
    exact = X * np.array([lam - 1.0, mu - 1.0, mu - 1.0])
    np.testing.assert_allclose(u, exact, rtol=0, atol=1e-9)
    assert mu < 1.0 - NU * stretch + 0.05  # the nonlinear contraction, not the linear one


@pytest.mark.parametrize("method", ["linear", "full"])
def test_ramped_pull_settles_on_the_static_pose(method: str) -> None:
    eps = 1e-3
    setup = pulled_bar(eps, "neo-hookean", ramp=0.2)
    sim = build(method, setup)
    forces = np.zeros((setup.mesh.n_nodes, 3))
    state = sim.init_state()
    moving = setup.body.moving
    for _ in range(150):
        state = sim.step(state, forces)
        np.testing.assert_allclose(
            state.u.reshape(-1)[moving.dofs], moving.values(state.time), rtol=0, atol=1e-15
        )
    static = sim.equilibrium(forces)[0]
    assert np.linalg.norm(state.u - static) <= 1e-3 * np.linalg.norm(static)


def test_full_and_linear_dynamics_agree_at_a_small_pull() -> None:
    eps = 1e-5
    runs = []
    for method in ("linear", "full"):
        setup = pulled_bar(eps, "neo-hookean", ramp=0.05)
        sim = build(method, setup)
        state = sim.init_state()
        for _ in range(20):
            state = sim.step(state, np.zeros((setup.mesh.n_nodes, 3)))
        runs.append(state.u)
    assert np.linalg.norm(runs[1] - runs[0]) <= 1e-3 * np.linalg.norm(runs[0])


def test_undamped_energy_is_conserved_once_the_motion_holds() -> None:
    """Newmark conserves 1/2 v^T M v + 1/2 u^T K u (all DOFs, the prescribed ones
    included) once the boundary holds still: the coupling terms are consistent."""
    setup = pulled_bar(0.01, ramp=0.05)
    body = setup.body
    sim = LinearSimulator(
        setup.mesh,
        body.anchors,
        E,
        NU,
        integrator=Newmark(0.01),
        rayleigh=(0.0, 0.0),
        fixed_dofs=body.fixed_dofs,
        prescribed=body.moving,
    )
    loose = LinearSimulator(setup.mesh, np.zeros(0, dtype=np.int64), E, NU, factorize=False)
    K, M = loose.K, loose.M

    def energy(state) -> float:  # noqa: ANN001
        u, v = state.u.reshape(-1), state.v.reshape(-1)
        free = sim.assembler.free_dofs
        return 0.5 * float(u @ (K @ u)) + 0.5 * float(v[free] @ (M[free][:, free] @ v[free]))

    state = sim.init_state()
    forces = np.zeros((setup.mesh.n_nodes, 3))
    for _ in range(6):  # past the ramp
        state = sim.step(state, forces)
    e0 = energy(state)
    assert e0 > 0
    kinetic = []
    for _ in range(1000):
        state = sim.step(state, forces)
        kinetic.append(sim.kinetic_energy(state))
    assert abs(energy(state) - e0) <= 1e-9 * e0
    assert max(kinetic) > 0.1 * e0  # the bar rings: the boundary's motion reached it


def test_nnwarp_holds_a_twisted_end_exactly() -> None:
    mesh = box_beam((6.0, 1.0, 1.0), (12, 2, 2))
    anchors = anchors_where(mesh, "x > 2.999")
    end = constraint_nodes(mesh, "x < -2.999")
    twist = Motion(axis=(1, 0, 0), angle=np.radians(30.0), center=(-3, 0, 0), ramp=0.1)
    body = Body(mesh, anchors, young=5e3, prescribed=(Prescribed(end, twist),))
    setup = Setup(body, Stepping(dt=0.01))
    forces = setup.forces()
    for method in ("nnwarp", "modal"):
        sim = build(method, setup)
        state = sim.init_state()
        for _ in range(15):
            state = sim.step(state, forces)
        expected = twist.displacement(mesh.X[end], state.time)
        np.testing.assert_allclose(state.u[end], expected, rtol=0, atol=1e-12)
        np.testing.assert_allclose(state.u[anchors], 0.0)
        assert np.all(np.isfinite(state.u))
    u = build("nnwarp", setup).equilibrium(forces)[0]
    np.testing.assert_allclose(u[end], twist.displacement(mesh.X[end]), atol=1e-12)


def test_methods_that_cannot_move_constraints_refuse() -> None:
    setup = pulled_bar(0.01)
    for method in ("corotational", "rotation-strain"):
        with pytest.raises(ParameterError, match="does not hold prescribed"):
            build(method, setup)
    mesh = box_beam((6.0, 1.0, 1.0), (6, 2, 2))
    end = constraint_nodes(mesh, "x < -2.999")
    body = Body(
        mesh, anchors_where(mesh, "x > 2.999"), prescribed=(Prescribed(end, Motion((0, 0.1, 0))),)
    )
    with pytest.raises(ParameterError, match="refine does not support prescribed"):
        build("nnwarp", Setup(body), BuildOptions(refine=2))
    from nnwarp.substructure.domains import Domains
    from nnwarp.substructure.simulate import build_substructured

    labels = (mesh.X[mesh.tets].mean(axis=1)[:, 0] > 0).astype(int)
    domains = Domains.from_labels(mesh, labels, body.anchors)
    with pytest.raises(ParameterError, match="substructured NNWarp does not hold prescribed"):
        build_substructured(Setup(body), BuildOptions(), domains)


def test_the_physics_check_weighs_a_moving_support_by_its_reaction() -> None:
    """Full FEM's pulled bar is in equilibrium (relative residual ~0); the linear pose of
    the same large pull is off by a fraction of the support's reaction, not by an
    unbounded multiple of a zero external load."""
    from nnwarp.sim.residual import setup_check

    setup = pulled_bar(0.3, "neo-hookean")
    check = setup_check(setup)
    forces = np.zeros((setup.mesh.n_nodes, 3))
    exact = check.static(build("full", setup).equilibrium(forces)[0], forces)
    assert exact.relative < 1e-8 and exact.scale > 0
    rough = check.static(build("linear", setup).equilibrium(forces)[0], forces)
    assert 1e-3 < rough.relative < 1.0


def test_a_motions_rates_are_its_derivatives_and_newmark_reports_them() -> None:
    """`Motion.rates` is the time derivative of `Motion.displacement` (central
    differences) during the ramp and zero once it holds; under Newmark the prescribed
    DOFs' v and acc are those rates: Newmark's update of the prescribed path kept the
    ramp's end as a mode that never decays (a held twisted end read |v| 1.57,
    alternating, and |acc| growing to 1.5e5 after 10 s)."""
    X = np.random.default_rng(0).normal(size=(5, 3))
    motion = Motion((0.3, -0.1, 0.2), axis=(1, 2, 0.5), angle=1.2, center=(0.1, 0, 0), ramp=0.4)
    for t in (0.05, 0.2, 0.37):
        h = 1e-5
        v, a = motion.rates(X, t)
        up, mid, down = (motion.displacement(X, t + d) for d in (h, 0.0, -h))
        np.testing.assert_allclose(v, (up - down) / (2 * h), rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(a, (up - 2 * mid + down) / h**2, rtol=1e-4, atol=1e-5)
    assert all(np.all(r == 0) for t in (0.0, 0.4, 1.0) for r in motion.rates(X, t))
    mesh = box_beam(size=(3.0, 0.5, 0.5), resolution=(6, 1, 1))
    end = constraint_nodes(mesh, "x > 1.49")
    twist = Motion(axis=(1, 0, 0), angle=np.pi / 2, center=(1.5, 0, 0), ramp=0.1)
    body = Body(mesh, anchors_where(mesh, "x < -1.49"), prescribed=(Prescribed(end, twist),))
    sim = build("linear", Setup(body, Stepping("newmark", 0.02)))
    dofs = sim.prescribed.dofs
    state = sim.init_state()
    for k in range(40):
        state = sim.step(state, np.zeros((mesh.n_nodes, 3)))
        v, a = sim.prescribed.rates(state.time)
        np.testing.assert_allclose(state.v.reshape(-1)[dofs], v, atol=1e-12)
        np.testing.assert_allclose(state.acc.reshape(-1)[dofs], a, atol=1e-12)
        if k == 2:  # moving, mid-ramp
            assert np.abs(v).max() > 1.0
    assert np.abs(state.v.reshape(-1)[dofs]).max() == 0.0  # held

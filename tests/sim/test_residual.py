"""The physics check: zero at full FEM's own solutions, large for linear elasticity under
a large deformation, the step form equal to the integrator's equation, inversions
counted."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import random_net
from nnwarp.errors import ParameterError
from nnwarp.fem.assembly import ElasticBody
from nnwarp.sim.full import FullSimulator, solve_static
from nnwarp.sim.integrators import ImplicitEuler, Newmark
from nnwarp.sim.linear import LinearSimulator
from nnwarp.sim.nnwarp import NNWarpSimulator
from nnwarp.sim.residual import INVERSION_J, PhysicsCheck, physics_check
from nnwarp.sim.state import State

E, NU = 300.0, 0.3


@pytest.fixture(scope="module")
def beam(soft_beam):
    return soft_beam


def test_full_fems_static_solution_has_zero_residual_and_linears_a_large_one(beam):
    mesh, anchors, material, f = beam
    body = ElasticBody(mesh, material, anchors)
    u_full, _ = solve_static(body, f, load_steps=4)
    check = PhysicsCheck.for_body(body)
    at_full = check.static(u_full, f)
    assert at_full.relative < 1e-6
    assert at_full.inverted == 0 and at_full.min_j > INVERSION_J
    u_lin = LinearSimulator(mesh, anchors, E, NU).static_solve(f)
    at_linear = check.static(u_lin, f)
    # bent by ~ its thickness: the linear pose is far from equilibrium
    assert np.abs(u_lin).max() > 1.0
    assert at_linear.relative > 1.0
    assert at_linear.nodal.shape == (mesh.n_nodes,)
    assert np.all(at_linear.nodal[anchors] == 0.0)


@pytest.mark.parametrize("damping", ["rest", "tangent"])
@pytest.mark.parametrize("integrator", [ImplicitEuler(0.02), Newmark(0.02)])
def test_full_fems_steps_have_zero_residual(beam, integrator, damping):
    mesh, anchors, material, f = beam
    rayleigh = (0.5, 0.01)
    sim = FullSimulator(
        mesh, anchors, material, integrator=integrator, rayleigh=rayleigh, damping=damping
    )
    check = physics_check(sim, material)
    other = "rest" if damping == "tangent" else "tangent"
    wrong = PhysicsCheck(check.dynamics, other)  # the other damping model
    state = sim.init_state()
    for k in range(4):
        new = sim.step(state, f)
        r = check.step(state, new.u, f)
        assert r.relative < 1e-6
        if k > 0:  # (at rest the two damping models agree)
            assert wrong.step(state, new.u, f).relative > 1e3 * max(r.relative, 1e-10)
        state = new
    # the same pose judged as a static one is far off: inertia is part of the check
    assert check.static(state.u, f).relative > 1e-2


def test_step_residual_is_the_implicit_euler_equation(beam):
    """r = f - M (u1 - u0 - h v0) / h^2 - C (u1 - u0) / h - f_int(u1), assembled here."""
    mesh, anchors, material, f = beam
    h, (alpha, beta) = 0.05, (0.3, 0.02)
    body = ElasticBody(mesh, material, anchors)
    check = PhysicsCheck.for_body(body, ImplicitEuler(h), (alpha, beta))
    rng = np.random.default_rng(0)
    free = np.ones(mesh.n_nodes, bool)
    free[anchors] = False
    u0, v0, u1 = (
        np.where(free[:, None], rng.normal(scale=0.05, size=(mesh.n_nodes, 3)), 0.0)
        for _ in range(3)
    )
    asm = body.assembler
    M = body.mass_matrix(lumped=True)
    C = alpha * M + beta * body.stiffness()
    x0, xv, x1 = asm.restrict(u0), asm.restrict(v0), asm.restrict(u1)
    r = (
        asm.restrict(f)
        - M @ (x1 - x0 - h * xv) / h**2
        - C @ (x1 - x0) / h
        - asm.restrict(body.internal_forces(u1))
    )
    got = check.step(State(u0, v0, np.zeros_like(u0)), u1, f)
    assert got.norm == pytest.approx(np.linalg.norm(r), rel=1e-10)
    assert got.relative == pytest.approx(np.linalg.norm(r) / np.linalg.norm(asm.restrict(f)))
    # nodes left out (a contact's, whose forces the check does not model) count zero
    held = np.flatnonzero(free)[:5]
    kept = ~np.isin(asm.free_dofs // 3, held)
    part = check.step(State(u0, v0, np.zeros_like(u0)), u1, f, held)
    assert part.norm == pytest.approx(np.linalg.norm(r[kept]), rel=1e-10)
    assert np.all(part.nodal[held] == 0.0) and part.scale == got.scale


def test_inverted_elements_are_counted(beam):
    mesh, anchors, material, f = beam
    body = ElasticBody(mesh, material, anchors)
    check = PhysicsCheck.for_body(body)
    u = np.zeros((mesh.n_nodes, 3))
    far = mesh.X[:, 0] < -2.9  # squash the free end's face through its neighbours
    u[far, 0] = 1.5
    r = check.static(u, f)
    J = np.linalg.det(body.deformation_gradients(u))  # counted here directly
    assert r.inverted == np.count_nonzero(J < INVERSION_J) > 0
    assert r.min_j == pytest.approx(J.min(), rel=1e-12) and r.min_j < 0.0
    # squashed to 6 % of its volume, not through: nearly inverted counts too
    u[far, 0] = 0.47
    r = check.static(u, f)
    J = np.linalg.det(body.deformation_gradients(u))
    assert 0.0 < J.min() < INVERSION_J == 0.1
    assert r.inverted == np.count_nonzero(J < INVERSION_J) > 0
    assert r.min_j == pytest.approx(J.min(), rel=1e-12)
    assert check.static(np.zeros_like(u), f).inverted == 0


def test_nnwarp_reports_its_residual_against_its_material(beam):
    """NNWarp's residual of a step (from a moving state) is implicit Euler's equation
    under the nonlinear material it stands in for, assembled here: f - M (u1 - u0 -
    h v0) / h^2 - C (u1 - u0) / h - f_int(u1), C = alpha M + beta K0. The warped step is
    not the nonlinear solution, so it is well above Newton's tolerance."""
    mesh, anchors, material, f = beam
    h, (alpha, beta) = 0.02, (0.3, 0.02)
    sim = NNWarpSimulator(
        mesh,
        anchors,
        random_net(0),
        young=E,
        poisson=NU,
        material=material,
        integrator=ImplicitEuler(h),
        rayleigh=(alpha, beta),
    )
    state = sim.init_state()
    for _ in range(3):
        state = sim.step(state, f)
    new = sim.step(state, f)
    r = sim.residual(state, new, f)
    body = ElasticBody(mesh, material, anchors)
    asm = body.assembler
    M = body.mass_matrix(lumped=True)
    C = alpha * M + beta * body.stiffness()
    x0, xv, x1 = asm.restrict(state.u), asm.restrict(state.v), asm.restrict(new.u)
    want = (
        asm.restrict(f)
        - M @ (x1 - x0 - h * xv) / h**2
        - C @ (x1 - x0) / h
        - asm.restrict(body.internal_forces(new.u))
    )
    assert np.abs(xv).max() > 0.1  # a moving start: inertia is in the check
    assert r.norm == pytest.approx(np.linalg.norm(want), rel=1e-9)
    assert r.relative == pytest.approx(np.linalg.norm(want) / np.linalg.norm(asm.restrict(f)))
    assert r.relative > 1e-3
    assert set(r.as_dict()) == {
        "relative_residual",
        "residual_norm",
        "inverted",
        "min_j",
        "residual_floor",
        "residual_resolved",
    }


def test_bad_input_is_refused(beam):
    mesh, anchors, material, f = beam
    check = PhysicsCheck.for_body(ElasticBody(mesh, material, anchors))
    with pytest.raises(ParameterError, match="shape"):
        check.static(np.zeros((3, 3)), f)
    with pytest.raises(ParameterError, match="Dynamics"):
        physics_check(object(), material)


def test_compiled_and_numpy_checks_agree(beam):
    from nnwarp.fem import fused

    if not fused.available():
        pytest.skip("numba is not installed (the fast extra)")
    mesh, anchors, material, f = beam
    check = PhysicsCheck.for_body(ElasticBody(mesh, material, anchors), ImplicitEuler(0.02))
    u = np.random.default_rng(5).normal(scale=0.3, size=mesh.X.shape)
    u[anchors] = 0.0
    before = State.at_rest(mesh.n_nodes)
    results = []
    for compiled in (True, False):
        check.fused = compiled
        results.append((check.static(u, f), check.step(before, u, f)))
    for a, b in zip(*results, strict=True):
        assert a.relative == pytest.approx(b.relative, rel=1e-10)
        assert a.inverted == b.inverted and a.min_j == pytest.approx(b.min_j, rel=1e-12)
        np.testing.assert_allclose(a.nodal, b.nodal, rtol=1e-9, atol=1e-12 * b.nodal.max())
    assert results[0][0].inverted > 0  # the random pose inverts some tets

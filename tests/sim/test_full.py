"""Full nonlinear FEM (the ground truth): Newton's convergence on a real problem, the
static and dynamic simulators against the linear ones, energy behaviour of the
integrators, failure reporting and the once-only Cholesky symbolic analysis.

The finite-difference checks of energies, stresses, tangents (tests/fem/test_materials.py)
and of the assembled forces and stiffness (tests/fem/test_assembly.py) are not repeated.
"""

from __future__ import annotations

import numpy as np
import pytest

import nnwarp.solvers.newton as newton_module
from nnwarp.errors import ConvergenceError, ParameterError
from nnwarp.fem.assembly import ElasticBody
from nnwarp.fem.loads import Gravity
from nnwarp.fem.materials import LinearElastic, NeoHookean, StVK
from nnwarp.mesh.generate import box_beam
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.sim.full import FullSimulator, solve_static
from nnwarp.sim.integrators import ImplicitEuler, Newmark
from nnwarp.sim.linear import LinearSimulator
from nnwarp.sim.residual import physics_check
from nnwarp.sim.state import State
from nnwarp.solvers.cholesky import Cholesky
from nnwarp.solvers.newton import LAGGED, NewtonOptions

YOUNG, POISSON = 1.0e4, 0.3


def clamped(mesh: TetMesh) -> np.ndarray:
    """(k,) nodes of the min-x face."""
    return np.flatnonzero(mesh.X[:, 0] <= mesh.X[:, 0].min() + 1e-9)


def gravity(body: ElasticBody, density: float) -> np.ndarray:
    """(n,3) nodal gravity forces (-y, 9.81 m/s^2) of a material of this density."""
    return Gravity(density=density).nodal_forces(body.mesh.X, body.node_volume)


@pytest.fixture(scope="module")
def beam() -> TetMesh:
    """A 4 x 1 x 1 cantilever, 8 x 2 x 2 cells (192 tets)."""
    return box_beam(size=(4.0, 1.0, 1.0), resolution=(8, 2, 2), center=(2.0, 0, 0))


class CountingCholesky(Cholesky):
    """Cholesky that counts symbolic analyses (constructions) and refactorizations."""

    constructed = 0
    refactored = 0

    def __init__(self, A, backend=None) -> None:  # noqa: ANN001 - Cholesky's signature
        type(self).constructed += 1
        super().__init__(A, backend)

    def refactor(self, A) -> None:  # noqa: ANN001
        type(self).refactored += 1
        super().refactor(A)


@pytest.fixture
def counting(monkeypatch: pytest.MonkeyPatch) -> type[CountingCholesky]:
    class Counter(CountingCholesky):
        pass

    monkeypatch.setattr(newton_module, "Cholesky", Counter)
    return Counter


# --------------------------------------------------------------------------------------
# Newton on a real FEM problem
# --------------------------------------------------------------------------------------


def test_newton_converges_quadratically_on_a_large_cantilever_deflection() -> None:
    """Neo-Hookean cantilever 4 x 1 x 1 under gravity, tip deflection ~1.1 (27 % of L).

    Near the solution Newton's residual obeys r_{k+1} <= C r_k^2. With r normalized by
    r_0 the measured quotients (r_{k+1}/r_0)/(r_k/r_0)^2 over the final iterations are
    5e-3 and 4.2 (history 1.2e-1, 7.6e-5, 2.4e-8, 5.5e-13); the bound asserted is 50.
    Pairs whose r_{k+1} sits within 100x of the round-off floor (~1e-13 r_0 here) say
    nothing about the rate and are left out.
    """
    mesh = box_beam(size=(4.0, 1.0, 1.0), resolution=(12, 3, 3), center=(2.0, 0, 0))
    body = ElasticBody(mesh, NeoHookean.from_young_poisson(YOUNG, POISSON), clamped(mesh))
    u, result = solve_static(body, gravity(body, 4.0), options=NewtonOptions(rtol=1e-11))
    assert -u[:, 1].min() > 1.0  # really a large deflection
    r = np.asarray(result.history) / result.history[0]
    assert r[-1] <= 1e-11
    pairs = [(a, b) for a, b in zip(r[:-1], r[1:], strict=True) if a < 0.2 and b > 1e-11]
    assert len(pairs) >= 2, r
    quotients = [b / a**2 for a, b in pairs]
    assert max(quotients) < 50.0, (quotients, r)
    # super-linear: each final step cuts the residual by more than the one before
    contraction = [b / a for a, b in pairs]
    assert all(c1 < c0 for c0, c1 in zip(contraction, contraction[1:], strict=False)), r
    assert contraction[-1] < 1e-3, r
    assert r[-1] / r[-2] < 1e-3  # the last step too (round-off permitting)


# --------------------------------------------------------------------------------------
# Static equilibrium
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("material_class", [NeoHookean, StVK])
def test_small_load_static_solution_approaches_linear_like_load_squared(
    beam: TetMesh, material_class: type
) -> None:
    """u_nl(s) - u_lin(s) = O(s^2) for load scale s (the materials agree with linear
    elasticity to second order in the strain, tests/fem/test_materials.py).

    Measured here: ||u_nl - u_lin|| / ||u_lin|| = 0.96 %, 0.48 %, 0.24 % (Neo-Hookean) and
    1.12 %, 0.56 %, 0.28 % (StVK) at linear tip deflections of 2.1 %, 1.0 %, 0.5 % of the
    length: ||u_nl - u_lin|| falls like s^2 (fitted log-log slope 2.00 for both;
    asserted 1.8..2.2), the relative difference like s.
    """
    anchors = clamped(beam)
    body = ElasticBody(beam, material_class.from_young_poisson(YOUNG, POISSON), anchors)
    linear = LinearSimulator(beam, anchors, young=YOUNG, poisson=POISSON)
    base = gravity(body, 0.4)
    options = NewtonOptions(rtol=1e-11)
    scales, diffs, relative = [], [], []
    for s in (1.0, 0.5, 0.25):
        f = s * base
        u_lin = linear.static_solve(f)
        u, _ = solve_static(body, f, options=options)
        # equilibrium f_int(u) = f_ext on the free DOFs, to the Newton tolerance (its
        # absolute floor, the body's round-off, included: at rtol = 1e-11 the residual's
        # round-off floor, 3-6e-12 here, is near rtol * ||f||)
        asm = body.assembler
        residual = np.linalg.norm(asm.restrict(body.internal_forces(u) - f))
        floor = body.force_round_off
        assert residual <= max(floor, options.rtol * np.linalg.norm(asm.restrict(f)))
        scales.append(s)
        diffs.append(np.linalg.norm(u - u_lin))
        relative.append(diffs[-1] / np.linalg.norm(u_lin))
    slope = np.polyfit(np.log(scales), np.log(diffs), 1)[0]
    assert 1.8 < slope < 2.2, (slope, diffs)
    assert relative[0] < 0.02, relative
    assert relative[-1] < 0.5 * relative[0], relative


def test_static_load_steps_reuse_one_symbolic_analysis(
    beam: TetMesh, counting: type[CountingCholesky]
) -> None:
    body = ElasticBody(beam, NeoHookean.from_young_poisson(YOUNG, POISSON), clamped(beam))
    u1, _ = solve_static(body, gravity(body, 2.0), load_steps=4)
    assert counting.constructed == 1
    assert counting.refactored >= 4
    u2, _ = solve_static(body, gravity(body, 2.0), options=NewtonOptions(rtol=1e-10))
    np.testing.assert_allclose(u1, u2, atol=1e-5 * np.abs(u2).max())


# --------------------------------------------------------------------------------------
# Dynamics
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("integrator", [ImplicitEuler(0.01), Newmark(0.01)], ids=str)
def test_linear_material_reproduces_linear_simulator(beam: TetMesh, integrator) -> None:  # noqa: ANN001
    """Same mesh, anchors, density, damping, integrator: one Newton step per time step
    is the linear solve, so the trajectories agree to round-off (asserted 1e-8)."""
    anchors = clamped(beam)
    kwargs = {"density": 2.0, "integrator": integrator, "rayleigh": (0.1, 0.01)}
    lin = LinearSimulator(beam, anchors, young=YOUNG, poisson=POISSON, **kwargs)
    full = FullSimulator(beam, anchors, LinearElastic.from_young_poisson(YOUNG, POISSON), **kwargs)
    f = gravity(full.body, 20.0)
    a, b = lin.init_state(), full.init_state()
    for _ in range(20):
        a, b = lin.step(a, f), full.step(b, f)
        scale = np.abs(a.u).max()
        np.testing.assert_allclose(b.u, a.u, rtol=0, atol=1e-8 * scale)
        np.testing.assert_allclose(b.v, a.v, rtol=0, atol=1e-8 * np.abs(a.v).max())
        assert full.last_result is not None and full.last_result.iterations <= 2
    assert np.abs(a.u).max() > 1e-2  # it moved


def released(sim: FullSimulator, mesh: TetMesh, density: float) -> State:
    """The static nonlinear deflection under gravity, then released (forces off)."""
    u, _ = solve_static(sim.body, gravity(sim.body, density), options=NewtonOptions(rtol=1e-11))
    rest = sim.init_state()
    state = State(u, rest.v, rest.acc)
    return sim.with_consistent_acceleration(state, np.zeros_like(u))


def energy(sim: FullSimulator, state: State) -> float:
    return sim.kinetic_energy(state) + sim.potential_energy(state)


def run_energies(sim: FullSimulator, state: State, steps: int) -> np.ndarray:
    zero = np.zeros_like(state.u)
    out = [energy(sim, state)]
    for _ in range(steps):
        state = sim.step(state, zero)
        out.append(energy(sim, state))
    return np.array(out)


def test_undamped_newmark_keeps_energy_and_implicit_euler_dissipates(beam: TetMesh) -> None:
    """Neo-Hookean beam released from a small static deflection (tip 0.083, 2 % of L).

    Newmark's average-acceleration rule conserves energy exactly only for linear forces;
    for a nonlinear material at small amplitude the drift is tiny: measured here at most
    3.0e-5 relative over 200 steps (about 3 periods); asserted 1 %. Implicit Euler loses
    energy every step (measured: 75 % of it in 200 steps; asserted monotone and > 50 %).

    Implicit Euler runs with rtol = 1e-5: at the default 1e-6 Newton stalls at step 17
    (see `test_implicit_euler_release_at_default_tolerance`).
    """
    anchors = clamped(beam)
    material = NeoHookean.from_young_poisson(YOUNG, POISSON)
    nm = FullSimulator(beam, anchors, material, integrator=Newmark(0.01), rayleigh=(0.0, 0.0))
    state = released(nm, beam, 0.4)
    assert -state.u[:, 1].min() < 0.1
    e = run_energies(nm, state, 200)
    assert np.abs(e - e[0]).max() < 0.01 * e[0]

    be = FullSimulator(
        beam,
        anchors,
        material,
        integrator=ImplicitEuler(0.01),
        rayleigh=(0.0, 0.0),
        newton=NewtonOptions(rtol=1e-5),
    )
    e = run_energies(be, released(be, beam, 0.4), 200)
    assert np.all(np.diff(e) < 0.0), np.diff(e).max()
    assert e[-1] < 0.5 * e[0]


def test_implicit_euler_release_at_default_tolerance(beam: TetMesh) -> None:
    """Regression test of a Newton stall at the default tolerance: near the solution the
    energy's round-off exceeds the predicted decrease, so energy-based line searches
    return tiny steps; Newton now accepts the full step when it cuts ||g|| tenfold
    (here one full step brings ||g|| from 4e-5 to 3e-12)."""
    sim = FullSimulator(
        beam,
        clamped(beam),
        NeoHookean.from_young_poisson(YOUNG, POISSON),
        integrator=ImplicitEuler(0.01),
    )
    state = released(sim, beam, 0.4)
    zero = np.zeros_like(state.u)
    e = [energy(sim, state)]
    for _ in range(20):
        new = sim.step(state, zero)
        result = sim.last_result
        assert result is not None and result.converged and result.iterations <= 6
        # the step solves implicit Euler's equation to the Newton tolerance
        assert physics_check(sim, sim.body.material).step(state, new.u, zero).relative < 1e-5
        state = new
        e.append(energy(sim, state))
    # implicit Euler dissipates: every step loses energy, and the beam really swings
    assert np.all(np.diff(e) < 0.0), np.diff(e)
    assert e[-1] < 0.6 * e[0] and np.abs(state.v).max() > 0.05


def test_rayleigh_damping_dissipates_faster(beam: TetMesh) -> None:
    """Newmark, Neo-Hookean: with damping (alpha, beta) = (2, 0.01) the energy after
    100 steps is 6.8 % of the undamped run's (measured; asserted < 25 %), and it falls
    monotonically. Newton rtol 1e-5 for the reason given in the implicit-Euler test."""
    anchors = clamped(beam)
    material = NeoHookean.from_young_poisson(YOUNG, POISSON)
    newton = NewtonOptions(rtol=1e-5)
    results = []
    for rayleigh in ((0.0, 0.0), (2.0, 0.01)):
        sim = FullSimulator(
            beam, anchors, material, integrator=Newmark(0.01), rayleigh=rayleigh, newton=newton
        )
        results.append(run_energies(sim, released(sim, beam, 0.4), 100))
    undamped, damped = results
    assert damped[-1] < 0.25 * undamped[-1]
    assert np.all(np.diff(damped) < 0.0)
    assert np.all(damped[1:] < undamped[1:])


def test_release_of_a_stiff_body_from_rest_converges(beam: TetMesh) -> None:
    """A deformed body at rest with no load: external and inertial forces are zero, so
    the tolerance must scale with the elastic forces (E = 1e9 Pa, SI units); with the
    absolute floor atol = 1e-10 alone Newton cannot get below round-off (5e-7 here)."""
    young = 1e9
    sim = FullSimulator(
        beam,
        clamped(beam),
        NeoHookean.from_young_poisson(young, POISSON),
        density=1000.0,
        integrator=Newmark(1e-4),
    )
    u, _ = solve_static(sim.body, gravity(sim.body, 0.4 * young / YOUNG))
    rest = sim.init_state()
    start = State(u, rest.v, rest.acc)
    state = sim.step(start, np.zeros_like(u))
    assert sim.last_result is not None and sim.last_result.iterations <= 3
    # a converged step, not one stopped at the absolute floor: Newmark's equation holds
    # to the tolerance relative to the elastic forces
    check = physics_check(sim, sim.body.material).step(start, state.u, np.zeros_like(u))
    assert check.relative < 1e-6 and check.scale > 1e3
    assert np.abs(state.v).max() > 0.0


def test_step_raises_convergence_error_with_history(beam: TetMesh) -> None:
    sim = FullSimulator(
        beam,
        clamped(beam),
        NeoHookean.from_young_poisson(YOUNG, POISSON),
        integrator=ImplicitEuler(0.05),
        newton=NewtonOptions(max_iter=1),
    )
    f = gravity(sim.body, 50.0)
    with pytest.raises(ConvergenceError, match="max_iter=1") as info:
        sim.step(sim.init_state(), f)
    history = info.value.history
    assert len(history) == 2
    assert history[-1] > 1e-6 * history[0]


def test_symbolic_analysis_once_across_newton_iterations_and_time_steps(
    beam: TetMesh, counting: type[CountingCholesky]
) -> None:
    sim = FullSimulator(
        beam,
        clamped(beam),
        NeoHookean.from_young_poisson(YOUNG, POISSON),
        integrator=ImplicitEuler(0.02),
        newton=NewtonOptions(lagged=0),  # exact Newton: one factorization an iteration
    )
    f = gravity(sim.body, 4.0)
    state = sim.init_state()
    iterations = []
    for _ in range(5):
        state = sim.step(state, f)
        assert sim.last_result is not None
        iterations.append(sim.last_result.iterations)
    assert sum(iterations) >= 10  # real Newton solves, several iterations each
    assert counting.constructed == 1
    assert counting.refactored == sum(iterations) - 1
    assert sim.last_result.factor is sim.factor


def _turned(mesh: TetMesh, angle: float) -> tuple[np.ndarray, np.ndarray]:
    """A stress-free pose turned by `angle` about the axis (1, 2, 2)/3 through the mesh
    centre, and a rigid velocity of that pose (spin about another axis): u, v (n,3)."""
    k = np.array([1.0, 2.0, 2.0]) / 3.0
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    R = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)
    c = mesh.X.mean(axis=0)
    x = (mesh.X - c) @ R.T + c
    omega = np.array([0.3, -0.5, 0.8])
    return x - mesh.X, np.cross(omega, x - c) + np.array([0.1, 0.0, -0.2])


@pytest.mark.parametrize("material", [NeoHookean, StVK])
def test_tangent_damping_leaves_rigid_motion_of_a_turned_body_undamped(
    beam: TetMesh, material
) -> None:  # noqa: ANN001
    """Free body turned by 70 degrees, stress-free, moving rigidly: the tangent-stiffness
    damping force beta K(u) v vanishes (measured 2e-15 of K0 v; asserted 1e-9), the
    rest-stiffness one does not (measured 0.10 of the scale |diag K0| |v| / sqrt(f);
    asserted 0.05)."""
    mat = material.from_young_poisson(YOUNG, POISSON)
    none = np.array([], dtype=np.int64)
    u, v = _turned(beam, np.deg2rad(70.0))
    rest = FullSimulator(beam, none, mat, rayleigh=(0.0, 1.0))
    tangent = FullSimulator(beam, none, mat, rayleigh=(0.0, 1.0), damping="tangent")
    v_free = rest.assembler.restrict(v)
    K0v = np.linalg.norm(rest.damping_matrix(u) @ v_free)
    Ktv = np.linalg.norm(tangent.damping_matrix(u) @ v_free)
    scale = np.linalg.norm(rest.K0.diagonal()) * np.linalg.norm(v_free) / np.sqrt(len(v_free))
    assert K0v > 0.05 * scale
    assert Ktv < 1e-9 * K0v
    # At rest the two coincide: K(0) = K0, already PSD.
    z = np.zeros_like(u)
    diff = tangent.damping_matrix(z) - rest.damping_matrix(z)
    assert abs(diff).max() < 1e-9 * abs(rest.K0).max()


def test_tangent_damped_step_solves_its_discrete_equation(beam: TetMesh) -> None:
    """Implicit Euler with tangent damping, Neo-Hookean cantilever under gravity: after
    30 steps, one more step satisfies M (u1 - u0 - h v0) / h^2 + C(u0) (u1 - u0) / h +
    f_int(u1) = f to the Newton tolerance, with C(u0) = alpha M + beta K_psd(u0) assembled
    here independently; and the first step from rest equals the rest-damped step."""
    anchors = clamped(beam)
    material = NeoHookean.from_young_poisson(2e3, POISSON)
    h, (alpha, beta) = 0.01, (2.0, 0.02)
    sims = {
        d: FullSimulator(beam, anchors, material, 1.0, ImplicitEuler(h), (alpha, beta), damping=d)
        for d in ("rest", "tangent")
    }
    f = gravity(sims["rest"].body, 1.0)
    first = {d: s.step(s.init_state(), f).u for d, s in sims.items()}
    np.testing.assert_allclose(first["tangent"], first["rest"], atol=1e-12, rtol=0)
    sim = sims["tangent"]
    state = sim.init_state()
    for _ in range(30):
        state = sim.step(state, f)
    assert -state.u[:, 1].min() > 0.3  # a visibly bent beam: the tangent is not K0
    new = sim.step(state, f)
    body, asm = sim.body, sim.assembler
    u0, v0, u1 = asm.restrict(state.u), asm.restrict(state.v), asm.restrict(new.u)
    tangent = ElasticBody(beam, material, anchors, 1.0, project_hessian=True).stiffness(state.u)
    C = alpha * sim.M + beta * tangent
    residual = (
        sim.M @ (u1 - u0 - h * v0) / h**2
        + C @ (u1 - u0) / h
        + asm.restrict(body.internal_forces(new.u) - f)
    )
    assert np.linalg.norm(residual) < 1e-5 * np.linalg.norm(asm.restrict(f))
    # The rest-damped run from the same state takes a different step (the damping differs).
    other = sims["rest"].step(state, f).u
    assert np.abs(other - new.u).max() > 1e-4 * np.abs(new.u).max()


def test_tangent_damping_dissipates_a_released_beam(beam: TetMesh) -> None:
    """Newmark, Neo-Hookean, tangent damping (2, 0.01): the released beam's energy falls
    every step (the projected tangent keeps C PSD)."""
    sim = FullSimulator(
        beam,
        clamped(beam),
        NeoHookean.from_young_poisson(YOUNG, POISSON),
        integrator=Newmark(0.01),
        rayleigh=(2.0, 0.01),
        newton=NewtonOptions(rtol=1e-5),
        damping="tangent",
    )
    e = run_energies(sim, released(sim, beam, 0.4), 60)
    assert np.all(np.diff(e) < 0.0)
    assert e[-1] < 0.5 * e[0]


def test_unknown_damping_model_is_refused(beam: TetMesh) -> None:
    with pytest.raises(ParameterError, match="unknown damping 'modal'"):
        FullSimulator(
            beam, clamped(beam), NeoHookean.from_young_poisson(YOUNG, POISSON), damping="modal"
        )


def test_lagged_factor_steps_land_on_the_exact_newton_steps(
    beam: TetMesh, counting: type[CountingCholesky]
) -> None:
    """Full FEM's default inexact Newton (conjugate gradients preconditioned by the
    factorization it holds) reaches the same tolerance as exact Newton with fewer
    factorizations, and its run stays on the exact one's."""
    material = NeoHookean.from_young_poisson(YOUNG, POISSON)
    runs = {}
    for lagged in (0, 10):
        sim = FullSimulator(
            beam,
            clamped(beam),
            material,
            integrator=ImplicitEuler(0.02),
            newton=NewtonOptions(rtol=1e-8, lagged=lagged),
        )
        f = gravity(sim.body, 4.0)
        state, made, cg = sim.init_state(), 0, 0
        for _ in range(8):
            state = sim.step(state, f)
            made += sim.last_result.factorizations
            cg += sum(sim.last_result.cg_iterations)
        runs[lagged] = (state.u, made, cg)
    (exact, made_exact, _), (lagged, made_lagged, cg) = runs[0], runs[10]
    assert cg > 0 and made_lagged < made_exact / 3
    assert np.linalg.norm(lagged - exact) <= 1e-6 * np.linalg.norm(exact)
    assert FullSimulator(beam, clamped(beam), material).newton.lagged == LAGGED


@pytest.mark.filterwarnings("ignore:the load")
@pytest.mark.parametrize("scale", [1e-3, 1e-1, 1.0])
def test_a_small_load_is_solved_not_taken_as_converged_at_rest(beam: TetMesh, scale: float) -> None:
    """Newton's floor is the body's round-off, not 1e-10 force units: that fixed floor
    took u = 0 as converged for every load below 1e-4 (here all three are). A small load
    is in the linear range, so u(s f) / s is the same for each s, to the accuracy the
    round-off leaves (`ElasticBody.force_round_off` over the load)."""
    body = ElasticBody(beam, NeoHookean.from_young_poisson(YOUNG, POISSON), clamped(beam))
    f = gravity(body, 1e-5)  # max |u| ~ 2e-6, 5e-7 of the beam's length
    load = np.linalg.norm(body.assembler.restrict(f))
    assert load < 1e-4 and body.force_round_off < 1e-10
    u_ref, _ = solve_static(body, f, options=NewtonOptions(rtol=1e-9))
    u, result = solve_static(body, scale * f, options=NewtonOptions(rtol=1e-9))
    accuracy = max(1e-7, 10 * body.force_round_off / (scale * load))
    assert np.abs(u / scale - u_ref).max() <= accuracy * np.abs(u_ref).max()


def test_a_load_below_the_round_off_is_refused(beam: TetMesh) -> None:
    body = ElasticBody(beam, NeoHookean.from_young_poisson(YOUNG, POISSON), clamped(beam))
    f = gravity(body, 1e-5)
    with pytest.raises(ParameterError, match="round-off of the material"):
        solve_static(body, 1e-9 * f)
    with pytest.warns(UserWarning, match="is below what the round-off"):
        solve_static(body, 1e-4 * f)
    assert np.all(solve_static(body, 0.0 * f)[0] == 0.0)  # no load: the rest pose


def test_the_round_off_estimate_bounds_the_measured_one(beam: TetMesh) -> None:
    """`force_round_off` against ||f_int(x) - K0 x|| at |x| ~ 1e-10 (where the
    quadratic term is far below round-off), for two materials and stiffnesses."""
    rng = np.random.default_rng(3)
    for material in (
        NeoHookean.from_young_poisson(YOUNG, POISSON),
        StVK.from_young_poisson(1e9, 0.45),
    ):
        body = ElasticBody(beam, material, clamped(beam))
        K0 = body.stiffness(None, project=False)
        x = 1e-10 * rng.standard_normal(body.assembler.n_free)
        g = body.assembler.restrict(body.internal_forces(body.assembler.expand(x)))
        measured = np.linalg.norm(g - K0 @ x)
        assert 2.0 * measured < body.force_round_off < 200.0 * measured


@pytest.mark.parametrize("integrator", [ImplicitEuler(0.01), Newmark(0.01)])
def test_a_uniform_velocity_does_not_change_how_full_fem_deforms(integrator):
    """Both integrators are Galilean-invariant, but Newton's tolerance was scaled by the
    momentum M v0 / dt, no force of the step's balance: a free spinning beam moving at
    200 m/s deformed 3e-5 (at 2,000 m/s 1.2e-3) away from the same beam at rest, and at
    rest the steps were 2e-6 off a tight solve. The scale is now the balance's forces
    (external, elastic, M a0, C v0): the same to 1e-6 at any speed."""
    mesh = box_beam((3.0, 0.5, 0.5), (6, 1, 1))
    g = Gravity((0.0, -9.81, 0.0), density=1.0).nodal_forces(mesh.X, mesh.node_volumes)
    material = NeoHookean.from_young_poisson(5e3, 0.3)

    def shapes(speed: float, rtol: float = 1e-6) -> np.ndarray:
        sim = FullSimulator(
            mesh, np.array([], dtype=np.int64), material, 1.0, integrator,
            rayleigh=(0.0, 0.0), newton=NewtonOptions(rtol=rtol, lagged=LAGGED),
        )  # fmt: skip
        v0 = np.cross([0.0, 0.0, 3.0], mesh.X) + np.array([speed, 0.0, 0.0])
        state = State(np.zeros_like(mesh.X), v0, np.zeros_like(mesh.X))
        if isinstance(integrator, Newmark):
            state = sim.with_consistent_acceleration(state, g)
        out = []
        for _ in range(30):
            state = sim.step(state, g)
            out.append(state.u - state.u.mean(axis=0))  # the shape, not the drift
        return np.array(out)

    tight = shapes(0.0, rtol=1e-12)
    scale = np.abs(tight).max()
    for speed in (0.0, 200.0):
        assert np.abs(shapes(speed) - tight).max() < 1e-6 * scale, speed


def test_a_static_solve_driven_by_a_prescribed_motion_alone_converges():
    """With no load the force scale was 1e-300, so the tolerance was the round-off
    floor taken at rest, which a stressed pose's round-off exceeds: a converged 3x
    stretch of a StVK beam (residual 1e-15 of its reactions) raised ConvergenceError.
    The motion's own forces at the start now set the scale."""
    from nnwarp.fem.assembly import ElasticBody
    from nnwarp.fem.materials import material_by_name
    from nnwarp.mesh.generate import box_beam
    from nnwarp.sim.full import solve_static

    mesh = box_beam((2, 1, 1), (4, 2, 2))
    X = mesh.X
    left, right = np.flatnonzero(X[:, 0] < -0.999), np.flatnonzero(X[:, 0] > 0.999)
    body = ElasticBody(mesh, material_by_name("stvk", 1e4, 0.3), np.r_[left, right])
    lift = np.zeros_like(X)
    lift[right, 0] = 4.0
    u, result = solve_static(body, np.zeros_like(X), lift=lift)
    f = body.internal_forces(u)
    free = np.linalg.norm(body.assembler.restrict(f))
    assert free <= 1e-6 * np.linalg.norm(f[right]) and np.allclose(u[right, 0], 4.0)

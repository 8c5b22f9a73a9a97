"""Refinement: its objective's gradient by finite differences, the fast kinematics against
the reference ones, convergence to full FEM's static and step solutions, descent."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import random_net
from nnwarp.errors import ParameterError
from nnwarp.fem.assembly import ElasticBody
from nnwarp.fem.elements import deformation_gradients, gradient_operator
from nnwarp.fem.materials import NeoHookean
from nnwarp.sim.corotational import polar_rotations
from nnwarp.sim.full import FullSimulator, solve_static
from nnwarp.sim.integrators import ImplicitEuler, Newmark
from nnwarp.sim.linear import LinearSimulator
from nnwarp.sim.nnwarp import NNWarpSimulator
from nnwarp.sim.refine import (
    ROUND_OFF,
    RefineOptions,
    Refiner,
    polar_newton,
    softest_eigenvalue,
)
from nnwarp.sim.residual import PhysicsCheck

E, NU = 300.0, 0.3


@pytest.fixture(scope="module")
def beam(soft_beam):
    return soft_beam


def test_gradient_operator_gives_the_deformation_gradients(beam):
    mesh = beam[0]
    body = ElasticBody(mesh, beam[2], beam[1])
    u = np.random.default_rng(0).normal(size=(mesh.n_nodes, 3))
    G = gradient_operator(body.grads, mesh.tets, mesh.n_nodes)
    F = (G @ u.ravel()).reshape(-1, 3, 3) + np.eye(3)
    np.testing.assert_allclose(F, deformation_gradients(body.grads, mesh.tets, u), atol=1e-12)


def test_polar_newton_matches_the_svd_polar_factor():
    rng = np.random.default_rng(1)
    Q = Rotation.random(200, random_state=2).as_matrix()
    V = Rotation.random(200, random_state=3).as_matrix()
    S = V @ (rng.uniform(0.5, 2.0, size=(200, 3))[:, :, None] * V.transpose(0, 2, 1))
    R = polar_newton(Q @ S, iterations=8)
    np.testing.assert_allclose(R, polar_rotations(Q @ S), atol=1e-10)


def test_softest_eigenvalue_by_inverse_iteration(beam):
    import scipy.sparse.linalg as spla

    mesh, anchors = beam[0], beam[1]
    lin = LinearSimulator(mesh, anchors, E, NU)
    lin.static_solve(np.zeros((mesh.n_nodes, 3)))
    lam = softest_eigenvalue(lin._static_factor.solve, lin.M, lin.K.shape[0], iterations=30)
    ref = spla.eigsh(lin.K, k=1, M=lin.M, sigma=0, which="LM")[0][0]
    assert lam == pytest.approx(ref, rel=1e-6)


@pytest.mark.parametrize("inertia", [False, True])
def test_objective_gradient_by_central_differences(beam, inertia):
    mesh, anchors, material, f = beam
    body = ElasticBody(mesh, material, anchors)
    check = PhysicsCheck.for_body(body, ImplicitEuler(0.05), (0.2, 0.01))
    phi = Refiner(check, None).objective
    asm = body.assembler
    rng = np.random.default_rng(3)
    x = rng.normal(scale=0.1, size=asm.n_free)
    d = rng.normal(size=asm.n_free)
    b = (check.inertia, rng.normal(size=asm.n_free)) if inertia else None
    fr = asm.restrict(f)
    _, g, _ = phi(x, fr, b)
    h = 1e-6
    fd = (phi(x + h * d, fr, b)[0] - phi(x - h * d, fr, b)[0]) / (2 * h)
    assert fd == pytest.approx(g @ d, rel=1e-6)


def test_static_refinement_converges_to_full_fem(beam):
    mesh, anchors, _, f = beam
    material = NeoHookean.from_young_poisson(1000.0, NU)  # tip sag 5 on a length of 6
    body = ElasticBody(mesh, material, anchors)
    u_full, _ = solve_static(body, f, load_steps=4)
    lin = LinearSimulator(mesh, anchors, 1000.0, NU)
    u_lin = lin.static_solve(f)
    solve = Refiner.static_solver(lin.K, lin.M, lin._static_factor.solve, 10.0)
    refiner = Refiner(PhysicsCheck.for_body(body), solve)
    scale = np.linalg.norm(u_full)
    start = np.linalg.norm(u_lin - u_full) / scale
    u, info = refiner.static({"linear": u_lin}, f, RefineOptions(iterations=200, tol=1e-7))
    assert start > 0.2  # a large deformation: linear is far off
    assert np.linalg.norm(u - u_full) / scale < 1e-5
    assert info.residuals[-1] <= 1e-6  # at round-off the line search stops (stalled)
    # every accepted iteration lowers the energy (or, where Phi cannot tell, by round-off
    # at most: the slope test of `Refiner._line_search`)
    e = np.asarray(info.energies)
    assert np.all(np.diff(e) <= ROUND_OFF * np.abs(e[1:]))


def test_a_line_search_at_round_off_gives_up_instead_of_halving_twenty_times(beam):
    # tol = 0 runs into round-off: the Armijo test then flips on rounding. Before the
    # ROUND_OFF stop the beam took 60 iterations and 216 evaluations, most of them
    # halvings of the last line searches; now 53 and 74, as close to full FEM.
    mesh, anchors, _, f = beam
    body = ElasticBody(mesh, NeoHookean.from_young_poisson(1000.0, NU), anchors)
    u_full, _ = solve_static(body, f, load_steps=4)
    lin = LinearSimulator(mesh, anchors, 1000.0, NU)
    u_lin = lin.static_solve(f)  # factorizes K
    solve = Refiner.static_solver(lin.K, lin.M, lin._static_factor.solve, 3.0)
    refiner = Refiner(PhysicsCheck.for_body(body), solve)
    u, info = refiner.static({"linear": u_lin}, f, RefineOptions(300, tol=0.0))
    assert info.stalled and info.iterations < 300
    assert info.evaluations < 1.6 * info.iterations + 10
    assert np.linalg.norm(u - u_full) / np.linalg.norm(u_full) < 1e-8


def full_and_refined(beam, integrator, damping, refine):  # noqa: ANN001, ANN201
    """Full FEM and refined NNWarp (a random net) with one integrator and damping model,
    Rayleigh (0.5, 0.01)."""
    mesh, anchors, material, _ = beam
    kw = dict(integrator=integrator, rayleigh=(0.5, 0.01))
    full = FullSimulator(mesh, anchors, material, damping=damping, **kw)
    nn = NNWarpSimulator(
        mesh,
        anchors,
        random_net(4),
        young=E,
        poisson=NU,
        material=material,
        refine=refine,
        damping=damping,
        **kw,
    )
    return full, nn


@pytest.mark.parametrize("damping", ["rest", "tangent"])
def test_step_refinement_converges_to_the_full_fem_step(beam, damping):
    f = beam[3]
    full, nn = full_and_refined(beam, ImplicitEuler(0.02), damping, RefineOptions(60, 1e-10))
    state_full = full.init_state()
    for _ in range(3):
        state_full = full.step(state_full, f)
    # one refined step from full FEM's state lands on full FEM's next step
    aux = nn._aux(state_full.u, state_full.v, state_full.acc)
    start = type(state_full)(state_full.u, state_full.v, state_full.acc, state_full.time, aux)
    got = nn.step(start, f)
    want = full.step(state_full, f)
    assert nn.last_refine.residuals[-1] < 1e-8
    np.testing.assert_allclose(got.u, want.u, atol=1e-6 * np.abs(want.u).max())


def test_refinement_never_raises_the_energy_and_picks_the_lowest_energy_start(beam):
    mesh, anchors, material, f = beam
    body = ElasticBody(mesh, material, anchors)
    lin = LinearSimulator(mesh, anchors, E, NU)
    u_lin = lin.static_solve(f)
    refiner = Refiner(PhysicsCheck.for_body(body), lin._static_factor.solve)
    crushed = u_lin.copy()
    crushed[mesh.X[:, 0] < -2.9, 0] += 2.0  # an inverted start: huge energy
    u, info = refiner.static({"crushed": crushed, "linear": u_lin}, f, RefineOptions(5))
    assert info.start == "linear"
    assert np.all(np.diff(info.energies) <= 0.0)


def test_static_refinement_from_the_starts_of_static_starts(beam):
    mesh, anchors, _, f = beam
    material = NeoHookean.from_young_poisson(1000.0, NU)  # tip sag 5 on a length of 6
    refine = RefineOptions(40, 1e-9)
    nn = NNWarpSimulator(
        mesh, anchors, random_net(4), young=1000.0, poisson=NU, material=material, refine=refine
    )
    u, a, info = nn.quasi_static(f)
    warped, _, _ = nn.quasi_static(f, refine=0)
    starts = nn.static_starts(f, a, warped)
    assert list(starts) == ["nnwarp", "rotated", "linear"]
    np.testing.assert_array_equal(starts["linear"], nn.linear.static_solve(f))
    # without a given a, the same fixed point is solved
    np.testing.assert_allclose(nn.static_starts(f)["rotated"], a, rtol=0, atol=1e-12)
    a_again, fixed = nn.rotated_fixed_point(f)
    np.testing.assert_allclose(a_again, a, rtol=0, atol=1e-12)
    assert fixed["iterations"] >= 1
    # the lowest-energy start is refined
    body = ElasticBody(mesh, material, anchors)
    energies = {k: body.energy(v) - float(np.sum(f * v)) for k, v in starts.items()}
    assert info["refine"].start == min(energies, key=energies.get)
    # the random net's warp is far off; 40 iterations take it most of the way to full
    # FEM's equilibrium (measured 0.9 % from the warp's 43 %)
    u_full, _ = solve_static(body, f, load_steps=4)
    scale = np.linalg.norm(u_full)
    assert np.linalg.norm(warped - u_full) / scale > 0.2
    assert np.linalg.norm(u - u_full) / scale < 0.05 * np.linalg.norm(warped - u_full) / scale


def test_options_are_validated():
    with pytest.raises(ParameterError, match="iterations"):
        RefineOptions(iterations=-1)
    with pytest.raises(ParameterError, match="tol"):
        RefineOptions(tol=float("nan"))
    with pytest.raises(ParameterError, match="secant"):
        RefineOptions(secant=1.0)
    with pytest.raises(ParameterError, match="smooth"):
        RefineOptions(smooth=-1)
    with pytest.raises(ParameterError, match="smooth"):
        RefineOptions(smooth=True)
    assert RefineOptions.of(3).iterations == 3 and not RefineOptions.of(None).active


@pytest.mark.parametrize("smooth", [0, 1, 3])
def test_node_frames_of_a_rigid_rotation_are_that_rotation_and_smoothing_evens_them(beam, smooth):
    """Every node's frame of a rigidly rotated body is the rotation, smoothed or not (an
    average of equal F is that F); a noisy pose's frames, smoothed, vary less from node
    to node."""
    mesh, anchors, material, _ = beam
    check = PhysicsCheck.for_body(ElasticBody(mesh, material, anchors))
    refiner = Refiner(check, None)
    Q = Rotation.from_rotvec([0.3, -0.5, 0.8]).as_matrix()
    F = np.broadcast_to(Q, (mesh.n_tets, 3, 3))
    R = refiner.frames.rotations(F, smooth)
    whole = refiner.frames.whole
    np.testing.assert_allclose(R[whole], np.broadcast_to(Q, R[whole].shape), atol=1e-6)
    noisy = F + np.random.default_rng(4).normal(scale=0.3, size=F.shape)
    spread = [
        np.std(refiner.frames.rotations(noisy, k)[whole].reshape(-1, 9), axis=0).sum()
        for k in (0, smooth)
    ]
    assert spread[1] <= spread[0] if smooth == 0 else spread[1] < 0.7 * spread[0]


@pytest.fixture(scope="module")
def stiffer_beam(beam):
    """(gravity's nodal forces, full FEM's static pose, NNWarp with a zero net) of the
    beam at E = 3000."""
    mesh, anchors, _, f = beam
    material = NeoHookean.from_young_poisson(3000.0, NU)
    u_full, _ = solve_static(ElasticBody(mesh, material, anchors), f, load_steps=4)
    net = random_net(0, zero_output=True)
    nn = NNWarpSimulator(mesh, anchors, net, young=3000.0, poisson=NU, material=material)
    return f, u_full, nn


def test_error_estimate_vanishes_at_equilibrium_and_ranks_poses(stiffer_beam):
    """The preconditioned residual ||R S^-1 R^T r|| / ||u|| is ~0 at full FEM's pose, close
    to the true relative error of the linear and force-rotated poses (measured 0.29 / 0.30
    and 0.27 / 0.25), and orders them and a refined pose like their true errors. (It
    over-estimates a pose with local noise, like a net's: 0.14 against 0.03 here.)"""
    f, u_full, nn = stiffer_beam
    assert nn.static_error_estimate(u_full, f) < 1e-6
    poses = [nn.linear.static_solve(f), nn.quasi_static(f)[0], nn.quasi_static(f, refine=8)[0]]
    errors = [np.linalg.norm(u - u_full) / np.linalg.norm(u_full) for u in poses]
    estimates = [nn.static_error_estimate(u, f) for u in poses]
    assert errors[0] > errors[1] > errors[2] and estimates[0] > estimates[1] > estimates[2]
    for est, err in zip(estimates[:2], errors[:2], strict=True):
        assert 0.5 < est / err < 2.0


def test_a_refined_poses_error_estimate_is_not_an_under_estimate(stiffer_beam):
    """After a refinement the error lies where the shifted preconditioner is too stiff:
    the unrefined rule's estimate said 0.0032 of a pose 2.35 % off (5 iterations) and
    0.0008 at 0.62 % (8). The refined rule (`REFINED_ESTIMATE_SHIFT`, K alone) is within
    a factor 2 of the error (measured 0.150 / 0.152, 0.026 / 0.024, 0.0047 / 0.0062)."""
    f, u_full, nn = stiffer_beam
    assert nn.static_error_estimate(u_full, f, refined=True) < 1e-6
    for iterations in (2, 5, 8):
        u = nn.quasi_static(f, refine=iterations)[0]
        error = np.linalg.norm(u - u_full) / np.linalg.norm(u_full)
        assert 0.5 < nn.static_error_estimate(u, f, refined=True) / error < 2.0
        if iterations > 2:
            assert nn.static_error_estimate(u, f) < 0.3 * error  # the unrefined rule's


@pytest.mark.parametrize("damping", ["rest", "tangent"])
def test_refined_newmark_steps_follow_full_fems_newmark_run(beam, damping):
    """Refined steps carry the integrator's own velocity and acceleration, so a run of
    them under Newmark stays on full FEM's Newmark run (not only a single step)."""
    f = beam[3]
    full, nn = full_and_refined(beam, Newmark(0.02), damping, RefineOptions(80, 1e-11))
    a, b = full.init_state(), nn.init_state()
    for _ in range(6):
        a, b = full.step(a, f), nn.step(b, f)
    np.testing.assert_allclose(b.u, a.u, atol=1e-6 * np.abs(a.u).max())
    np.testing.assert_allclose(b.v, a.v, atol=1e-5 * np.abs(a.v).max())


def test_the_scaled_static_refinement_on_a_case_the_rest_matrix_misleads():
    """The L shape under -z at the generalization suite's 25 % level (24 x 4 x 4 stem
    cells): ten iterations from the lowest-energy start (NNWarp's) ended 5.05 % from
    full FEM with the rest matrix as H0, and 2.21 % with H0 scaled by s^T y / y^T H0 y;
    the same case unscaled is still above 4 % (both with the mass shift c = 10 of before,
    and without the secant step and the smoothed frames of
    `test_the_secant_step_and_smoothed_frames_on_a_case_the_warp_roughens`; the default c = 3
    gives 3.0 %). One start each (``retry=0``: no other start is refined)."""
    from conftest import MESHES
    from nnwarp.evaluate.generalization import models, run_case

    shape = {m.name: m for m in models(MESHES, False)}["L"]
    methods = ("nnwarp", "family", "refined")
    scaled = RefineOptions(10, shift=10.0, secant=0.0, smooth=0, retry=0.0)
    row = run_case(shape, "-z", 0.25, methods=methods, refine=scaled)
    assert row["methods"]["refined"]["start"] == "nnwarp"
    assert row["methods"]["refined"]["error"] < 0.025
    plain = RefineOptions(10, shift=10.0, scale=False, secant=0.0, smooth=0, retry=0.0)
    row = run_case(shape, "-z", 0.25, methods=methods, refine=plain)
    assert row["methods"]["refined"]["error"] > 0.04


def test_a_static_refinement_that_ends_far_refines_the_next_start_too():
    """The L under -z at the suite's 25 % level: ten iterations from the lowest-energy
    start (NNWarp's) end 1.71 % from full FEM with a refined estimate of 0.0169, above
    ``retry`` = 0.01; the retry refines the next start, the force-rotated pose, to 0.093
    % (estimate 0.0008) and keeps it: 20 iterations in all. ``retry=0`` keeps the first."""
    from conftest import MESHES
    from nnwarp.evaluate.generalization import models, run_case

    shape = {m.name: m for m in models(MESHES, False)}["L"]
    methods = ("nnwarp", "family", "refined")
    one = run_case(shape, "-z", 0.25, methods, RefineOptions(10, retry=0.0))["methods"]
    assert one["refined"]["start"] == "nnwarp" and "retried" not in one["refined"]
    assert one["refined"]["error"] > 0.015 and one["refined"]["estimate"] > 0.01
    row = run_case(shape, "-z", 0.25, methods, RefineOptions(10))["methods"]["refined"]
    assert row["start"] != "nnwarp" and row["iterations"] == 20
    assert set(row["retried"]) == {"nnwarp", row["start"]}
    assert row["retried"][row["start"]] == row["estimate"] <= 0.01
    assert row["error"] < 0.1 * one["refined"]["error"]


def test_a_retry_never_keeps_a_pose_above_the_first_refinements_energy():
    """One iteration from each start: the force-rotated pose's estimate (1.41) ranked it
    above NNWarp's (4.27), and the retry kept it at Phi 477 against the first
    refinement's 88 (the unrefined pose's 323; 28.5 % off full FEM against 11 %). A
    retried pose is kept only where its energy is not above the first's."""
    from nnwarp.mesh.generate import box_beam
    from nnwarp.sim.registry import build
    from nnwarp.sim.setup import Body, Setup
    from nnwarp.sim.simulator import BuildOptions

    mesh = box_beam((6.0, 1.0, 1.0), (12, 2, 2))
    setup = Setup(Body(mesh, np.flatnonzero(mesh.X[:, 0] < -2.99), young=1e3))
    f = setup.forces()
    poses = {}
    for retry in (0.0, 0.01):
        options = BuildOptions(net_dtype="float64", static=True)
        sim = build("nnwarp", setup, replace(options, refine=RefineOptions(1, retry=retry)))
        poses[retry] = sim.equilibrium(f)[0]
    assert len(sim.last_refine.retried) == 3  # every start refined: the retry ran
    body = setup.body.elastic_body()

    def potential(u: np.ndarray) -> float:
        return body.energy(u) - float(np.sum(f * u))

    assert potential(poses[0.01]) <= potential(poses[0.0])
    assert sim.refiner.static_energy(poses[0.0], f) == pytest.approx(potential(poses[0.0]))


def test_the_secant_step_and_smoothed_frames_on_a_case_the_warp_roughens():
    """The table under -z at the generalization suite's 25 % level, ten iterations from
    NNWarp's pose (the lowest-energy start): 5.11 % from full FEM with neither the secant
    step nor the smoothed frames, 4.76 % with the smoothed frames alone, 2.38 % with the
    secant step alone and 1.53 % with both (the defaults); one start each (``retry=0``)."""
    from conftest import MESHES
    from nnwarp.evaluate.generalization import models, run_case

    table = {m.name: m for m in models(MESHES, False)}["table"]
    methods = ("nnwarp", "family", "refined")
    row = run_case(table, "-z", 0.25, methods=methods, refine=RefineOptions(10, retry=0.0))
    assert row["methods"]["refined"]["start"] == "nnwarp"
    assert row["methods"]["refined"]["error"] < 0.02
    for option in ({"secant": 0.0}, {"smooth": 0}):
        row = run_case(
            table, "-z", 0.25, methods=methods, refine=RefineOptions(10, retry=0.0, **option)
        )
        assert row["methods"]["refined"]["error"] > 0.022
    bare = RefineOptions(10, secant=0.0, smooth=0, retry=0.0)
    row = run_case(table, "-z", 0.25, methods=methods, refine=bare)
    assert row["methods"]["refined"]["error"] > 0.045


def test_refine_info_times_the_iterations_without_the_callback(beam):
    """`RefineInfo.seconds` is the iterations' wall time: positive, and without the time
    spent in ``on_iteration`` (here 20 ms an iteration)."""
    import time

    mesh, anchors, material, f = beam
    lin = LinearSimulator(mesh, anchors, E, NU)
    u_lin = lin.static_solve(f)
    solve = Refiner.static_solver(lin.K, lin.M, lin._static_factor.solve, 3.0)
    refiner = Refiner(PhysicsCheck.for_body(ElasticBody(mesh, material, anchors)), solve)
    t0 = time.perf_counter()
    _, info = refiner.static(
        {"linear": u_lin}, f, RefineOptions(5, tol=0.0), on_iteration=lambda u: time.sleep(0.02)
    )
    elapsed = time.perf_counter() - t0
    assert info.iterations == 5
    assert 0.0 < info.seconds < elapsed - 5 * 0.02 + 1e-3


def test_a_retried_refinements_estimate_is_not_computed_again(monkeypatch):
    """`refine_static` measures its pose's refined estimate for the retry; the callers'
    `static_error_estimate(u, forces, refined=True)` of that pose asked for it again."""
    from nnwarp.mesh.generate import box_beam
    from nnwarp.sim.registry import build
    from nnwarp.sim.setup import Body, Setup
    from nnwarp.sim.simulator import BuildOptions

    mesh = box_beam((3.0, 1.0, 1.0), (9, 3, 3))
    end = np.flatnonzero(mesh.X[:, 0] > mesh.X[:, 0].max() - 1e-9)
    setup = Setup(Body(mesh, end, "neo-hookean", 300.0, 0.3))
    f = setup.forces()
    sim = build("nnwarp", setup, BuildOptions(net_dtype="float64", static=True))
    u0, _ = sim.equilibrium(f)
    u = sim.refine_static({"warp": u0, **sim.static_starts(f)}, f, 2)
    calls = []
    estimate = Refiner.estimate
    monkeypatch.setattr(Refiner, "estimate", lambda self, *a: calls.append(1) or estimate(self, *a))
    kept = sim.static_error_estimate(u, f, refined=True)
    assert not calls
    fresh = build("nnwarp", setup, BuildOptions(net_dtype="float64", static=True))
    assert kept == pytest.approx(fresh.static_error_estimate(u, f, refined=True), rel=1e-12)
    sim.static_error_estimate(u.copy(), f, refined=True)  # another pose: measured
    assert len(calls) == 2

"""The dynamics fix (`nnwarp.sim.dynamics_fix`): it vanishes at rest (a static problem's
settled pose is unchanged), never adds energy to an undamped linear model, and reaches
NNWarp through the registry only; the default "auto" is "warp-energy-turn" on the CPU and
no fix on a device."""

from __future__ import annotations

import numpy as np
import pytest

from nnwarp.errors import ParameterError
from nnwarp.fem.loads import Gravity
from nnwarp.mesh.load import beam_like
from nnwarp.sim.dynamics_fix import (
    DEFAULT_FIX,
    DYNAMICS_FIX_CHOICES,
    DynamicsFix,
    kinetic_ratio,
    load_turn,
    resolve_fix,
)
from nnwarp.sim.registry import build
from nnwarp.sim.run import run_simulation
from nnwarp.sim.setup import Body, Setup, Stepping
from nnwarp.sim.simulator import BuildOptions
from nnwarp.sim.state import State


@pytest.fixture(scope="module")
def small_box():
    mesh, anchors = beam_like("box", (8, 2, 2))
    return mesh, anchors


def _setup(mesh, anchors, integrator="implicit-euler", dt=0.05, rayleigh=(3.0, 0.01)):
    body = Body(mesh, anchors, "neo-hookean", 2e3)
    return Setup(body, Stepping(integrator, dt, rayleigh, "tangent"), (Gravity((0, -9.81, 0)),))


def test_unknown_fix_and_bad_values_are_named():
    with pytest.raises(ParameterError, match="unknown dynamics fix 'bogus'"):
        DynamicsFix("bogus")
    with pytest.raises(ParameterError, match="inertia_gain"):
        DynamicsFix("warp-inertia", inertia_gain=2.0)
    with pytest.raises(ParameterError, match="max_ratio"):
        DynamicsFix("warp-inertia", max_ratio=0.5)
    with pytest.raises(ParameterError, match="damping_gain"):
        DynamicsFix("warp-energy", damping_gain=-1.0)
    with pytest.raises(ParameterError, match="turn_reference"):
        DynamicsFix("warp-energy-turn", turn_reference=0.0)
    with pytest.raises(ParameterError, match="free_damping_gain"):
        DynamicsFix("warp-energy-turn", free_damping_gain=-0.1)
    with pytest.raises(ParameterError, match="unknown dynamics fix 'auto'"):
        DynamicsFix("auto")  # a choice, resolved by DynamicsFix.of


def test_auto_is_the_default_fix_on_the_cpu_and_none_on_a_device():
    assert DEFAULT_FIX == "warp-energy-turn"
    assert "auto" in DYNAMICS_FIX_CHOICES
    assert resolve_fix("auto") == resolve_fix(None) == DEFAULT_FIX
    assert resolve_fix("auto", on_device=True) == "none"
    assert resolve_fix("Warp-Energy ", on_device=True) == "warp-energy"  # refused later
    assert DynamicsFix.of("auto", "rest") == DynamicsFix(DEFAULT_FIX, damping="rest")
    assert not DynamicsFix.of("auto", on_device=True).active
    assert BuildOptions().dynamics_fix == "auto"


def test_registry_sets_the_fix_on_nnwarp_only(small_box):
    setup = _setup(*small_box)
    options = BuildOptions(dynamics_fix="warp-inertia")
    nn = build("nnwarp", setup, options)
    assert nn.dynamics_fix == DynamicsFix("warp-inertia", damping="tangent")
    assert getattr(build("linear", setup, options), "dynamics_fix", None) is None
    assert build("modal", setup, options).dynamics_fix is None
    assert build("nnwarp", setup, BuildOptions(dynamics_fix="none")).dynamics_fix is None
    assert build("nnwarp", setup).dynamics_fix == DynamicsFix(DEFAULT_FIX, damping="tangent")
    assert build("modal", setup).dynamics_fix is None


def test_a_fix_by_name_is_refused_on_a_device_the_default_is_not(small_box):
    """The registry resolves "auto" to no fix before it hands NNWarp to a device; a fix
    asked for by name is refused there, before torch is needed."""
    setup = _setup(*small_box)
    with pytest.raises(ParameterError, match="runs on the numpy path only, not the torch one"):
        build("nnwarp", setup, BuildOptions(device="torch-cpu", dynamics_fix="warp-energy"))
    pytest.importorskip("torch")
    pytest.importorskip("cholespy")
    sim = build("nnwarp", setup, BuildOptions(device="torch-cpu"))
    assert sim.sim.dynamics_fix is None
    run_simulation(sim, setup.forces(), 3)


def test_load_turn_and_the_turn_exponent(small_box):
    """chi = 1 - f . R(a)^T f / f . f: 0 at rest, NaN without a load; the exponent p runs
    from 0.5 (no turn) to 1 (chi >= chi_ref), the damping gain is the loaded one under a
    load and ``free_damping_gain`` without one."""
    setup = _setup(*small_box)
    sim = build("nnwarp", setup)
    lin, f = sim.linear, setup.forces()
    zero = np.zeros_like(f)
    assert load_turn(lin, zero, f) == pytest.approx(0.0, abs=1e-12)
    assert np.isnan(load_turn(lin, zero, zero)) and np.isnan(load_turn(lin, zero, None))
    a = sim.linear.static_solve(f) * 3.0  # far round: the load is turned
    sim.warp(a)
    chi = load_turn(lin, a, f)
    assert 0.0 < chi < 2.0
    fix = DynamicsFix("warp-energy-turn")
    assert fix.exponent_and_gain(lin, zero, f) == (0.5, fix.damping_gain)
    assert fix.exponent_and_gain(lin, zero, zero) == (0.5, fix.free_damping_gain)
    p, d = fix.exponent_and_gain(lin, a, f)
    assert p == pytest.approx(0.5 + 0.5 * min(1.0, chi / fix.turn_reference) ** fix.turn_power)
    assert d == fix.damping_gain
    assert fix.turn_weight(10 * fix.turn_reference) == 1.0
    assert DynamicsFix("warp-energy").exponent_and_gain(lin, a, f) == (1.0, fix.damping_gain)


def test_kinetic_ratio_and_rest():
    M = np.eye(3)
    assert kinetic_ratio(M, np.array([2.0, 0, 0]), np.array([1.0, 0, 0])) == pytest.approx(4.0)
    assert np.isnan(kinetic_ratio(M, np.ones(3), np.zeros(3)))


@pytest.mark.parametrize(
    "fix", ["warp-inertia", "warp-energy", "warp-energy-sqrt", "warp-energy-turn", "auto"]
)
def test_static_pose_unchanged(small_box, fix):
    """Settled under heavy damping, the fixed and the plain NNWarp poses agree, and so do
    their equilibria: the fix acts on velocities and accelerations only ("rayleigh" is
    warp-inertia's damping part)."""
    setup = _setup(*small_box)
    forces = setup.forces()
    poses = {}
    for name in ("none", fix):
        sim = build("nnwarp", setup, BuildOptions(dynamics_fix=name))
        poses[name] = run_simulation(sim, forces, 800).state.u
        poses[name + " equilibrium"] = sim.equilibrium(forces)[0]
    np.testing.assert_allclose(poses[fix + " equilibrium"], poses["none equilibrium"])
    scale = np.linalg.norm(poses["none"])
    assert np.linalg.norm(poses[fix] - poses["none"]) <= 1e-5 * scale  # settling


def test_undamped_energy_does_not_grow(small_box):
    """Newmark, no damping: a load held for 20 frames, then 1,000 free frames; the linear
    model's energy 1/2 v^T M v + 1/2 a^T K a never exceeds its value after the release
    (to round-off) with the fix, which does act (the run differs from the plain one,
    whose energy is conserved). Step by step it may rise a little at a turning point,
    where the kinetic energy is too small to take the lagged force's work out of
    (`DynamicsFix.settle`): 1 of 1,000 steps here, by 0.04% of the energy."""
    mesh, anchors = small_box
    setup = _setup(mesh, anchors, "newmark", 1 / 30, (0.0, 0.0))
    load = setup.forces()
    zero = np.zeros_like(load)
    hold = 20

    def forces(k, state):
        return load if k < hold else zero

    runs = {}
    for fix in ("none", "warp-inertia"):
        sim = build("nnwarp", setup, BuildOptions(dynamics_fix=fix))
        lin = sim.linear
        r = lin.assembler.restrict
        energy = []

        def record(k, before, new, f, lin=lin, r=r, energy=energy):
            a, v = r(new.aux["u_linear"]), r(new.aux["v_linear"])
            energy.append(0.5 * v @ (lin.M_op @ v) + 0.5 * a @ (lin.K @ a))

        result = run_simulation(sim, forces, hold + 1000, after_step=record)
        runs[fix] = (np.asarray(energy), result.state.u)
    # Newmark's release step itself changes the energy (the trapezoidal rule averages the
    # load over the step), so the free run's energy is the one after it.
    energy, u_fixed = runs["warp-inertia"]
    free = energy[hold:]
    assert free.max() <= free[0] * (1 + 1e-9)
    assert free[-1] < free[0]
    plain, u_plain = runs["none"]
    assert np.abs(plain[hold:] - plain[hold]).max() <= 1e-9 * plain[hold]
    assert not np.allclose(u_fixed, u_plain)


@pytest.mark.parametrize("fix", ["warp-energy", "warp-energy-sqrt", "warp-energy-turn"])
def test_warp_energy_conserves_the_warped_energy_undamped(small_box, fix):
    """Newmark, no damping, a load held for 20 frames, then 1,000 free frames with
    "warp-energy": the energy it carries, T + 1/2 a^T K a (T the warped body's kinetic
    energy s^p K, ``aux["fix_T"]``), is conserved to round-off; the linear model's energy
    K + 1/2 a^T K a = T / s^p + ... never exceeds its value after the release and keeps
    coming back to it (no energy guard dissipates it: warp-inertia's loses 63%); the fix
    acts (s > 1 on some steps: the linear energy dips below the start)."""
    mesh, anchors = small_box
    setup = _setup(mesh, anchors, "newmark", 1 / 30, (0.0, 0.0))
    load = setup.forces()
    zero = np.zeros_like(load)
    hold = 20
    sim = build("nnwarp", setup, BuildOptions(dynamics_fix=fix))
    assert sim.dynamics_fix.mass_exponent == (1.0 if fix == "warp-energy" else 0.5)
    lin = sim.linear
    r = lin.assembler.restrict
    carried, linear = [], []

    def record(k, before, new, f):
        a, v = r(new.aux["u_linear"]), r(new.aux["v_linear"])
        strain = 0.5 * a @ (lin.K @ a)
        carried.append(float(new.aux["fix_T"]) + strain)
        linear.append(0.5 * v @ (lin.M_op @ v) + strain)

    run_simulation(sim, lambda k, state: load if k < hold else zero, hold + 1000, after_step=record)
    carried, linear = np.asarray(carried[hold:]), np.asarray(linear[hold:])
    assert np.abs(carried - carried[0]).max() <= 1e-9 * carried[0]
    assert linear.max() <= carried[0] * (1 + 1e-9)
    assert linear.min() < 0.99 * carried[0]  # it acts
    assert linear[-100:].max() > 0.99 * carried[0]  # and loses nothing over the run


def test_an_outside_change_of_the_linear_velocity_scales_the_carried_energy(small_box):
    """Contact (or anything between steps) that takes the linear velocity away takes the
    carried T with it: the next step puts no energy back (before, the kept T did, and a
    beam resting on another gained kinetic energy every step)."""
    setup = _setup(*small_box)
    forces = setup.forces()
    sim = build("nnwarp", setup)
    state = run_simulation(sim, forces, 30).state
    assert float(state.aux["fix_T"]) > 0
    zero = np.zeros_like(state.v)
    stopped = State(state.u, zero, state.acc, state.time, {**state.aux, "v_linear": zero})
    lin = sim.linear
    r = lin.assembler.restrict

    def kinetic(s):
        v = r(s.aux["v_linear"])
        return 0.5 * v @ (lin.M_op @ v)

    fixed = sim.step(stopped, forces)
    plain = build("nnwarp", setup, BuildOptions(dynamics_fix="none")).step(stopped, forces)
    np.testing.assert_allclose(fixed.aux["u_linear"], plain.aux["u_linear"])  # same solve
    assert kinetic(fixed) <= kinetic(plain) * (1 + 1e-12)


def test_the_rotated_load_is_reused_only_for_the_same_pose_and_forces(small_box):
    from nnwarp.nn.rotation import rotate_by_curl

    mesh, anchors = small_box
    sim = build("nnwarp", _setup(mesh, anchors))
    rng = np.random.default_rng(3)
    a = 0.05 * rng.standard_normal(mesh.X.shape)
    f = rng.standard_normal(mesh.X.shape)
    direct = rotate_by_curl(sim.frame.curl(a), f, transpose=True)
    writable = sim._rotate_forces(a, f)
    np.testing.assert_allclose(writable, direct, rtol=1e-12, atol=1e-14)
    assert sim._rotate_forces(a, f.copy()) is not writable  # an array one may edit: anew
    a *= -1.0  # (reused, the rotation was 6 % off)
    flipped = rotate_by_curl(sim.frame.curl(a), f, transpose=True)
    np.testing.assert_allclose(sim._rotate_forces(a, f), flipped, rtol=1e-12, atol=1e-14)
    a.flags.writeable = False  # a stepped state's array: the cache keys on it
    first = sim._rotate_forces(a, f)
    assert sim._rotate_forces(a, f.copy()) is first  # same pose, equal forces: reused
    assert not first.flags.writeable
    g = f + 1.0
    np.testing.assert_allclose(
        sim._rotate_forces(a, g), rotate_by_curl(sim.frame.curl(a), g, transpose=True), atol=1e-12
    )
    b = a.copy()  # equal values but another pose array: computed again
    assert sim._rotate_forces(b, f) is not first


def test_warp_energy_step_norms_include_a_low_rank_added_mass(small_box):
    """A lumped mass with a low-rank added mass (substructuring's rigid inertia) is a
    `DiagonalPlusLowRank`, which took the fix's lumped fast path: the first step of
    "warp-energy-turn" (the CPU default) raised TypeError ("'numpy.ndarray' object is not
    callable"), and the lumped sums would have left U C U^T out of the norms. Now they are
    the products with the step's mass (the added mass makes them 17-66 times the lumped
    ones here) and the body steps."""
    from conftest import random_low_rank_mass, random_net
    from nnwarp.sim.dynamics_fix import _step_norms
    from nnwarp.sim.nnwarp import NNWarpSimulator

    mesh, anchors = small_box
    tip = np.flatnonzero(mesh.X[:, 0] < mesh.X[:, 0].min() + 1e-9)  # the free end
    added = random_low_rank_mass(mesh.n_nodes, tip, 0)
    sim = NNWarpSimulator(mesh, anchors, random_net(0), added_mass=added)
    sim.dynamics_fix = DynamicsFix("warp-energy-turn")
    lin = sim.linear
    x = np.random.default_rng(3).normal(size=(6, mesh.n_nodes, 3))
    r, M = lin.assembler.restrict, lin.M_op
    lumped = lin.M.diagonal()
    pairs = (x[0] - x[1], x[2] - x[3], x[4], x[5])
    want = [float(r(y) @ (M @ r(y))) for y in pairs]
    without = [float(r(y) @ (lumped * r(y))) for y in pairs]
    np.testing.assert_allclose(_step_norms(lin)(*x), want, rtol=1e-12)
    assert min(w / o for w, o in zip(want, without, strict=True)) > 2.0
    f = Gravity((0, -9.81, 0)).nodal_forces(mesh.X, lin.body.node_volume)
    state = sim.init_state()
    for _ in range(4):
        state = sim.step(state, f)
    assert np.isfinite(state.u).all() and np.abs(state.u).max() > 0

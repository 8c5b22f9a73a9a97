"""Modal reduction of NNWarp's linear step: modes, full-basis equality, zero net, r->f."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import random_net
from nnwarp.errors import ParameterError
from nnwarp.fem.loads import Gravity
from nnwarp.mesh.anchors import anchors_where
from nnwarp.mesh.generate import box_beam
from nnwarp.sim.integrators import ImplicitEuler, Newmark
from nnwarp.sim.linear import LinearSimulator
from nnwarp.sim.nnwarp import NNWarpSimulator
from nnwarp.sim.reduced import (
    MODAL_KEYS,
    ReducedLinearSimulator,
    ReducedNNWarpSimulator,
    linear_modes,
)
from nnwarp.solvers.cholesky import Cholesky

KW = dict(young=1e3, poisson=0.3, density=1.0, rayleigh=(0.2, 0.005))


@pytest.fixture(scope="module")
def beam():
    mesh = box_beam(size=(6.0, 1.0, 0.7), resolution=(6, 2, 2))
    return mesh, anchors_where(mesh, "x > 2.9")


def loads(mesh, lin, steps: int, seed: int = 0) -> list[np.ndarray]:
    """Gravity plus a random, time-varying push: every mode gets excited."""
    rng = np.random.default_rng(seed)
    g = Gravity(density=3.0).nodal_forces(mesh.X, lin.body.node_volume)
    return [g + 0.2 * rng.normal(size=g.shape) for _ in range(steps)]


def run(sim, forces: list[np.ndarray]) -> list:
    state, out = sim.init_state(), []
    for f in forces:
        state = sim.step(state, f)
        out.append(state)
    return out


def rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


@pytest.mark.parametrize("lumped", [True, False])
def test_arpack_modes_are_m_orthonormal_eigenpairs_from_the_given_factor(beam, lumped):
    mesh, anchors = beam
    lin = LinearSimulator(mesh, anchors, lumped_mass=lumped, **KW)
    K, M = lin.K, lin.M_op
    calls = []
    chol = Cholesky(K.tocsc())

    def solve(b: np.ndarray) -> np.ndarray:
        calls.append(1)
        return chol.solve(b)

    r = 12
    lam, phi = linear_modes(K, M, r, factor=solve, method="arpack")
    assert calls, "the given factor must be the shift-invert operator"
    assert lam.shape == (r,) and phi.shape == (lin.assembler.n_free, r)
    np.testing.assert_allclose(phi.T @ (M @ phi), np.eye(r), atol=1e-10)
    residual = K @ phi - (M @ phi) * lam
    assert np.linalg.norm(residual) / np.linalg.norm(K @ phi) < 1e-8
    dense = np.linalg.eigvals(np.linalg.solve(M.toarray(), K.toarray())).real
    np.testing.assert_allclose(lam, np.sort(dense)[:r], rtol=1e-9)
    assert np.all(np.diff(lam) >= 0) and lam[0] > 0


def test_shifted_factor_gives_the_same_modes(beam):
    mesh, anchors = beam
    lin = LinearSimulator(mesh, anchors, integrator=ImplicitEuler(0.01), **KW)
    # The system matrix c_M M + c_C C + K = (1 + c_C beta) (K - sigma M): its factor is a
    # shift-invert operator too.
    cM, cC = lin.integrator.coefficients()
    alpha, beta = lin.rayleigh
    scale, sigma = 1 + cC * beta, -(cM + cC * alpha) / (1 + cC * beta)
    lam0, phi0 = linear_modes(lin.K, lin.M.diagonal(), 8, method="arpack")
    lam1, phi1 = linear_modes(
        lin.K,
        lin.M.diagonal(),
        8,
        factor=lambda b: scale * lin.factor.solve(b),
        sigma=sigma,
        method="arpack",
    )
    np.testing.assert_allclose(lam1, lam0, rtol=1e-10)
    np.testing.assert_allclose(phi1, phi0, atol=1e-8 * np.abs(phi0).max())


@pytest.mark.parametrize("lumped", [True, False])
@pytest.mark.parametrize("integrator", [ImplicitEuler(0.02), Newmark(0.02)])
def test_full_basis_reduced_step_equals_full_linear_step(beam, integrator, lumped):
    mesh, anchors = beam
    lin = LinearSimulator(mesh, anchors, integrator=integrator, lumped_mass=lumped, **KW)
    red = ReducedLinearSimulator(lin, lin.assembler.n_free)
    forces = loads(mesh, lin, 8)
    for a, b in zip(run(red, forces), run(lin, forces), strict=True):
        assert rel(a.u, b.u) < 1e-10
        assert rel(a.v, b.v) < 1e-10
        assert rel(a.acc, b.acc) < 1e-10
        assert a.time == pytest.approx(b.time)
    assert np.abs(b.u).max() > 1e-3  # a real deflection, not zeros compared
    assert red.potential_energy(a) == pytest.approx(lin.potential_energy(b), rel=1e-8)
    assert red.kinetic_energy(a) == pytest.approx(lin.kinetic_energy(b), rel=1e-8)


def test_error_decreases_as_r_grows(beam):
    mesh, anchors = beam
    lin = LinearSimulator(mesh, anchors, integrator=ImplicitEuler(0.02), **KW)
    forces = loads(mesh, lin, 6)
    ref = run(lin, forces)[-1].u
    n_free = lin.assembler.n_free
    errors = [rel(run(ReducedLinearSimulator(lin, r), forces)[-1].u, ref) for r in (2, 8, 32)]
    errors.append(rel(run(ReducedLinearSimulator(lin, n_free), forces)[-1].u, ref))
    assert all(e1 < e0 for e0, e1 in zip(errors, errors[1:], strict=False)), errors
    assert errors[0] > 1e-2 and errors[-1] < 1e-9, errors


def test_zero_net_reduced_nnwarp_is_the_force_rotated_reduced_linear_step(beam):
    mesh, anchors = beam
    kw = dict(integrator=ImplicitEuler(0.02), **KW)
    nn = ReducedNNWarpSimulator(mesh, anchors, random_net(0, zero_output=True), 10, **kw)
    lin = LinearSimulator(mesh, anchors, **kw)
    red = ReducedLinearSimulator(
        lin, 10, force_rotation=nn._rotate_forces, modes=(nn.reduced.eigenvalues, nn.reduced.modes)
    )
    forces = [Gravity(density=30.0).nodal_forces(mesh.X, lin.body.node_volume)] * 6
    for a, b in zip(run(nn, forces), run(red, forces), strict=True):
        np.testing.assert_allclose(a.u, a.aux["u_linear"], atol=1e-14)
        np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-12 * np.abs(b.u).max())
        for k in MODAL_KEYS:
            np.testing.assert_allclose(a.aux[k], b.aux[k], rtol=1e-12, atol=1e-14)
    assert np.abs(b.u).max() > 1e-2
    # the full-space system matrix, never solved, was never factorized
    assert nn.linear._factor is None and nn.linear.factor_seconds == 0.0
    # the force rotation acts: without it the reduced linear run differs
    plain = ReducedLinearSimulator(lin, 10, modes=(red.eigenvalues, red.modes))
    assert rel(run(plain, forces)[-1].u, b.u) > 1e-4


def test_full_basis_reduced_nnwarp_equals_nnwarp_and_resumes_its_state(beam):
    mesh, anchors = beam
    kw = dict(integrator=Newmark(0.02), **KW)
    net = random_net(1)
    full = NNWarpSimulator(mesh, anchors, net, **kw)
    nn = ReducedNNWarpSimulator(mesh, anchors, net, 3 * (mesh.n_nodes - len(anchors)), **kw)
    forces = [Gravity(density=30.0).nodal_forces(mesh.X, full.linear.body.node_volume)] * 5
    a, b = run(nn, forces), run(full, forces)
    assert rel(a[-1].u - a[-1].aux["u_linear"], b[-1].u - b[-1].aux["u_linear"]) < 1e-7
    for x, y in zip(a, b, strict=True):
        assert rel(x.u, y.u) < 1e-8
        assert rel(x.aux["v_linear"], y.aux["v_linear"]) < 1e-8
    # a full-space state (no modal keys) is projected onto the modes and continues
    resumed = nn.step(b[-1], forces[0])
    assert rel(resumed.u, full.step(b[-1], forces[0]).u) < 1e-8
    assert nn.steps == 6 and nn.timings["warp"] > 0
    parts = sum(nn.timings[k] for k in ("rotation", "project", "modal", "reconstruct"))
    assert nn.timings["solve"] == pytest.approx(parts)


def test_a_full_basis_reduced_run_under_newmark_starts_as_the_full_one(beam):
    """`run_simulation` starts a Newmark run with its consistent acceleration
    (`start_state`): the reduced simulators had none (linear) or set the nodal one the
    modal step never reads (NNWarp), so with every mode kept a run was 4.7 % off the full
    model after 20 frames."""
    from nnwarp.sim.run import run_simulation

    mesh, anchors = beam
    kw = dict(integrator=Newmark(0.02), **KW)
    lin = LinearSimulator(mesh, anchors, **kw)
    f = Gravity(density=3.0).nodal_forces(mesh.X, lin.body.node_volume)
    n_free = lin.assembler.n_free
    red = ReducedLinearSimulator(LinearSimulator(mesh, anchors, **kw), n_free)
    a, b = run_simulation(lin, f, 20).state, run_simulation(red, f, 20).state
    assert rel(b.u, a.u) < 1e-9 and rel(b.acc, a.acc) < 1e-9
    net = random_net(1)
    full = NNWarpSimulator(mesh, anchors, net, **kw)
    nn = ReducedNNWarpSimulator(mesh, anchors, net, n_free, **kw)
    a, b = run_simulation(full, f, 20).state, run_simulation(nn, f, 20).state
    assert rel(b.u, a.u) < 1e-9 and rel(b.aux["acc_linear"], a.aux["acc_linear"]) < 1e-9


def test_bad_parameters_are_named(beam):
    mesh, anchors = beam
    lin = LinearSimulator(mesh, anchors, **KW)
    n_free = lin.assembler.n_free
    with pytest.raises(ParameterError, match="r must be"):
        linear_modes(lin.K, lin.M_op, 0)
    with pytest.raises(ParameterError, match="r must be"):
        ReducedLinearSimulator(lin, n_free + 1)
    with pytest.raises(ParameterError, match="M_free"):
        linear_modes(lin.K, np.ones(3), 4)
    with pytest.raises(ParameterError, match="method"):
        linear_modes(lin.K, lin.M_op, 4, method="lanczos")
    lam, phi = linear_modes(lin.K, lin.M_op, 4)
    with pytest.raises(ParameterError, match="modes must be"):
        ReducedLinearSimulator(lin, 5, modes=(lam, phi))
    red = ReducedLinearSimulator(lin, 4, modes=(lam, phi))
    bad = red.init_state()
    bad.aux["q"] = np.zeros(3)
    with pytest.raises(ParameterError, match="aux"):
        red.step(bad, np.zeros((mesh.n_nodes, 3)))


def test_what_the_modal_step_cannot_honour_is_refused(beam):
    """A prescribed motion and a refinement were accepted and silently ignored: the
    moving end stayed at rest (110 % off full-space NNWarp), and refined states equalled
    unrefined ones to 6e-16."""
    from nnwarp.fem.materials import NeoHookean
    from nnwarp.sim.prescribed import Motion, Prescribed
    from nnwarp.sim.setup import Body, Setup

    mesh, anchors = beam
    tip = np.flatnonzero(mesh.X[:, 0] == mesh.X[:, 0].min())
    moving = (Prescribed(tip, Motion(translation=(0.0, 0.5, 0.0), ramp=0.1)),)
    model = Setup(Body(mesh, anchors, prescribed=moving)).linear_model()
    assert model["prescribed"] is not None
    with pytest.raises(ParameterError, match="does not move prescribed nodes"):
        ReducedNNWarpSimulator(mesh, anchors, random_net(0), 6, **model)
    with pytest.raises(ParameterError, match="does not move prescribed nodes"):
        ReducedLinearSimulator(LinearSimulator(mesh, anchors, **model), 6)
    with pytest.raises(ParameterError, match="steps unrefined"):
        ReducedNNWarpSimulator(
            mesh, anchors, random_net(0), 6, refine=3, material=NeoHookean(1e3, 0.3), **KW
        )

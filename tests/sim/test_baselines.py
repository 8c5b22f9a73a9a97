"""Warping baselines: modal warping, rotation-strain warping, co-rotational linear FEM."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from nnwarp.fem.loads import Gravity
from nnwarp.mesh.anchors import anchors_where
from nnwarp.mesh.generate import box_beam
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.nn.rotation import GradientOperator, skew
from nnwarp.sim.baselines import (
    ModalWarpingSimulator,
    PoissonReconstruction,
    RotationStrainWarpingSimulator,
    modal_warp,
    modal_warp_matrices,
    rotation_strain_gradients,
)
from nnwarp.sim.corotational import CorotationalLinearSimulator, polar_rotations
from nnwarp.sim.integrators import ImplicitEuler
from nnwarp.sim.linear import LinearSimulator
from nnwarp.solvers.newton import NewtonOptions

KW = dict(young=1e3, poisson=0.3, integrator=ImplicitEuler(0.02), rayleigh=(1.0, 0.01))


@pytest.fixture(scope="module")
def beam():
    mesh = box_beam(size=(6.0, 1.0, 1.0), resolution=(12, 2, 2))
    return mesh, anchors_where(mesh, "x > 2.9")


def run(sim, forces, steps=4):
    state = sim.init_state()
    for _ in range(steps):
        state = sim.step(state, forces)
    return state


def stretch_field(mesh: TetMesh, s: float = 0.05) -> np.ndarray:
    """u = s (x - 3) e_x: symmetric gradient, zero curl, zero on the x = 3 anchors."""
    u = np.zeros_like(mesh.X)
    u[:, 0] = s * (mesh.X[:, 0] - 3.0)
    return u


@pytest.mark.parametrize("angle", [0.0, 1e-5, 1e-3 * 0.999, 1e-3 * 1.001, 0.3, 2.0])
def test_modal_matrix_is_the_integral_of_the_rotation(angle):
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    w = angle * axis
    t = np.linspace(0.0, 1.0, 201)
    # Simpson's rule on exp(t K): error ~ 1e-11 for angles up to 2.
    vals = Rotation.from_rotvec(t[:, None] * w[None, :]).as_matrix()  # exp(t [w]_x)
    weights = np.ones_like(t)
    weights[1:-1:2], weights[2:-1:2] = 4.0, 2.0
    ref = np.einsum("t,tij->ij", weights, vals) * (t[1] - t[0]) / 3.0
    np.testing.assert_allclose(modal_warp_matrices(w[None])[0], ref, atol=1e-10)


def test_modal_warp_of_vectors_matches_matrices():
    rng = np.random.default_rng(1)
    w = rng.normal(size=(50, 3)) * np.logspace(-6, 0.5, 50)[:, None]
    a = rng.normal(size=(50, 3))
    ref = np.einsum("nij,nj->ni", modal_warp_matrices(w), a)
    np.testing.assert_allclose(modal_warp(w, a), ref, atol=1e-14)


def test_warps_are_identity_without_curl(beam):
    mesh, anchors = beam
    a = stretch_field(mesh)
    sims = [
        ModalWarpingSimulator(mesh, anchors, **KW),
        RotationStrainWarpingSimulator(mesh, anchors, **KW),
    ]
    for sim in sims:
        np.testing.assert_allclose(sim.warp(a), a, atol=1e-12)


def test_warps_are_identity_for_a_translation(beam):
    mesh, anchors = beam
    c = np.array([0.1, -0.2, 0.05])
    a = np.broadcast_to(c, mesh.X.shape).copy()
    grad = GradientOperator.from_mesh(mesh)
    np.testing.assert_allclose(modal_warp(grad.curl(a), a), a, atol=1e-12)
    rec = PoissonReconstruction(mesh, anchors)
    G = rotation_strain_gradients(grad.gradients(a))
    np.testing.assert_allclose(rec.reconstruct(G, a[rec.anchors]), a, atol=1e-12)


def test_modal_warp_of_an_infinitesimal_rotation(beam):
    mesh, anchors = beam
    w0 = np.array([0.0, 0.0, 0.4])
    a = np.cross(w0, mesh.X)
    sim = ModalWarpingSimulator(mesh, anchors, **KW)
    np.testing.assert_allclose(sim.gradient.curl(a), np.broadcast_to(w0, a.shape), atol=1e-12)
    ref = np.einsum("ij,nj->ni", modal_warp_matrices(w0[None])[0], a)
    ref[anchors] = a[anchors]  # the fixed DOFs keep the linear values
    u = sim.warp(a)
    np.testing.assert_allclose(u, ref, atol=1e-12)
    # The warp bends a rotation's straight-line path onto the arc: |u_i| shrinks.
    free = np.setdiff1d(np.arange(mesh.n_nodes), anchors)
    assert np.all(np.linalg.norm(u[free], axis=1) <= np.linalg.norm(a[free], axis=1) + 1e-14)


def test_poisson_reconstruction_recovers_an_affine_field(beam):
    mesh, anchors = beam
    rng = np.random.default_rng(2)
    A = rng.normal(scale=0.2, size=(3, 3))
    u = mesh.X @ A.T + np.array([0.3, 0.0, -0.1])
    rec = PoissonReconstruction(mesh, anchors)
    G = np.broadcast_to(A, (mesh.n_nodes, 3, 3))
    np.testing.assert_allclose(rec.reconstruct(G, u[rec.anchors]), u, atol=1e-11)
    # Anchors at zero: an affine field vanishing on x = 3.
    s = stretch_field(mesh) + np.outer(mesh.X[:, 0] - 3.0, [0.0, 0.02, -0.01])
    Gs = GradientOperator.from_mesh(mesh).gradients(s)
    np.testing.assert_allclose(rec.reconstruct(Gs), s, atol=1e-11)


def test_rotation_strain_of_a_pure_rotation_gradient():
    w = np.array([[0.0, 0.0, 0.7]])
    G = skew(w)
    R = expm(G[0])
    np.testing.assert_allclose(rotation_strain_gradients(G)[0], R - np.eye(3), atol=1e-14)


def test_warped_simulators_carry_the_linear_state(beam):
    mesh, anchors = beam
    f = Gravity(density=2.0).nodal_forces(mesh.X, mesh.X[:, 0] * 0 + 0.01)
    lin = run(LinearSimulator(mesh, anchors, **KW), f)
    for cls in (ModalWarpingSimulator, RotationStrainWarpingSimulator):
        sim = cls(mesh, anchors, **KW)
        s = run(sim, f)
        np.testing.assert_allclose(s.aux["u_linear"], lin.u, atol=1e-14)
        np.testing.assert_allclose(s.u, sim.warp(lin.u), atol=1e-14)
        assert np.abs(s.u[anchors]).max() == 0.0
        assert sim.steps == 4 and sim.timings["warp"] > 0


def test_polar_rotations_are_proper():
    rng = np.random.default_rng(3)
    F = np.eye(3) + rng.normal(scale=0.5, size=(40, 3, 3))
    F[:5] *= -1.0  # inverted
    R = polar_rotations(F)
    np.testing.assert_allclose(
        R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    ok = np.linalg.det(F) > 0
    S = np.swapaxes(R[ok], 1, 2) @ F[ok]
    np.testing.assert_allclose(S, np.swapaxes(S, 1, 2), atol=1e-12)


def test_corotational_matches_linear_for_small_loads(beam):
    mesh, anchors = beam
    lin = LinearSimulator(mesh, anchors, **KW)
    cor = CorotationalLinearSimulator(mesh, anchors, **KW)
    f = Gravity(density=1e-4).nodal_forces(mesh.X, lin.body.node_volume)
    gaps = []
    for s in (1.0, 2.0):  # the gap is the rotations' first-order effect: it doubles
        a, b = run(lin, s * f), run(cor, s * f)
        assert np.abs(a.u).max() > 1e-6
        gaps.append(np.abs(b.u - a.u).max() / np.abs(a.u).max())
    # measured: 1.43e-7 and 2.87e-7 of max |u| (3.8e-6 and 7.7e-6)
    assert gaps[0] < 1e-6
    assert 1.8 < gaps[1] / gaps[0] < 2.2


def test_corotational_forces_vanish_for_a_rigid_rotation(beam):
    mesh, anchors = beam
    cor = CorotationalLinearSimulator(mesh, anchors, **KW)
    Q = Rotation.from_rotvec([0.4, -1.1, 0.7]).as_matrix()
    u = mesh.X @ Q.T - mesh.X
    assert np.abs(cor.internal_forces(u)).max() < 1e-10


def test_corotational_is_rotation_invariant(beam):
    mesh, anchors = beam
    Q = Rotation.from_rotvec([0.3, 0.9, -0.5]).as_matrix()
    rotated = TetMesh(mesh.X @ Q.T, mesh.tets)
    g = np.array([0.0, -9.81, 0.0])
    big = dict(KW, young=2e4, integrator=ImplicitEuler(0.1), rayleigh=(2.0, 0.0))
    a = CorotationalLinearSimulator(mesh, anchors, **big)
    b = CorotationalLinearSimulator(rotated, anchors, **big)
    fa = Gravity(g=tuple(g)).nodal_forces(mesh.X, a.body.node_volume)
    fb = Gravity(g=tuple(Q @ g)).nodal_forces(rotated.X, b.body.node_volume)
    sa, sb = run(a, fa, 15), run(b, fb, 15)
    assert np.abs(sa.u).max() > 0.3  # large deformation: rotations matter
    np.testing.assert_allclose(sb.u, sa.u @ Q.T, atol=1e-9 * np.abs(sa.u).max())
    # ... while linear elasticity under such a load stretches visibly.
    lin = run(LinearSimulator(mesh, anchors, **big), fa, 15)
    assert np.abs(lin.u - sa.u).max() > 0.02 * np.abs(sa.u).max()


def test_corotational_static_solve_balances_the_warped_forces(beam):
    """The static pose of co-rotational FEM (found by the co-rotational material's Newton
    solve) zeroes the simulator's own warped forces f - sum_e Rb K_e (Rb^T x - X)
    (measured 6e-13 of |f|; asserted 1e-8) at a load bending the 6-long beam by 5.2,
    where linear elasticity is 99% off; and heavily damped dynamics settle there (1e-13
    measured)."""
    mesh, anchors = beam
    cor = CorotationalLinearSimulator(mesh, anchors, **KW)
    f = Gravity().nodal_forces(mesh.X, cor.body.node_volume)
    u = cor.static_solve(f, NewtonOptions(rtol=1e-11))
    asm = cor.assembler
    residual = np.linalg.norm(asm.restrict(f - cor.internal_forces(u)))
    assert residual < 1e-8 * np.linalg.norm(asm.restrict(f))
    assert np.abs(u).max() > 2.0
    lin = LinearSimulator(mesh, anchors, **KW).static_solve(f)
    assert np.linalg.norm(lin - u) > 0.2 * np.linalg.norm(u)
    slow = CorotationalLinearSimulator(
        mesh, anchors, **dict(KW, integrator=ImplicitEuler(0.5), rayleigh=(4.0, 0))
    )
    settled = run(slow, f, 120).u
    np.testing.assert_allclose(settled, u, rtol=0, atol=1e-9 * np.abs(u).max())


@pytest.mark.parametrize(
    ("simulator", "message"),
    [
        ("CorotationalLinearSimulator", "does not move prescribed nodes"),
        ("RotationStrainWarpingSimulator", "rotation-strain .* does not move prescribed nodes"),
    ],
)
def test_simulators_that_cannot_move_prescribed_nodes_refuse_them(beam, simulator, message):
    """Passed to the constructor directly (the registry refuses it), a prescribed motion
    was accepted: the co-rotational nodes never moved, and rotation-strain's
    reconstruction held them at zero (an end pulled by 0.5 read u_x = 0.0 after 30
    steps, its own linear state 0.5), without a word."""
    from nnwarp.errors import ParameterError
    from nnwarp.sim.prescribed import Motion, Prescribed
    from nnwarp.sim.setup import Body, Setup

    mesh, anchors = beam
    tip = np.flatnonzero(mesh.X[:, 0] == mesh.X[:, 0].min())
    moving = (Prescribed(tip, Motion(translation=(0.5, 0.0, 0.0), ramp=0.1)),)
    model = Setup(Body(mesh, anchors, prescribed=moving)).linear_model()
    cls = {c.__name__: c for c in (CorotationalLinearSimulator, RotationStrainWarpingSimulator)}
    with pytest.raises(ParameterError, match=message):
        cls[simulator](mesh, anchors, **model)


def test_corotational_consistent_acceleration_uses_its_own_forces_and_damping(beam):
    """Newmark's start M a = f - f_int(u) - C(u) v at a co-rotational pose: the
    simulator's own warped forces and, under "tangent", its warped-stiffness damping.
    It took the linear K u and the rest damping: 9962 m/s^2 at its own static
    equilibrium at rest (g = 9.81), and with a velocity 1210 x ("rest") and 200 x
    ("tangent") off the acceleration of a 1e-6 s implicit-Euler step from the same
    state (measured now: 6e-4 and 2e-4 of it, the step's O(dt) gap)."""
    from nnwarp.sim.integrators import Newmark
    from nnwarp.sim.state import State

    mesh, anchors = beam
    cor = CorotationalLinearSimulator(mesh, anchors, **dict(KW, integrator=Newmark(0.02)))
    f = Gravity().nodal_forces(mesh.X, cor.body.node_volume)
    u = cor.static_solve(f, NewtonOptions(rtol=1e-11))
    assert np.abs(u).max() > 2.0  # bent far: K u is far from the warped forces
    zero = np.zeros_like(u)
    at_rest = cor.with_consistent_acceleration(State(u, zero, zero), f).acc
    assert np.abs(at_rest).max() < 1e-8  # measured 1.6e-11
    asm = cor.assembler
    v = asm.expand(asm.restrict(np.cross([0.0, 0.0, 0.3], mesh.X - [3.0, 0.0, 0.0])))
    for damping in ("rest", "tangent"):
        sim = CorotationalLinearSimulator(mesh, anchors, **dict(KW, damping=damping))
        start = sim.with_consistent_acceleration(State(u, v, zero), f).acc
        tiny = CorotationalLinearSimulator(
            mesh, anchors, **dict(KW, integrator=ImplicitEuler(1e-6), damping=damping)
        )
        stepped = tiny.step(State(u, v, zero), f).acc
        assert np.abs(start - stepped).max() < 5e-3 * np.abs(stepped).max()

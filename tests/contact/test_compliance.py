"""Contact through the step's compliance: a cube at rest on a floor stands in the static
Signorini equilibrium, the floor carries its weight, Coulomb friction sticks and slides at
the right coefficient, the resting energy does not grow, and the Delassus blocks are
A^-1's."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nnwarp.contact.colliders import Plane
from nnwarp.contact.compliance import StepCompliance, _gauss_seidel, contact_frames
from nnwarp.contact.measure import static_on_floor
from nnwarp.contact.simulator import ContactSimulator
from nnwarp.errors import ParameterError
from nnwarp.fem.loads import Gravity
from nnwarp.mesh.generate import box_beam
from nnwarp.sim.registry import build
from nnwarp.sim.run import run_simulation
from nnwarp.sim.setup import Body, Setup, Stepping

SIDE = 0.2
YOUNG, DENSITY = 1e5, 1000.0
G = 9.81


def _cube(cells: int = 2, gravity=(0.0, -G, 0.0), alpha: float = 4.0) -> Setup:
    """A free cube standing on y = 0 (its base touches the floor at rest), Rayleigh
    damping (alpha, 0.01)."""
    mesh = box_beam((SIDE,) * 3, (cells,) * 3, (0.0, SIDE / 2, 0.0))
    body = Body(mesh, np.zeros(0, np.int64), young=YOUNG, density=DENSITY)
    return Setup(body, Stepping(dt=0.01, rayleigh=(alpha, 0.01)), (Gravity(gravity),))


def _static_sag(setup: Setup) -> np.ndarray:
    """(n,3) the static Signorini pose of the cube with its whole base on the floor."""
    return static_on_floor(setup, np.flatnonzero(setup.mesh.X[:, 1] < 1e-9))


@pytest.mark.parametrize("method", ["linear", "corotational"])
@pytest.mark.parametrize("cells", [2, 4])
def test_a_cube_at_rest_stands_in_the_static_equilibrium(method, cells):
    """The node projection sagged 5.3 x (2^3 cells) and 9.1 x (4^3) the static sag."""
    setup = _cube(cells)
    floor = Plane([0.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    sim = ContactSimulator(build(method, setup), [floor])
    r = run_simulation(sim, setup.forces(), 300)
    top = setup.mesh.X[:, 1] > SIDE - 1e-9
    sag = r.state.u[top, 1].mean()
    assert sag == pytest.approx(_static_sag(setup)[top, 1].mean(), rel=1e-3)
    assert (setup.mesh.X + r.state.u)[:, 1].min() >= -1e-12
    # the floor carries the weight, no more
    weight = DENSITY * SIDE**3 * G
    assert sim.compliant.forces.sum(axis=0) == pytest.approx([0.0, weight, 0.0], abs=1e-6 * weight)
    projected = ContactSimulator(build(method, setup), [floor], response="projection")
    old = run_simulation(projected, setup.forces(), 300).state.u[top, 1].mean()
    assert old < 4.0 * sag  # what the node projection gave: several times too deep


def test_full_fem_cube_settles_at_its_own_static_sag():
    """Full FEM's correction goes through the Hessian of its step at the step's end pose:
    its cube rests 0.16 % from its own nonlinear static Signorini sag (second order in
    the step's fall). Through its Newton's lagged factor (the rest matrix's) it was 0.63 %
    off, and the node projection crushed the cube to half its height (39 x)."""
    setup = _cube(2)
    sim = ContactSimulator(build("full", setup), [Plane([0.0, 0.0, 0.0], [0.0, 1.0, 0.0])])
    r = run_simulation(sim, setup.forces(), 300)
    top = setup.mesh.X[:, 1] > SIDE - 1e-9
    base = np.flatnonzero(setup.mesh.X[:, 1] < 1e-9)
    static = static_on_floor(setup, base, method="full")[top, 1].mean()
    assert r.state.u[top, 1].mean() == pytest.approx(static, rel=3e-3)
    assert r.kinetic_energy[-1] < 1e-12


def test_the_resting_energy_does_not_grow():
    """A cube set on the floor loses energy to its damping and never gains any (the
    node projection raised kinetic + elastic - f . u from 0 to +3.3 J)."""
    setup = _cube(2)
    sim = ContactSimulator(build("linear", setup), [Plane([0.0, 0.0, 0.0], [0.0, 1.0, 0.0])])
    f = setup.forces()
    state, energy = sim.init_state(), []
    for _ in range(200):
        state = sim.step(state, f)
        energy.append(
            sim.kinetic_energy(state) + sim.potential_energy(state) - float(np.sum(f * state.u))
        )
    assert max(energy) <= 1e-9
    assert energy[-1] < 0.0  # it settled lower than it started: the sag's energy


@pytest.mark.parametrize("friction", [0.7, 0.3])
def test_coulomb_friction_sticks_and_slides_at_its_coefficient(friction):
    """A cube on a 30 degree slope (gravity turned instead of the floor): it sticks for
    mu > tan 30 = 0.577 and slides at g (sin 30 - mu cos 30) below (the node projection
    slid 4 cm at mu = 0.7 under linear elasticity). No mass damping: alpha M v would
    drag the sliding cube like air."""
    slope = math.radians(30.0)
    setup = _cube(2, (G * math.sin(slope), -G * math.cos(slope), 0.0), alpha=0.0)
    floor = Plane([0.0, 0.0, 0.0], [0.0, 1.0, 0.0], friction=friction)
    sim = ContactSimulator(build("linear", setup), [floor])
    f = setup.forces()
    base = setup.mesh.X[:, 1] < 1e-9
    state, x, x_base = sim.init_state(), [], []
    for _ in range(100):
        state = sim.step(state, f)
        x.append(state.u[:, 0].mean())
        x_base.append(state.u[base, 0].mean())
    if friction > math.tan(slope):
        # the base stops within the first steps (0.56 mm, the load's onset) and stays; the
        # cube leans on it by its elastic shear (2.8 mm)
        assert abs(x_base[-1]) < 5e-3 * SIDE
        assert abs(x_base[-1] - x_base[49]) < 5e-5 * SIDE  # a wobble of 2e-6
    else:
        t1, t2 = 0.5, 1.0  # from the displacement's growth between two times
        a = 2 * (x[99] - x[49]) / (t2**2 - t1**2)
        assert a == pytest.approx(G * (math.sin(slope) - friction * math.cos(slope)), rel=0.03)


def test_the_compliance_blocks_are_those_of_the_inverse():
    setup = _cube(2)
    sim = build("linear", setup)
    A = sim.system.toarray()
    inverse = np.linalg.inv(A)
    free = sim.assembler.free_dofs
    blocks = StepCompliance(lambda b: np.linalg.solve(A, b), free, setup.mesh.n_nodes)
    where = np.full(3 * setup.mesh.n_nodes, -1)
    where[free] = np.arange(free.size)

    def dofs(nodes):
        return where[(3 * np.array(nodes)[:, None] + np.arange(3)).ravel()]

    nodes = np.array([7, 3, 7])  # a node in two colliders repeats
    np.testing.assert_allclose(blocks.block(nodes), inverse[np.ix_(dofs(nodes), dofs(nodes))])
    forces = np.array([[0.0, 1.0, 0.0], [2.0, 0.0, -1.0], [0.5, 0.5, 0.5]])
    for on, push in ((nodes, forces), (np.array([11, 3]), forces[:2])):  # product, solve
        du = blocks.displacement(on, push)
        np.testing.assert_allclose(du.reshape(-1)[free], inverse[:, dofs(on)] @ push.ravel())


def test_gauss_seidel_solves_the_frictionless_contact_conditions():
    """On a random SPD Delassus operator the normal forces meet r >= 0, g = b + W r >= 0
    and r g = 0 (the linear complementarity problem), within the tolerance."""
    rng = np.random.default_rng(3)
    c = 6
    B = rng.normal(size=(3 * c, 3 * c))
    W = B @ B.T + 3 * c * np.eye(3 * c)
    b = np.zeros(3 * c)
    b[0::3] = rng.normal(size=c)  # some gaps closed (b < 0), some open
    r = np.zeros(3 * c)
    sweeps = _gauss_seidel(W, b, np.zeros(c), r, 1e-13, 10000)
    assert sweeps <= 10000
    g = b + W @ r
    assert r[0::3].min() >= 0
    assert g[0::3].min() >= -1e-10
    np.testing.assert_allclose(r[0::3] * g[0::3], 0.0, atol=1e-10)
    assert np.all(r[1::3] == 0) and np.all(r[2::3] == 0)  # no friction, no tangential force


def test_contact_frames_are_orthonormal_with_the_normal_first():
    n = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.6, 0.0, 0.8], [0.0, 0.0, -1.0]])
    R = contact_frames(n)
    np.testing.assert_allclose(R[:, :, 0], n)
    eye = np.broadcast_to(np.eye(3), R.shape)
    np.testing.assert_allclose(np.einsum("cji,cjk->cik", R, R), eye, atol=1e-15)


def test_an_unknown_response_is_refused():
    setup = _cube(2)
    with pytest.raises(ParameterError, match="response must be one of"):
        ContactSimulator(build("linear", setup), [Plane([0, 0, 0], [0, 1, 0])], response="ipc")


@pytest.mark.parametrize("method", ["linear", "nnwarp"])
def test_a_linear_step_keeps_its_stiffness_product_through_a_correction(method):
    """After an exact compliance correction the linear step is told of the forces
    (`LinearSimulator.adopt_correction`), so its next step reuses K u (and its compiled
    path) instead of a fresh product; the run is the same to round-off."""
    from nnwarp.mesh.load import load_mesh

    mesh, anchors = load_mesh("beam", None, (12, 2, 2))
    setup = Setup(Body(mesh, anchors, young=2e3))
    poses = []
    for adopt in (True, False):
        sim = ContactSimulator(
            build(method, setup), [Plane([0.0, -1.3, 0.0], [0.0, 1.0, 0.0], friction=0.5)]
        )
        linear = getattr(sim.sim, "linear", sim.sim)
        if not adopt:
            linear.adopt_correction = lambda *args: None
        f, state, kept = setup.forces(), sim.init_state(), []
        for _ in range(150):
            state = sim.step(state, f)
            if sim.last.active:
                key = state.aux["u_linear"] if method == "nnwarp" else state.u
                kept.append(linear._stiffness_cache[0] is key)
        assert len(kept) > 50 and all(kept) == adopt and any(kept) == adopt
        poses.append(state.u)
    np.testing.assert_allclose(poses[0], poses[1], rtol=0, atol=1e-12 * np.abs(poses[1]).max())


def test_a_beam_at_rest_on_a_frictionless_plane_is_the_static_signorini_solution():
    """The soft beam (anchored at one end) sags onto a frictionless plane and settles in
    the linear static Signorini solution, computed here apart from the library's solver:
    the complementarity problem min 1/2 r^T W r + g^T r, r >= 0, on K's compliance over
    every boundary node (W = P K^-1 P^T), by scipy's NNLS on W's Cholesky factor. The node
    projection's floor carried 2.6 x the static reaction on the shipped scene."""
    from scipy.optimize import nnls

    from nnwarp.mesh.load import load_mesh

    mesh, anchors = load_mesh("beam", None, (12, 2, 2))
    setup = Setup(Body(mesh, anchors, young=2e3))
    floor = -1.3
    sim = ContactSimulator(build("linear", setup), [Plane([0.0, floor, 0.0], [0.0, 1.0, 0.0])])
    r = run_simulation(sim, setup.forces(), 1500)  # frictionless, it settles slowly
    assert r.kinetic_energy[-1] < 1e-12
    linear, asm = sim.sim, sim.sim.assembler
    K = linear.K.toarray()
    where = np.full(3 * mesh.n_nodes, -1)
    where[asm.free_dofs] = np.arange(asm.free_dofs.size)
    rows = where[3 * sim.response.nodes + 1]  # the candidates' y rows
    u0 = np.linalg.solve(K, asm.restrict(setup.forces()))
    Z = np.linalg.solve(K, np.eye(K.shape[0])[:, rows])  # K^-1 P^T
    W = Z[rows]
    gap = mesh.X[sim.response.nodes, 1] + u0[rows] - floor
    L = np.linalg.cholesky(0.5 * (W + W.T))
    reaction, _ = nnls(L.T, -np.linalg.solve(L, gap), maxiter=10 * len(rows))
    static = asm.expand(u0 + Z @ reaction)
    assert sim.compliant.forces[:, 1].sum() == pytest.approx(reaction.sum(), rel=1e-6)
    np.testing.assert_allclose(r.state.u, static, atol=1e-7 * np.abs(static).max())


@pytest.mark.parametrize("sweeps", [1, 8])
def test_a_correction_that_pushes_nodes_into_another_collider_takes_them_in(monkeypatch, sweeps):
    """A cube whose base ended a step 1 mm into the floor, under a ceiling that leaves it
    1e-9 m of room: the push out of the floor lifts its top into the ceiling, whose nodes
    join the contacts; with
    the rounds spent (one), the node projection takes what is left (the last round's new
    contacts did not line up with the forces: ValueError)."""
    import nnwarp.contact.compliance as compliance

    monkeypatch.setattr(compliance, "SWEEPS", sweeps)
    setup = _cube(2)
    floor = Plane([0.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    ceiling = Plane([0.0, SIDE + 1e-9, 0.0], [0.0, -1.0, 0.0])
    sim = ContactSimulator(build("linear", setup), [floor, ceiling])
    X = setup.mesh.X
    x1 = X.copy()
    x1[X[:, 1] < 1e-9, 1] -= 1e-3  # the base sank, the top did not move
    delta, report = sim.compliant.correct(x1, x1 - X)
    y = (x1 + delta)[:, 1]
    assert report.active and y.min() >= -1e-12 and y.max() <= SIDE + 1e-9 + 1e-12
    if sweeps > 1:  # squeezed between the two: both carry it
        assert sim.compliant.forces[:, 1].max() > 0 > sim.compliant.forces[:, 1].min()

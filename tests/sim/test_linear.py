"""Linear simulator: beam-theory convergence, energy behaviour of the integrators,
factor-once solves, force fields."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse.linalg as spla

from nnwarp.errors import ParameterError
from nnwarp.fem.loads import CircularField, DirectionalField, Gravity, PointForces
from nnwarp.mesh.generate import box_beam
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.sim.integrators import ImplicitEuler, Newmark
from nnwarp.sim.linear import LinearSimulator


def clamped(mesh):
    return np.flatnonzero(mesh.X[:, 0] <= mesh.X[:, 0].min() + 1e-9)


def tip_load(mesh, total):
    """Nodal forces of a uniform traction on the free end face, total force `total` (3,)."""
    x_end = mesh.X[:, 0].max()
    faces = mesh.boundary_faces
    on_end = np.all(mesh.X[faces, 0] >= x_end - 1e-9, axis=1)
    tri = mesh.X[faces[on_end]]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    w = np.zeros(mesh.n_nodes)
    np.add.at(w, faces[on_end].ravel(), np.repeat(area / 3.0, 3))
    return np.outer(w / w.sum(), total), w > 0


def test_cantilever_tip_deflection_converges_to_beam_theory():
    """Timoshenko cantilever, end shear load P: d = P L^3 / (3 E I) + P L / (k G A).

    nu = 0 so the clamped end adds no Poisson constraint; k = 5/6 (rectangle).
    Linear tets converge in displacement like h^2 (Ciarlet, The FEM for Elliptic Problems);
    measured here: 27%, 18%, 8.7%, 5.1% at k = 3, 4, 6, 8.
    """
    L, h, E, P = 10.0, 1.0, 1.0e4, 1.0
    I_, A, G = h**4 / 12.0, h * h, E / 2.0
    exact = P * L**3 / (3 * E * I_) + P * L / (5.0 / 6.0 * G * A)
    sizes, errors = [], []
    for k in (3, 4, 6, 8):
        mesh = box_beam(size=(L, h, h), resolution=(10 * k, k, k), center=(L / 2, 0, 0))
        sim = LinearSimulator(mesh, clamped(mesh), young=E, poisson=0.0)
        f, end = tip_load(mesh, np.array([0.0, -P, 0.0]))
        u = sim.static_solve(f)
        tip = -u[end, 1].mean()
        sizes.append(1.0 / k)
        errors.append(abs(tip - exact) / exact)
    rate = np.polyfit(np.log(sizes), np.log(errors), 1)[0]
    # linear tets lock in bending, so coarse meshes sit before the asymptotic h^2 regime
    assert rate > 1.6, (rate, errors)
    assert errors[-1] < 0.06, errors
    assert all(e1 < e0 for e0, e1 in zip(errors, errors[1:], strict=False))


@pytest.fixture(scope="module")
def beam():
    return box_beam(size=(4.0, 1.0, 1.0), resolution=(8, 2, 2), center=(2.0, 0, 0))


def released_state(sim, mesh):
    """Static deflection under a tip load, then released: the free-vibration start."""
    f, _ = tip_load(mesh, np.array([0.0, -50.0, 0.0]))
    u0 = sim.static_solve(f)
    s = sim.init_state()
    return sim.with_consistent_acceleration(type(s)(u0, s.v, s.acc), np.zeros_like(u0))


def test_undamped_newmark_conserves_energy_over_1000_steps(beam):
    sim = LinearSimulator(
        beam, clamped(beam), young=1e4, poisson=0.3, integrator=Newmark(0.01), rayleigh=(0, 0)
    )
    state = released_state(sim, beam)
    zero = np.zeros((beam.n_nodes, 3))
    e0 = sim.potential_energy(state)
    drift = 0.0
    for _ in range(1000):
        state = sim.step(state, zero)
        e = sim.potential_energy(state) + sim.kinetic_energy(state)
        drift = max(drift, abs(e - e0) / e0)
    assert drift < 1e-9
    assert sim.kinetic_energy(state) > 1e-3 * e0  # it really vibrates


def test_implicit_euler_dissipates_monotonically(beam):
    sim = LinearSimulator(
        beam, clamped(beam), young=1e4, poisson=0.3, integrator=ImplicitEuler(0.01)
    )
    state = released_state(sim, beam)
    zero = np.zeros((beam.n_nodes, 3))
    energies = [sim.potential_energy(state)]
    for _ in range(200):
        state = sim.step(state, zero)
        energies.append(sim.potential_energy(state) + sim.kinetic_energy(state))
    diffs = np.diff(energies)
    assert np.all(diffs <= 1e-12 * energies[0])
    assert energies[-1] < 0.5 * energies[0]


def test_factor_once_solves_equal_direct_sparse_solve(beam):
    sim = LinearSimulator(beam, clamped(beam), young=1e4, poisson=0.3, rayleigh=(0.1, 0.01))
    rng = np.random.default_rng(3)
    for _ in range(3):
        b = rng.normal(size=sim.system.shape[0])
        np.testing.assert_allclose(
            sim.factor.solve(b), spla.spsolve(sim.system.tocsc(), b), rtol=1e-9, atol=1e-12
        )


def test_step_reaches_static_equilibrium_under_heavy_damping(beam):
    sim = LinearSimulator(
        beam,
        clamped(beam),
        young=1e4,
        poisson=0.3,
        rayleigh=(5.0, 0.0),
        integrator=ImplicitEuler(0.05),
    )
    f = Gravity(density=10.0).nodal_forces(beam.X, sim.body.node_volume)
    state = sim.init_state()
    for _ in range(400):
        state = sim.step(state, f)
    np.testing.assert_allclose(state.u, sim.static_solve(f), atol=1e-6 * np.abs(state.u).max())


def test_force_fields_total_force(beam):
    from nnwarp.fem.assembly import ElasticBody
    from nnwarp.fem.materials import LinearElastic

    vol = ElasticBody(beam, LinearElastic(1.0, 1.0)).node_volume
    g = Gravity(g=(0, -9.81, 0), density=2.0).nodal_forces(beam.X, vol)
    np.testing.assert_allclose(g.sum(axis=0), [0, -9.81 * 2.0 * beam.volume, 0], rtol=1e-12)
    d = DirectionalField.from_angles(0.3, 0.7, magnitude=3.0)
    e = d.unit_direction
    np.testing.assert_allclose(
        e, [np.sin(0.7) * np.cos(0.3), np.cos(0.7), np.sin(0.7) * np.sin(0.3)]
    )
    np.testing.assert_allclose(d.nodal_forces(beam.X, vol).sum(axis=0), 3.0 * beam.volume * e)
    c = CircularField(center=(0, 0, 0), axis=(1, 0, 0), magnitude=1.0)
    fc = c.nodal_forces(beam.X, vol)
    r = c.radial(beam.X)
    np.testing.assert_allclose((fc * r).sum(axis=1), 0.0, atol=1e-12)  # tangent
    np.testing.assert_allclose(fc[:, 0], 0.0, atol=1e-15)  # orthogonal to the axis
    p = PointForces(np.array([1, 1, 5]), np.array([1.0, 2.0, 3.0])).nodal_forces(beam.X, vol)
    np.testing.assert_allclose(p[1], [2.0, 4.0, 6.0])


def test_force_rotation_hook_is_applied(beam):
    flip = lambda u, f: -f  # noqa: E731
    a = LinearSimulator(beam, clamped(beam), young=1e4, poisson=0.3)
    b = LinearSimulator(beam, clamped(beam), young=1e4, poisson=0.3, force_rotation=flip)
    f = Gravity().nodal_forces(beam.X, a.body.node_volume)
    np.testing.assert_allclose(a.step(a.init_state(), f).u, -b.step(b.init_state(), f).u)


def test_bad_forces_raise(beam):
    from nnwarp.errors import ParameterError

    sim = LinearSimulator(beam, clamped(beam))
    f = np.zeros((beam.n_nodes, 3))
    f[3, 1] = np.nan
    with pytest.raises(ParameterError, match="node 3"):
        sim.step(sim.init_state(), f)
    with pytest.raises(ParameterError, match="shape"):
        sim.step(sim.init_state(), np.zeros((2, 3)))


def test_low_rank_added_mass_equals_the_assembled_one(beam):
    from conftest import random_low_rank_mass

    mesh = beam
    anchors = clamped(mesh)
    tip = np.flatnonzero(mesh.X[:, 0] > mesh.X[:, 0].max() - 1e-9)
    low = random_low_rank_mass(mesh.n_nodes, tip, 0)
    kw = dict(young=1e4, integrator=ImplicitEuler(0.01), rayleigh=(0.5, 0.01))
    a = LinearSimulator(mesh, anchors, added_mass=low, **kw)
    b = LinearSimulator(mesh, anchors, added_mass=low.matrix(), **kw)
    plain = LinearSimulator(mesh, anchors, **kw)
    f = Gravity().nodal_forces(mesh.X, mesh.node_volumes)
    sa, sb, sp_ = a.init_state(), b.init_state(), plain.init_state()
    for _ in range(5):
        sa, sb, sp_ = a.step(sa, f), b.step(sb, f), plain.step(sp_, f)
    assert np.allclose(sa.u, sb.u, rtol=0, atol=1e-12 * np.abs(sb.u).max())
    assert np.abs(sa.u - sp_.u).max() > 1e-3 * np.abs(sp_.u).max()  # the mass matters


def test_reused_stiffness_product_matches_recomputing_it(beam):
    """Implicit Euler with beta K damping takes K u0 from the previous solve when the
    state is the one it returned; recomputing it (a copied state) gives the same run."""
    mesh = beam
    kw = dict(young=1e4, integrator=ImplicitEuler(0.01), rayleigh=(0.5, 0.01))
    cached = LinearSimulator(mesh, clamped(mesh), **kw)
    fresh = LinearSimulator(mesh, clamped(mesh), **kw)
    f = Gravity().nodal_forces(mesh.X, mesh.node_volumes)
    a, b = cached.init_state(), fresh.init_state()
    for _ in range(500):
        a = cached.step(a, f)
        b = fresh.step(type(b)(b.u.copy(), b.v, b.acc, b.time), f)
    assert np.abs(a.u).max() > 0.01
    assert np.abs(a.u - b.u).max() < 1e-10 * np.abs(b.u).max()
    with pytest.raises(ValueError):
        a.u[0, 0] = 1.0  # the cache key may not change under it


def test_float32_factor_steps_within_its_precision_of_float64():
    """Above 10k DOFs the step's solves run compiled on a float32 factor (the default)."""
    pytest.importorskip("numba")
    pytest.importorskip("sksparse")
    from nnwarp.solvers import cholesky

    mesh = box_beam(resolution=(40, 9, 9))
    anchors = clamped(mesh)
    f = Gravity().nodal_forces(mesh.X, mesh.node_volumes)
    runs = {}
    for dtype in ("float64", "float32", None):
        sim = LinearSimulator(mesh, anchors, 1e4, 0.3, factor_dtype=dtype)
        assert sim.factor.n > cholesky.SUPERNODAL_MIN_DOFS
        state, us = sim.init_state(), []
        for _ in range(cholesky.COMPILE_AFTER + 20):
            state = sim.step(state, f)
            us.append(state.u)
        runs[dtype] = np.array(us)
        assert sim.factor.dtype == np.dtype(dtype or "float32")
        if dtype != "float64":  # (float64 may time CHOLMOD's own solve faster, under load)
            assert sim.factor.solver.endswith("float32 factor")
    ref = runs["float64"]
    error = np.linalg.norm(runs["float32"] - ref) / np.linalg.norm(ref)
    assert 1e-10 < error < 1e-5
    # the default is float32 (the serial and two-thread sweeps differ by round-off)
    np.testing.assert_allclose(runs[None], runs["float32"], rtol=0, atol=1e-12 * np.abs(ref).max())
    with pytest.raises(ParameterError, match="factor_dtype"):
        LinearSimulator(mesh, anchors, factor_dtype="float16", factorize=False)


@pytest.mark.parametrize(
    ("anchors", "free"),
    [([0], "3 rigid motion"), ([0, 1], "1 rigid motion"), ([], "all six")],
)
def test_a_static_solve_refuses_anchors_that_leave_a_rigid_motion(anchors, free) -> None:  # noqa: ANN001
    """One anchored node leaves the rotations about it, two the rotation about their
    line: K is singular, and its factorization gave max |u| ~ 1e13 before this check."""
    mesh = box_beam(size=(6.0, 1.0, 1.0), resolution=(6, 1, 1))
    f = np.ones((mesh.n_nodes, 3))
    if anchors:
        sim = LinearSimulator(mesh, np.array(anchors), young=1e3, poisson=0.3)
    else:  # a part with no anchor at all: a second beam beside an anchored one
        two = TetMesh(
            np.vstack([mesh.X, mesh.X + [0.0, 3.0, 0.0]]),
            np.vstack([mesh.tets, mesh.tets + mesh.n_nodes]),
        )
        face = np.flatnonzero(mesh.X[:, 0] <= mesh.X[:, 0].min() + 1e-9)
        sim, f = LinearSimulator(two, face, young=1e3, poisson=0.3), np.ones((two.n_nodes, 3))
    with pytest.raises(ParameterError, match=f"leave {free}"):
        sim.static_solve(f)
    face = np.flatnonzero(mesh.X[:, 0] <= mesh.X[:, 0].min() + 1e-9)
    ok = LinearSimulator(mesh, face[:3], young=1e3, poisson=0.3)  # three, not on a line
    assert np.isfinite(ok.static_solve(f[: mesh.n_nodes])).all()


def test_a_static_solve_refuses_a_piece_hinged_at_an_edge() -> None:
    """Two voxels touching along an edge share two nodes: the check by shared nodes took
    them for one part, anchored, and the piece's turn about that edge (zero energy) was
    factorized: max |u| 6.3e13 under a unit x force a node. Joined by a face, or with
    the piece anchored too, it solves."""
    from nnwarp.mesh.generate import voxel_mesh

    occupied = np.zeros((2, 2, 1), dtype=bool)
    occupied[0, 0, 0] = occupied[1, 1, 0] = True
    hinged = voxel_mesh(occupied)
    face = np.flatnonzero(hinged.X[:, 0] < 0.01)
    sim = LinearSimulator(hinged, face, young=1e3, poisson=0.3)
    with pytest.raises(ParameterError, match=r"meets the rest at 2 node\(s\) only .*\(1 rigid"):
        sim.static_solve(np.tile([1.0, 0.0, 0.0], (hinged.n_nodes, 1)))
    both = np.flatnonzero((hinged.X[:, 0] < 0.01) | (hinged.X[:, 0] > 1.99))
    held = LinearSimulator(hinged, both, young=1e3, poisson=0.3)
    assert np.abs(held.static_solve(np.tile([1.0, 0.0, 0.0], (hinged.n_nodes, 1)))).max() < 1.0
    occupied[1, 0, 0] = True  # an L: every piece joined by faces
    joined = voxel_mesh(occupied)
    sim = LinearSimulator(joined, np.flatnonzero(joined.X[:, 0] < 0.01), young=1e3, poisson=0.3)
    assert np.abs(sim.static_solve(np.tile([1.0, 0.0, 0.0], (joined.n_nodes, 1)))).max() < 1.0


def test_forces_are_checked_for_non_finite_values_but_not_for_a_large_sum() -> None:
    """`check_forces` finds a NaN, an inf or a force longer than MAX_FORCE by the sum of
    the squares; a sum past MAX_FORCE^2 of forces within it is checked node by node and
    passes. A force of 1e308 (once taken) is refused, naming its node."""
    from nnwarp.sim.linear import check_forces

    f = np.zeros((4, 3))
    f[:, 1] = 1e30  # the sum of squares is 4e60, every force is at most MAX_FORCE
    np.testing.assert_array_equal(check_forces(f, 4), f)
    g = f.copy()
    g[2, 0] = 1e30  # sqrt(2) 1e30 long
    with pytest.raises(ParameterError, match=r"force on node 2 must be at most 1e\+30 N"):
        check_forces(g, 4)
    g[2, 0], g[:, 1] = 0.0, 1e308  # finite, its sum overflowed: NaN displacements
    with pytest.raises(ParameterError, match=r"force on node 0 must be at most 1e\+30 N"):
        check_forces(g, 4)
    for bad in (np.nan, np.inf, -np.inf):
        g = f.copy()
        g[2, 0] = bad
        with pytest.raises(ParameterError, match="force on node 2 is not finite"):
            check_forces(g, 4)
    with pytest.raises(ParameterError, match=r"forces must have shape \(5, 3\)"):
        check_forces(f, 5)


def test_step_checked_steps_as_step_does(beam) -> None:  # noqa: ANN001
    """The warped simulators' unvalidated entry gives the same state as `step`."""
    mesh = beam
    sim = LinearSimulator(mesh, clamped(mesh), young=1e4)
    f = Gravity().nodal_forces(mesh.X, mesh.node_volumes)
    a = sim.step(sim.init_state(), f)
    b = sim.step_checked(sim.init_state(), f)
    np.testing.assert_array_equal(a.u, b.u)
    assert np.abs(a.u).max() > 0
    with pytest.raises(ParameterError, match="not finite"):
        sim.step(sim.init_state(), f * np.nan)


def test_kinetic_energy_of_a_lumped_mass_is_the_restricted_product(beam) -> None:  # noqa: ANN001
    """The one-pass kinetic energy equals 0.5 v_f^T M v_f, lumped or consistent."""
    mesh = beam
    v = np.random.default_rng(5).normal(size=(mesh.n_nodes, 3))
    for lumped in (True, False):
        sim = LinearSimulator(mesh, clamped(mesh), lumped_mass=lumped)
        vf = sim.assembler.restrict(v)
        want = 0.5 * float(vf @ (sim.M_op @ vf))
        state = sim.init_state()
        got = sim.kinetic_energy(type(state)(state.u, v, state.acc))
        assert got == pytest.approx(want, rel=1e-13) and want > 0

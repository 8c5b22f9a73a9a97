"""Linear FEM: patch test, stiffness properties, mass, assembly against a dense loop."""

from __future__ import annotations

import numpy as np
import pytest

from nnwarp.fem.assembly import ElasticBody
from nnwarp.fem.elements import element_hessians, shape_gradients
from nnwarp.fem.materials import (
    Corotational,
    LinearElastic,
    NeoHookean,
    StableNeoHookean,
    StVK,
)
from nnwarp.mesh.generate import box_beam
from nnwarp.mesh.tetmesh import TetMesh

RNG = np.random.default_rng(7)


@pytest.fixture(scope="module")
def small_box():
    return box_beam(size=(2.0, 1.0, 1.0), resolution=(4, 2, 2))


def test_volumes_sum_to_domain_volume(small_box):
    _, vol = shape_gradients(small_box.X, small_box.tets)
    assert np.all(vol > 0)
    assert vol.sum() == pytest.approx(2.0, rel=1e-12)


def test_patch_linear_field_gives_constant_strain_and_no_interior_force(small_box):
    A = RNG.normal(scale=0.01, size=(3, 3))
    c = RNG.normal(size=3)
    u = small_box.X @ A.T + c
    body = ElasticBody(small_box, LinearElastic.from_young_poisson(1000.0, 0.3))
    F = body.deformation_gradients(u)
    np.testing.assert_allclose(F, np.broadcast_to(np.eye(3) + A, F.shape), atol=1e-13)
    f = body.internal_forces(u)
    interior = np.setdiff1d(np.arange(small_box.n_nodes), small_box.boundary_nodes)
    assert interior.size > 0
    scale = np.abs(f).max()
    assert scale > 0
    assert np.abs(f[interior]).max() < 1e-10 * scale
    # total force balances (a constant stress is self-equilibrated)
    np.testing.assert_allclose(f.sum(axis=0), 0.0, atol=1e-10 * scale)


def distorted_box() -> TetMesh:
    """A 2 x 1.5 x 1.5 box of 4 x 3 x 3 cells whose 12 interior nodes are moved by up to
    a fifth of a cell: tets of unequal shapes, so no cancellation of a regular grid helps."""
    mesh = box_beam(size=(2.0, 1.5, 1.5), resolution=(4, 3, 3))
    X = mesh.X.copy()
    interior = np.setdiff1d(np.arange(mesh.n_nodes), mesh.boundary_nodes)
    X[interior] += np.random.default_rng(8).uniform(-0.1, 0.1, (interior.size, 3))
    return mesh.with_positions(X)


def test_patch_test_boundary_values_reproduce_a_uniform_strain_exactly():
    """The displacement patch test: prescribe an affine field u = A X + c on the boundary
    nodes of a distorted mesh, solve K_ii u_i = -K_ib u_b for the interior: linear FEM
    returns the affine field at every interior node, to round-off."""
    mesh = distorted_box()
    interior = np.setdiff1d(np.arange(mesh.n_nodes), mesh.boundary_nodes)
    assert interior.size == 12 and np.ptp(mesh.volumes) > 0.2 * mesh.volumes.mean()
    rng = np.random.default_rng(9)
    A, c = rng.normal(scale=0.01, size=(3, 3)), rng.normal(size=3)
    exact = mesh.X @ A.T + c
    K = ElasticBody(mesh, LinearElastic.from_young_poisson(1000.0, 0.3)).stiffness().toarray()
    i = (3 * interior[:, None] + np.arange(3)).ravel()
    b = np.setdiff1d(np.arange(3 * mesh.n_nodes), i)
    u_i = np.linalg.solve(K[np.ix_(i, i)], -K[np.ix_(i, b)] @ exact.reshape(-1)[b])
    np.testing.assert_allclose(u_i.reshape(-1, 3), exact[interior], rtol=0, atol=1e-12)


@pytest.mark.parametrize("cls", [LinearElastic, Corotational, StVK, NeoHookean, StableNeoHookean])
def test_a_homogeneous_deformation_assembles_to_the_virial_of_its_stress(cls):
    """A finite affine deformation F = I + A of a distorted mesh: every tet has F, the
    interior nodes feel no net force (for every material), and the nodal forces sum to
    the stress's virial, sum_i f_i X_i^T = V P(F), since sum_a g_a X_a^T = I per tet."""
    mesh = distorted_box()
    A = np.random.default_rng(10).uniform(-0.25, 0.25, (3, 3))
    material = cls.from_young_poisson(1000.0, 0.3)
    body = ElasticBody(mesh, material)
    u = mesh.X @ A.T
    F = body.deformation_gradients(u)
    np.testing.assert_allclose(F, np.broadcast_to(np.eye(3) + A, F.shape), atol=1e-13)
    f = body.internal_forces(u)
    P = material.pk1((np.eye(3) + A)[None])[0]
    scale = mesh.volume * np.abs(P).max()
    np.testing.assert_allclose(f.T @ mesh.X, mesh.volume * P, rtol=0, atol=1e-12 * scale)
    interior = np.setdiff1d(np.arange(mesh.n_nodes), mesh.boundary_nodes)
    assert np.abs(f[interior]).max() < 1e-12 * scale
    assert np.abs(f).max() > 1e-3 * scale


def test_stiffness_symmetric_psd_with_six_rigid_modes(small_box):
    body = ElasticBody(small_box, LinearElastic.from_young_poisson(1000.0, 0.3))
    K = body.stiffness().toarray()
    np.testing.assert_allclose(K, K.T, atol=1e-10 * np.abs(K).max())
    w = np.linalg.eigvalsh(K)
    tol = 1e-9 * w.max()
    assert w.min() > -tol
    assert int((np.abs(w) < tol).sum()) == 6
    assert w[6] > 1e-4 * w.max()


def test_anchored_stiffness_is_positive_definite(small_box):
    anchors = np.flatnonzero(small_box.X[:, 0] < small_box.X[:, 0].min() + 1e-9)
    body = ElasticBody(small_box, LinearElastic.from_young_poisson(1000.0, 0.3), anchors)
    assert body.assembler.n_free == 3 * (small_box.n_nodes - anchors.size)
    assert np.linalg.eigvalsh(body.stiffness().toarray()).min() > 0


def test_mass_sums_to_density_times_volume(small_box):
    rho = 2.5
    body = ElasticBody(small_box, LinearElastic(1.0, 1.0), density=rho)
    for lumped in (True, False):
        M = body.mass_matrix(lumped=lumped)
        assert M.sum() == pytest.approx(3 * rho * small_box.volume, rel=1e-12)
    assert body.node_volume.sum() == pytest.approx(small_box.volume, rel=1e-12)
    M = body.mass_matrix(lumped=True)
    off_diagonal = M.toarray() - np.diag(M.diagonal())
    assert np.abs(off_diagonal).max() == 0.0


def test_sparse_assembly_matches_dense_element_loop(small_box):
    material = NeoHookean.from_young_poisson(1000.0, 0.4)
    anchors = np.array([0, 1, 2])
    body = ElasticBody(small_box, material, anchors, project_hessian=False)
    u = RNG.normal(scale=0.05, size=(small_box.n_nodes, 3))
    K = body.stiffness(u).toarray()
    grads, vol = shape_gradients(small_box.X, small_box.tets)
    He = element_hessians(grads, vol, material.dpk1(body.deformation_gradients(u)))
    n = small_box.n_nodes
    dense = np.zeros((3 * n, 3 * n))
    for e, tet in enumerate(small_box.tets):
        dofs = (3 * tet[:, None] + np.arange(3)).ravel()
        dense[np.ix_(dofs, dofs)] += He[e]
    free = body.assembler.free_dofs
    np.testing.assert_allclose(
        K, dense[np.ix_(free, free)], rtol=1e-12, atol=1e-12 * np.abs(K).max()
    )


def test_internal_force_is_energy_gradient_and_stiffness_is_force_jacobian(small_box):
    material = NeoHookean.from_young_poisson(1000.0, 0.35)
    body = ElasticBody(small_box, material, project_hessian=False)
    u = RNG.normal(scale=0.05, size=(small_box.n_nodes, 3))
    f = body.internal_forces(u)
    K = body.stiffness(u)
    d = RNG.normal(size=u.shape)
    h = 1e-6
    fd_energy = (body.energy(u + h * d) - body.energy(u - h * d)) / (2 * h)
    assert fd_energy == pytest.approx(float((f * d).sum()), rel=1e-7)
    fd_force = (body.internal_forces(u + h * d) - body.internal_forces(u - h * d)) / (2 * h)
    np.testing.assert_allclose(
        (K @ d.reshape(-1)).reshape(-1, 3), fd_force, atol=1e-6 * np.abs(fd_force).max()
    )


@pytest.mark.parametrize("n_anchors", [0, 5, 17])
def test_assembler_places_every_entry_like_a_coo_sum(small_box, n_anchors):
    """Arbitrary (non-symmetric) element matrices, scattered anchors: the CSR matrix equals
    scipy's COO sum over the free DOFs, with sorted, duplicate-free indices."""
    import scipy.sparse as sp

    from nnwarp.fem.assembly import Assembler

    anchors = RNG.choice(small_box.n_nodes, n_anchors, replace=False)
    asm = Assembler(small_box, anchors)
    E = RNG.standard_normal((small_box.n_tets, 12, 12))
    A = asm.matrix(E)
    dofs = (3 * small_box.tets[:, :, None] + np.arange(3)).reshape(-1, 12)
    rows = np.repeat(dofs, 12, axis=1).ravel()
    cols = np.tile(dofs, (1, 12)).ravel()
    n3 = 3 * small_box.n_nodes
    ref = sp.coo_matrix((E.ravel(), (rows, cols)), shape=(n3, n3)).tocsr()
    ref = ref[asm.free_dofs][:, asm.free_dofs]
    assert A.has_canonical_format
    np.testing.assert_allclose(A.toarray(), ref.toarray(), rtol=0, atol=1e-12)
    assert A.nnz == asm.nnz == ref.nnz


def test_assemblers_of_one_mesh_and_anchors_share_one_pattern(monkeypatch):
    """The CSR pattern is found once per mesh and fixed DOFs (a run's simulators build
    many assemblers of one body); another anchor set, a single fixed DOF more, or a
    copy of the mesh get their own, and each places every entry like a COO sum."""
    import scipy.sparse as sp

    from nnwarp.fem.assembly import Assembler

    mesh = box_beam(size=(2.0, 1.0, 1.0), resolution=(4, 2, 2))
    calls = []
    pattern = Assembler._block_pattern
    monkeypatch.setattr(
        Assembler, "_block_pattern", staticmethod(lambda *a: calls.append(1) or pattern(*a))
    )
    anchors = np.array([0, 3, 7])
    a, b = Assembler(mesh, anchors), Assembler(mesh, anchors.copy())
    assert len(calls) == 1 and b._slot is a._slot
    del a, b  # the last pattern made outlives its assemblers
    assert Assembler(mesh, anchors)._indices is not None and len(calls) == 1
    variants = [
        Assembler(mesh, np.array([0, 3])),
        Assembler(mesh, anchors, np.array([3 * 9 + 1])),
        Assembler(TetMesh(mesh.X, mesh.tets), anchors),
    ]
    assert len(calls) == 4
    E = RNG.standard_normal((mesh.n_tets, 12, 12))
    dofs = (3 * mesh.tets[:, :, None] + np.arange(3)).reshape(-1, 12)
    rows, cols = np.repeat(dofs, 12, axis=1).ravel(), np.tile(dofs, (1, 12)).ravel()
    n3 = 3 * mesh.n_nodes
    ref = sp.coo_matrix((E.ravel(), (rows, cols)), shape=(n3, n3)).tocsr()
    for asm in variants:
        want = ref[asm.free_dofs][:, asm.free_dofs].toarray()
        np.testing.assert_allclose(asm.matrix(E).toarray(), want, rtol=0, atol=1e-12)


def test_fused_neo_hookean_kernel_equals_the_numpy_path():
    """The compiled one-pass energy and forces equal ElasticBody's, in the normal and the
    extrapolated (J < j_min, inverted) regimes."""
    from nnwarp.fem import fused

    if not fused.available():
        pytest.skip("numba is not installed (the fast extra)")
    mesh = box_beam(size=(2.0, 1.0, 1.0), resolution=(4, 2, 2))
    material = NeoHookean.from_young_poisson(1e3, 0.3)
    body = ElasticBody(mesh, material)
    rng = np.random.default_rng(0)
    for scale in (0.05, 0.6):  # 0.6: many tets inverted or below j_min
        u = rng.normal(scale=scale, size=mesh.X.shape)
        e, f = fused.neo_hookean_energy_forces(u, mesh.tets, body.grads, body.volumes, material)
        e_ref, f_ref = body.energy_and_forces(u)
        assert e == pytest.approx(e_ref, rel=1e-12)
        np.testing.assert_allclose(f, f_ref, rtol=1e-10, atol=1e-10 * np.abs(f_ref).max())
    J = np.linalg.det(body.deformation_gradients(u))
    assert (J < material.j_min).any()

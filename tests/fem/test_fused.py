"""The fused Neo-Hookean kernels (nnwarp.fem.fused) against the numpy path of ElasticBody."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from nnwarp.errors import ParameterError
from nnwarp.fem import fused
from nnwarp.fem.assembly import ElasticBody
from nnwarp.fem.materials import LinearElastic, NeoHookean
from nnwarp.fem.projection import project_psd
from nnwarp.mesh.generate import box_beam

MATERIAL = NeoHookean.from_young_poisson(5e3, 0.3)


@pytest.fixture(scope="module")
def mesh():
    return box_beam(size=(2.0, 1.0, 1.0), resolution=(4, 2, 2))


def bodies(mesh, anchors=None, fixed_dofs=None):
    """(fused body, numpy body) of the same mesh, constraints and material."""
    return (
        ElasticBody(mesh, MATERIAL, anchors, fixed_dofs=fixed_dofs, fused=True),
        ElasticBody(mesh, MATERIAL, anchors, fixed_dofs=fixed_dofs, fused=False),
    )


def bent(mesh, scale: float, seed: int) -> np.ndarray:
    """(n,3) a smooth bend plus noise: stretched, compressed and (at large scale)
    inverted tets, so that projection and the volume term's extrapolation both act."""
    X = mesh.X
    rng = np.random.default_rng(seed)
    u = np.zeros_like(X)
    u[:, 1] = 0.2 * X[:, 0] ** 2
    u[:, 0] = -0.1 * X[:, 0] * X[:, 1]
    return u + scale * rng.standard_normal(X.shape)


CONSTRAINTS = {
    "free": (None, None),
    "anchored": ("anchor", None),
    "anchored+dofs": ("anchor", "dofs"),
}


def constraints(mesh, name):
    a, d = CONSTRAINTS[name]
    anchors = np.flatnonzero(mesh.X[:, 0] < mesh.X[:, 0].min() + 1e-9) if a else None
    dofs = None
    if d:  # a symmetry-like plane: z fixed on y = min, and one x on the far end
        plane = np.flatnonzero(mesh.X[:, 1] < mesh.X[:, 1].min() + 1e-9)
        far = np.flatnonzero(mesh.X[:, 0] > mesh.X[:, 0].max() - 1e-9)
        dofs = np.concatenate([3 * plane + 2, [3 * far[0]]])
    return anchors, dofs


@pytest.mark.parametrize("name", list(CONSTRAINTS))
@pytest.mark.parametrize("project", [False, True])
@pytest.mark.parametrize("scale", [0.0, 0.03, 0.25])
def test_stiffness_equals_numpy_path(mesh, name, project, scale):
    fb, nb = bodies(mesh, *constraints(mesh, name))
    u = bent(mesh, scale, seed=3)
    Kf = fb.stiffness(u, project=project)
    Kn = nb.stiffness(u, project=project)
    assert Kf.shape == Kn.shape == (fb.assembler.n_free,) * 2
    assert np.array_equal(Kf.indices, Kn.indices) and np.array_equal(Kf.indptr, Kn.indptr)
    scale_K = np.abs(Kn.data).max()
    assert np.abs(Kf.data - Kn.data).max() <= 1e-10 * scale_K
    # Exactly symmetric (each node-pair block is computed once, the other is its transpose).
    assert abs(Kf - Kf.T).max() == 0.0
    if project and scale > 0.1:
        assert fb.last_projected > 0
    if not project:
        assert fb.last_projected == 0


def test_some_tets_inverted_at_the_largest_scale(mesh):
    """The scale 0.25 case above reaches the volume term's extrapolation (J < j_min)."""
    J = np.linalg.det(ElasticBody(mesh, MATERIAL).deformation_gradients(bent(mesh, 0.25, 3)))
    assert (J < MATERIAL.j_min).any() and (J > 1.0).any()


def test_projected_tangent_is_psd_and_unprojected_is_not(mesh):
    fb, _ = bodies(mesh)
    u = bent(mesh, 0.25, seed=3)
    w_proj = np.linalg.eigvalsh(fb.stiffness(u, project=True).toarray())
    w_raw = np.linalg.eigvalsh(fb.stiffness(u, project=False).toarray())
    assert w_raw.min() < -1e-3 * w_raw.max()
    assert w_proj.min() > -1e-10 * w_proj.max()


@pytest.mark.parametrize("name", list(CONSTRAINTS))
def test_energy_and_forces_equal_numpy_path(mesh, name):
    fb, nb = bodies(mesh, *constraints(mesh, name))
    u = bent(mesh, 0.1, seed=5)
    ef, ff = fb.energy_and_forces(u)
    en, fn = nb.energy_and_forces(u)
    assert ef == pytest.approx(en, rel=1e-12)
    np.testing.assert_allclose(ff, fn, rtol=0, atol=1e-11 * np.abs(fn).max())
    assert fb.energy(u) == pytest.approx(ef, rel=1e-14)
    np.testing.assert_array_equal(fb.internal_forces(u), ff)


@pytest.mark.parametrize("name", ["free", "anchored+dofs"])
def test_tangent_is_the_derivative_of_the_forces(mesh, name):
    """Central differences of the (fused) forces along random directions, free DOFs."""
    fb, _ = bodies(mesh, *constraints(mesh, name))
    asm = fb.assembler
    rng = np.random.default_rng(11)
    u = bent(mesh, 0.05, seed=7)
    K = fb.stiffness(u)
    h = 1e-6
    for _ in range(3):
        d = asm.expand(rng.standard_normal(asm.n_free))
        fd = (fb.internal_forces(u + h * d) - fb.internal_forces(u - h * d)) / (2 * h)
        exact = K @ asm.restrict(d)
        err = np.abs(asm.restrict(fd) - exact).max()
        assert err <= 1e-6 * np.abs(exact).max()


def random_F(rng: np.random.Generator, m: int) -> np.ndarray:
    """(m,3,3) stretched, sheared, inverted, nearly flat and exactly rotated or repeated-
    singular-value deformation gradients."""
    F = np.eye(3) + 0.4 * rng.standard_normal((m, 3, 3))
    F[0] = np.eye(3)  # rest: three zero eigenvalues
    F[1] = np.diag([1.2, 1.2, 0.9])  # repeated singular values
    F[2] = np.diag([1.0, 1.0, -0.5])  # inverted
    F[3] = np.diag([1.3, 0.7, 1e-9])  # nearly flat
    F[4] = np.outer([1.0, 2.0, 0.5], [0.3, -0.2, 1.0])  # rank one
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    F[5] = q * np.sign(np.linalg.det(q))  # a rotation
    F[6] = 0.0  # collapsed to a point
    return F


def test_tangent_eigensystem_reconstructs_dpk1_and_its_projection():
    """The analytic eigensystem (the projection's) is NeoHookean.dpk1's, at random F."""
    rng = np.random.default_rng(2)
    F = random_F(rng, 200)
    lam, vecs = fused.neo_hookean_tangent_eigensystem(F, MATERIAL)
    ref = MATERIAL.dpk1(F)
    scale = np.abs(ref).max(axis=(1, 2))[:, None, None]
    eye = np.broadcast_to(np.eye(9), vecs.shape)
    np.testing.assert_allclose(vecs.transpose(0, 2, 1) @ vecs, eye, atol=1e-12)
    rebuilt = (vecs * lam[:, None, :]) @ vecs.transpose(0, 2, 1)
    assert (np.abs(rebuilt - ref) / scale).max() < 1e-12
    projected = (vecs * np.maximum(lam, 0.0)[:, None, :]) @ vecs.transpose(0, 2, 1)
    assert (np.abs(projected - project_psd(ref)) / scale).max() < 1e-11
    # the closed-form part: mu -+ h'(J) s_n are six of the eigenvalues
    np.testing.assert_allclose(np.sort(lam[0]), np.sort(np.linalg.eigvalsh(ref[0])), atol=1e-9)


def test_svd3_is_a_proper_svd():
    rng = np.random.default_rng(4)
    for F in random_F(rng, 50):
        U, s, V, S = np.empty((3, 3)), np.empty(3), np.empty((3, 3)), np.empty((3, 3))
        fused._svd3(F, U, s, V, S)
        np.testing.assert_allclose(U @ np.diag(s) @ V.T, F, atol=1e-13 * max(1.0, abs(F).max()))
        np.testing.assert_allclose(U.T @ U, np.eye(3), atol=1e-13)
        np.testing.assert_allclose(V.T @ V, np.eye(3), atol=1e-13)
        assert np.linalg.det(U) == pytest.approx(1.0) and np.linalg.det(V) == pytest.approx(1.0)
        np.testing.assert_allclose(np.abs(s), np.linalg.svd(F, compute_uv=False), atol=1e-13)


def test_python_kernel_equals_compiled(mesh):
    """The kernel is valid plain Python too (the path without numba), on a few tets."""
    if fused._stiffness_compiled is None:  # (else the Python kernel would meet itself)
        pytest.skip("numba is not installed (the fast extra)")
    body = ElasticBody(mesh, MATERIAL, fused=True)
    asm = body.assembler
    u = bent(mesh, 0.25, seed=3)
    m = 6
    args = (u, mesh.tets[:m], body.grads[:m], body.volumes[:m], MATERIAL.mu, MATERIAL.lam)
    slots = asm.element_slots[:m]
    out = []
    for kernel in (fused._stiffness_kernel, fused._stiffness_compiled):
        data = np.zeros(asm.nnz + 1)
        projected = kernel(*args, MATERIAL.j_min, slots, True, fused.PSD_TOL, 0, m, data)
        assert projected > 0
        out.append(data)
    assert np.abs(out[0]).max() > 0
    np.testing.assert_allclose(out[0], out[1], rtol=0, atol=1e-12 * np.abs(out[0]).max())


@pytest.fixture(scope="module")
def long_mesh():
    """648 tets: enough for several ranges each with projected and unprojected elements."""
    return box_beam(size=(3.0, 1.0, 1.0), resolution=(12, 3, 3))


def stiffness_data(body, u, threads):
    asm = body.assembler
    return fused.neo_hookean_stiffness(
        u,
        body.mesh.tets,
        body.grads,
        body.volumes,
        MATERIAL,
        asm.element_slots,
        asm.nnz,
        project=True,
        threads=threads,
    )


@pytest.mark.parametrize("name", ["free", "anchored+dofs"])
def test_parallel_stiffness_equals_serial(long_mesh, name):
    """The elements split into ranges (on numba's threads, or plain Python without numba),
    each range into its own buffer: the serial kernel's matrix to round-off (the sums
    are in another order), still exactly symmetric, and the same projected count."""
    anchors, dofs = constraints(long_mesh, name)
    body = ElasticBody(long_mesh, MATERIAL, anchors, fixed_dofs=dofs, fused=True)
    u = bent(long_mesh, 0.25, seed=3)
    serial, n_serial = stiffness_data(body, u, threads=1)
    assert 0 < n_serial < long_mesh.n_tets  # both the projected and the closed form
    scale = np.abs(serial).max()
    for threads in (2, 3):
        data, n = stiffness_data(body, u, threads)
        assert n == n_serial
        assert np.abs(data - serial).max() <= 1e-14 * scale
        K = body.assembler.csr(data)
        assert abs(K - K.T).max() == 0.0
        # the ranges are added in a fixed order: the same bits on every call
        np.testing.assert_array_equal(stiffness_data(body, u, threads)[0], data)


def test_stiffness_threads_default(long_mesh, monkeypatch):
    """threads=None: numba's thread count on the main thread, 1 under `one_thread`,
    off the main thread and without numba; serial below PARALLEL_MIN_TETS a range."""
    from nnwarp import compiled

    expected = compiled.numba.get_num_threads() if fused.available() else 1
    assert fused.stiffness_threads() == expected
    with compiled.one_thread():
        assert fused.stiffness_threads() == 1
    seen = []
    worker = threading.Thread(target=lambda: seen.append(fused.stiffness_threads()))
    worker.start()
    worker.join()
    assert seen == [1]

    body = ElasticBody(long_mesh, MATERIAL, fused=True)
    u = bent(long_mesh, 0.25, seed=3)
    assert long_mesh.n_tets < fused.PARALLEL_MIN_TETS
    np.testing.assert_array_equal(stiffness_data(body, u, None)[0], stiffness_data(body, u, 1)[0])
    monkeypatch.setattr(fused, "PARALLEL_MIN_TETS", 100)
    np.testing.assert_array_equal(
        stiffness_data(body, u, None)[0], stiffness_data(body, u, expected)[0]
    )
    with compiled.one_thread():
        np.testing.assert_array_equal(
            stiffness_data(body, u, None)[0], stiffness_data(body, u, 1)[0]
        )
    with pytest.raises(ParameterError, match="threads"):
        stiffness_data(body, u, 0)


def test_fused_flag():
    mesh = box_beam(size=(1.0, 1.0, 1.0), resolution=(1, 1, 1))
    assert ElasticBody(mesh, MATERIAL).fused == fused.available()
    assert not ElasticBody(mesh, LinearElastic(1.0, 1.0)).fused
    assert not ElasticBody(mesh, MATERIAL, fused=False).fused
    with pytest.raises(ParameterError, match="NeoHookean"):
        ElasticBody(mesh, LinearElastic(1.0, 1.0), fused=True)
    # with_material keeps an explicit request where the material has kernels.
    body = ElasticBody(mesh, MATERIAL, fused=False)
    assert not body.with_material(NeoHookean(2.0, 3.0)).fused
    assert not ElasticBody(mesh, MATERIAL, fused=True).with_material(LinearElastic(1, 1)).fused


def test_switching_the_fused_path_on_a_built_body_is_checked():
    """The flag is documented as switchable on a built body: turning it on for a material
    without kernels is a named error (it used to be an AttributeError on the first call),
    and turning it off and on again gives the same forces."""
    mesh = box_beam(size=(1.0, 1.0, 1.0), resolution=(1, 1, 1))
    linear = ElasticBody(mesh, LinearElastic(1.0, 1.0))
    with pytest.raises(ParameterError, match="NeoHookean only, not LinearElastic"):
        linear.fused = True
    assert not linear.fused
    body = ElasticBody(mesh, MATERIAL, fused=False)
    u = 0.05 * np.random.default_rng(3).standard_normal((mesh.n_nodes, 3))
    numpy_forces = body.internal_forces(u)
    body.fused = True
    np.testing.assert_allclose(body.internal_forces(u), numpy_forces, rtol=1e-12, atol=1e-14)

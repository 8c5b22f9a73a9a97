"""The fused Neo-Hookean kernels (nnwarp.fem.fused) against the numpy path of ElasticBody."""

from __future__ import annotations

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


def test_tangent9_equals_material_dpk1():
    """The kernel's 9x9 dP/dF (projection path) is NeoHookean.dpk1, at random F."""
    rng = np.random.default_rng(2)
    for _ in range(20):
        F = np.eye(3) + 0.4 * rng.standard_normal((3, 3))
        C = np.empty((3, 3))
        D = np.empty((9, 9))
        g = np.zeros((1, 4, 3))  # the unit tet: g_a = e_a (a = 1..3), g_0 = -sum
        g[0, 1:] = np.eye(3)
        g[0, 0] = -1.0
        u = np.zeros((4, 3))  # u_a = column a of F - I, so F = I + sum_a u_a g_a^T
        u[1:] = (F - np.eye(3)).T
        Fk = np.empty((3, 3))
        J = fused._deformation_and_cofactor(u, np.arange(4)[None, :], g, 0, Fk, C)
        np.testing.assert_allclose(Fk, F, atol=1e-14)
        dh, d2h = fused._volume_derivatives(J, MATERIAL.mu, MATERIAL.lam, MATERIAL.j_min)
        fused._tangent9(Fk, C, MATERIAL.mu, dh, d2h, D)
        ref = MATERIAL.dpk1(F[None])[0]
        np.testing.assert_allclose(D, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
        P = D.copy()
        fused._project9(P)
        np.testing.assert_allclose(P, project_psd(ref[None])[0], atol=1e-11 * np.abs(ref).max())


def test_python_kernel_equals_compiled(mesh):
    """The kernel is valid plain Python too (the path without numba), on a few tets."""
    body = ElasticBody(mesh, MATERIAL, fused=True)
    asm = body.assembler
    u = bent(mesh, 0.25, seed=3)
    m = 6
    args = (u, mesh.tets[:m], body.grads[:m], body.volumes[:m], MATERIAL.mu, MATERIAL.lam)
    slots = asm.element_slots[:m]
    out = []
    for kernel in (fused._stiffness_kernel, fused._stiffness_compiled):
        if kernel is None:
            continue
        data = np.zeros(asm.nnz + 1)
        kernel(*args, MATERIAL.j_min, slots, True, fused.PSD_TOL, data)
        out.append(data)
    np.testing.assert_allclose(out[0], out[-1], rtol=0, atol=1e-12 * np.abs(out[0]).max())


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

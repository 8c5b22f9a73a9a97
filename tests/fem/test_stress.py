"""Stress measures: von Mises of known states, Cauchy from PK1, nodal averages."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from nnwarp.fem.materials import LinearElastic, NeoHookean
from nnwarp.fem.stress import cauchy_stress, green_strain, nodal_average, von_mises
from nnwarp.mesh.generate import box_beam


def test_von_mises_of_uniaxial_and_pure_shear() -> None:
    s = np.zeros((2, 3, 3))
    s[0, 0, 0] = 7.0
    s[1, 0, 1] = s[1, 1, 0] = 2.0
    np.testing.assert_allclose(von_mises(s), [7.0, 2.0 * np.sqrt(3.0)])
    np.testing.assert_allclose(von_mises(np.eye(3)[None] * 5.0), [0.0], atol=1e-12)


def test_von_mises_of_rotated_states_is_the_principal_stress_formula() -> None:
    """sigma = Q diag(s) Q^T: von Mises is sqrt(((s1-s2)^2 + (s2-s3)^2 + (s3-s1)^2) / 2),
    whatever the rotation Q, and a hydrostatic part adds nothing."""
    rng = np.random.default_rng(0)
    s = rng.normal(size=(20, 3))
    Q = Rotation.random(20, random_state=1).as_matrix()
    sigma = Q @ (s[:, :, None] * np.swapaxes(Q, 1, 2))
    want = np.sqrt(
        0.5 * ((s[:, 0] - s[:, 1]) ** 2 + (s[:, 1] - s[:, 2]) ** 2 + (s[:, 2] - s[:, 0]) ** 2)
    )
    np.testing.assert_allclose(von_mises(sigma), want, rtol=1e-12)
    np.testing.assert_allclose(von_mises(sigma + 3.0 * np.eye(3)), want, rtol=1e-12)


def test_cauchy_of_a_small_stretch_is_the_linear_stress() -> None:
    E, nu, eps = 1e4, 0.3, 1e-7
    F = np.eye(3)[None].copy()
    F[0, 0, 0] += eps
    lin = LinearElastic.from_young_poisson(E, nu)
    nh = NeoHookean.from_young_poisson(E, nu)
    np.testing.assert_allclose(cauchy_stress(nh, F), cauchy_stress(lin, F), rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(green_strain(F)[0, 0, 0], eps + eps * eps / 2)


def test_cauchy_of_finite_neo_hookean_deformations_is_the_closed_form() -> None:
    """At finite strain sigma differs from P: Neo-Hookean's Cauchy stress is
    mu/J (B - I) + lam log(J)/J I with B = F F^T (symmetric, unlike P); an inverted
    element has none (NaN)."""
    mat = NeoHookean.from_young_poisson(1e3, 0.35)
    rng = np.random.default_rng(2)
    F = np.eye(3) + 0.3 * rng.uniform(-1.0, 1.0, (40, 3, 3))
    F = F[np.linalg.det(F) > 0.3]
    J = np.linalg.det(F)
    B = F @ np.swapaxes(F, 1, 2)
    want = (mat.mu * (B - np.eye(3)) + (mat.lam * np.log(J))[:, None, None] * np.eye(3)) / J[
        :, None, None
    ]
    sigma = cauchy_stress(mat, F)
    np.testing.assert_allclose(sigma, want, rtol=1e-10, atol=1e-10 * mat.mu)
    assert np.abs(sigma - mat.pk1(F)).max() > 0.1 * mat.mu  # not the first Piola stress
    inverted = np.diag([1.0, 1.0, -0.5])[None]
    assert np.all(np.isnan(cauchy_stress(mat, np.concatenate([F[:1], inverted]))[1]))


def test_green_strain_of_a_rotated_stretch_is_the_stretch_alone() -> None:
    """F = R U: E = (U^2 - I) / 2, independent of R."""
    R = Rotation.random(5, random_state=3).as_matrix()
    U = np.diag([1.3, 0.8, 1.1])
    np.testing.assert_allclose(
        green_strain(R @ U), np.broadcast_to(0.5 * (U @ U - np.eye(3)), (5, 3, 3)), atol=1e-14
    )


def test_nodal_average_keeps_a_constant_field() -> None:
    mesh = box_beam((2.0, 1.0, 1.0), (3, 2, 2))
    np.testing.assert_allclose(nodal_average(mesh, np.full(mesh.n_tets, 3.5)), 3.5)


def test_nodal_average_weights_by_volume_like_a_per_node_loop() -> None:
    """Unequal tets (the grid's interior nodes moved) and a random field: each node's value
    is sum(V_e v_e) / sum(V_e) over its tets, computed here node by node."""
    mesh = box_beam((2.0, 1.0, 1.0), (4, 2, 2))
    X = mesh.X.copy()
    interior = np.setdiff1d(np.arange(mesh.n_nodes), mesh.boundary_nodes)
    X[interior] += np.random.default_rng(4).uniform(-0.1, 0.1, (interior.size, 3))
    mesh = mesh.with_positions(X)
    assert np.ptp(mesh.volumes) > 0.1 * mesh.volumes.mean()
    values = np.random.default_rng(5).normal(size=mesh.n_tets)
    want = np.empty(mesh.n_nodes)
    for i in range(mesh.n_nodes):
        tets = np.flatnonzero((mesh.tets == i).any(axis=1))
        want[i] = (mesh.volumes[tets] * values[tets]).sum() / mesh.volumes[tets].sum()
    np.testing.assert_allclose(nodal_average(mesh, values), want, rtol=1e-12)

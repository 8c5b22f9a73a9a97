"""Stress measures: von Mises of known states, Cauchy from PK1, nodal averages."""

from __future__ import annotations

import numpy as np

from nnwarp.fem.materials import LinearElastic, NeoHookean
from nnwarp.fem.stress import cauchy_stress, green_strain, nodal_average, von_mises
from nnwarp.mesh.generate import box_beam


def test_von_mises_of_uniaxial_and_pure_shear() -> None:
    s = np.zeros((2, 3, 3))
    s[0, 0, 0] = 7.0
    s[1, 0, 1] = s[1, 1, 0] = 2.0
    np.testing.assert_allclose(von_mises(s), [7.0, 2.0 * np.sqrt(3.0)])
    np.testing.assert_allclose(von_mises(np.eye(3)[None] * 5.0), [0.0], atol=1e-12)


def test_cauchy_of_a_small_stretch_is_the_linear_stress() -> None:
    E, nu, eps = 1e4, 0.3, 1e-7
    F = np.eye(3)[None].copy()
    F[0, 0, 0] += eps
    lin = LinearElastic.from_young_poisson(E, nu)
    nh = NeoHookean.from_young_poisson(E, nu)
    np.testing.assert_allclose(cauchy_stress(nh, F), cauchy_stress(lin, F), rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(green_strain(F)[0, 0, 0], eps + eps * eps / 2)


def test_nodal_average_keeps_a_constant_field() -> None:
    mesh = box_beam((2.0, 1.0, 1.0), (3, 2, 2))
    np.testing.assert_allclose(nodal_average(mesh, np.full(mesh.n_tets, 3.5)), 3.5)

"""Tests of nnwarp.fem.materials: derivatives by finite differences, invariances, limits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from nnwarp.errors import ParameterError
from nnwarp.fem.materials import (
    MATERIAL_NAMES,
    MAX_YOUNG,
    MIN_YOUNG,
    Corotational,
    LinearElastic,
    NeoHookean,
    StableNeoHookean,
    StVK,
    check_density,
    lame_parameters,
    material_by_name,
)

ALL = [LinearElastic, Corotational, StVK, NeoHookean, StableNeoHookean]
NONLINEAR = [Corotational, StVK, NeoHookean, StableNeoHookean]
INVERSION_SAFE = [Corotational, NeoHookean, StableNeoHookean]
E_TEST, NU_TEST = 10.0, 0.3


def rotations(n: int, seed: int) -> np.ndarray:
    return Rotation.random(n, random_state=seed).as_matrix()


def moderate_F(n: int = 24, seed: int = 0) -> np.ndarray:
    """F = R (I + 0.3 A), A uniform in [-1, 1]; kept away from degenerate states."""
    rng = np.random.default_rng(seed)
    F = rotations(4 * n, seed) @ (np.eye(3) + 0.3 * rng.uniform(-1.0, 1.0, (4 * n, 3, 3)))
    keep = np.linalg.det(F) > 0.2
    return F[keep][:n]


def with_singular_values(sigmas: np.ndarray, seed: int) -> np.ndarray:
    """F = U diag(sigma) V^T with random rotations U, V; sigmas (n,3)."""
    n = sigmas.shape[0]
    U = rotations(n, seed)
    V = rotations(n, seed + 1)
    return U @ (sigmas[:, :, None] * np.swapaxes(V, 1, 2))


def near_inversion_F(n: int = 12, seed: int = 1) -> np.ndarray:
    """Random F with det F = 0.05 and a spread of stretches."""
    rng = np.random.default_rng(seed)
    s12 = rng.uniform(0.7, 1.4, (n, 2))
    s3 = 0.05 / s12.prod(axis=1)
    return with_singular_values(np.column_stack([s12, s3]), seed)


def inverted_F(n: int = 12, seed: int = 2) -> np.ndarray:
    """Random F with det F in [-0.6, -0.1] (one negative signed singular value)."""
    rng = np.random.default_rng(seed)
    s12 = rng.uniform(0.8, 1.4, (n, 2))
    s3 = -rng.uniform(0.1, 0.5, n)
    return with_singular_values(np.column_stack([s12, s3]), seed)


def fd_pk1(mat, F: np.ndarray, h: float) -> np.ndarray:
    P = np.empty_like(F)
    for k in range(3):
        for l in range(3):
            D = np.zeros((3, 3))
            D[k, l] = h
            P[:, k, l] = (mat.energy(F + D) - mat.energy(F - D)) / (2.0 * h)
    return P


def fd_dpk1(mat, F: np.ndarray, h: float) -> np.ndarray:
    H = np.empty((F.shape[0], 9, 9))
    for k in range(3):
        for l in range(3):
            D = np.zeros((3, 3))
            D[k, l] = h
            H[:, :, 3 * k + l] = ((mat.pk1(F + D) - mat.pk1(F - D)) / (2.0 * h)).reshape(-1, 9)
    return H


def rel_err(approx: np.ndarray, exact: np.ndarray, floor: float) -> float:
    """Largest per-element relative error in the Frobenius norm."""
    m = exact.shape[0]
    diff = np.linalg.norm((approx - exact).reshape(m, -1), axis=1)
    scale = np.maximum(np.linalg.norm(exact.reshape(m, -1), axis=1), floor)
    return float(np.max(diff / scale))


DEFORMATIONS = {
    "moderate": moderate_F,
    "near-inversion": near_inversion_F,
    "inverted": inverted_F,
}


# --- Lame parameters and construction --------------------------------------------------


def test_lame_parameters_known_values() -> None:
    mu, lam = lame_parameters(1.0, 0.25)
    assert mu == pytest.approx(0.4, rel=1e-15)
    assert lam == pytest.approx(0.4, rel=1e-15)
    mu, lam = lame_parameters(2.6e5, 0.3)
    assert mu == pytest.approx(1.0e5)
    assert lam == pytest.approx(1.5e5)
    mu, lam = lame_parameters(3.0, 0.0)
    assert (mu, lam) == (pytest.approx(1.5), 0.0)


@pytest.mark.parametrize(
    ("E", "nu", "word"),
    [
        (0.0, 0.3, "E"),
        (-1.0, 0.3, "E"),
        (math.inf, 0.3, "E"),
        (math.nan, 0.3, "E"),
        ("stiff", 0.3, "E"),
        (1.0, 0.5, "nu"),
        (1.0, -1.0, "nu"),
        (1.0, 0.7, "nu"),
        (1.0, math.nan, "nu"),
        (1.0, -math.inf, "nu"),
    ],
)
def test_lame_parameters_errors_name_the_parameter(E: object, nu: object, word: str) -> None:
    with pytest.raises(ParameterError, match=rf"^{word} "):
        lame_parameters(E, nu)  # type: ignore[arg-type]


@pytest.mark.parametrize("cls", ALL)
def test_from_young_poisson_matches_lame(cls) -> None:
    mat = cls.from_young_poisson(E_TEST, NU_TEST)
    assert isinstance(mat, cls)
    assert (mat.mu, mat.lam) == lame_parameters(E_TEST, NU_TEST)
    with pytest.raises(ParameterError, match="nu"):
        cls.from_young_poisson(E_TEST, 0.5)
    with pytest.raises(AttributeError):
        mat.mu = 1.0  # frozen


@pytest.mark.parametrize("cls", ALL)
def test_invalid_lame_fields_rejected(cls) -> None:
    with pytest.raises(ParameterError, match="mu"):
        cls(0.0, 1.0)
    with pytest.raises(ParameterError, match="lam"):
        cls(1.0, math.nan)
    with pytest.raises(ParameterError, match="bulk"):
        cls(1.0, -1.0)


@pytest.mark.parametrize(
    ("E", "nu", "match"),
    [
        ("5e3", 0.3, r"E \(Young's modulus\) must be a real number, got '5e3'"),
        (True, 0.3, r"E \(Young's modulus\) must be a real number, got True"),
        (5e3, "0.3", r"nu \(Poisson's ratio\) must be a real number, got '0.3'"),
        (5e3, np.False_, r"nu \(Poisson's ratio\) must be a real number, got "),
    ],
)
def test_a_string_or_bool_is_no_modulus(E: object, nu: object, match: str) -> None:
    """float("5e3") was 5000 and True was E = 1 Pa: taken without a word."""
    with pytest.raises(ParameterError, match=match):
        NeoHookean.from_young_poisson(E, nu)  # type: ignore[arg-type]
    assert NeoHookean.from_young_poisson(np.float32(5e3), np.float64(0.3)).mu > 0


@pytest.mark.parametrize("cls", ALL)
def test_lame_fields_beyond_max_young_are_refused(cls) -> None:
    """mu = lam = 1e300 was taken (E = 1e300 was refused): the stiffness overflowed later."""
    with pytest.raises(ParameterError, match=r"Young's modulus .* must be at most 1e\+30 Pa"):
        cls(1e300, 1e300)
    with pytest.raises(ParameterError, match=r"Young's modulus .* must be at most 1e\+30 Pa"):
        cls(1e30, 1e30)  # E = 2.5e30
    # the largest E taken, at any nu (Neo-Hookean's inversion extension needs nu > -0.217)
    for nu in (-0.999999 if cls is not NeoHookean else -0.2, 0.0, 0.3, 0.4999999):
        cls.from_young_poisson(MAX_YOUNG, nu)


def test_a_young_modulus_below_min_young_is_refused() -> None:
    """E = 1e-300 was taken: a static solve gave a displacement of 1e302, "converged"."""
    with pytest.raises(ParameterError, match=r"must be at least 1e-30 Pa .* got 1e-300"):
        NeoHookean.from_young_poisson(1e-300, 0.3)
    assert NeoHookean.from_young_poisson(MIN_YOUNG, 0.3).mu > 0


@pytest.mark.parametrize(
    ("rho", "match"),
    [
        (1e300, r"density must be at most 1e\+30 kg/m\^3"),
        (0.0, r"density must be a finite number > 0, got 0.0"),
        (-1.0, r"density must be a finite number > 0, got -1.0"),
        (math.nan, r"density must be a finite number > 0, got nan"),
        ("1", r"density must be a number, got '1'"),
        (True, r"density must be a number, got True"),
    ],
)
def test_check_density_refuses_what_no_body_has(rho: object, match: str) -> None:
    with pytest.raises(ParameterError, match=match):
        check_density(rho)  # type: ignore[arg-type]
    check_density(np.float32(1e3))


def test_neo_hookean_j_min_validated() -> None:
    with pytest.raises(ParameterError, match="j_min"):
        NeoHookean(1.0, 1.0, j_min=0.0)
    with pytest.raises(ParameterError, match="j_min"):
        NeoHookean(1.0, 1.0, j_min=1.0)


@pytest.mark.parametrize(
    ("name", "cls"),
    [
        ("linear", LinearElastic),
        ("corotational", Corotational),
        ("corot", Corotational),
        ("stvk", StVK),
        ("StVK", StVK),
        ("neo-hookean", NeoHookean),
        ("neohookean", NeoHookean),
        ("stable-neo-hookean", StableNeoHookean),
    ],
)
def test_material_by_name(name: str, cls) -> None:
    mat = material_by_name(name, E_TEST, NU_TEST)
    assert type(mat) is cls
    assert (mat.mu, mat.lam) == lame_parameters(E_TEST, NU_TEST)


def test_material_by_name_unknown_lists_valid_names() -> None:
    with pytest.raises(ParameterError) as info:
        material_by_name("mooney-rivlin", 1.0, 0.3)
    message = str(info.value)
    assert "mooney-rivlin" in message
    for name in ("linear", "corotational", "stvk", "neo-hookean"):
        assert repr(name) in message
    assert set(MATERIAL_NAMES) >= {"linear", "corotational", "corot", "stvk", "neohookean"}


def test_names() -> None:
    assert LinearElastic.name == "linear"
    assert Corotational.name == "corotational"
    assert StVK.name == "stvk"
    assert NeoHookean.name == "neo-hookean"
    for cls in ALL:
        assert material_by_name(cls.name, 1.0, 0.3).name == cls.name


@pytest.mark.parametrize("cls", ALL)
@pytest.mark.parametrize("shape", [(3, 3), (4, 9), (2, 3, 4)])
def test_bad_shape_rejected(cls, shape: tuple[int, ...]) -> None:
    mat = cls.from_young_poisson(1.0, 0.3)
    for method in (mat.energy, mat.pk1, mat.dpk1):
        with pytest.raises(ParameterError, match="F"):
            method(np.zeros(shape))


# --- derivatives by central finite differences -----------------------------------------


@pytest.mark.parametrize("cls", ALL)
@pytest.mark.parametrize("regime", list(DEFORMATIONS))
def test_pk1_is_energy_gradient(cls, regime: str) -> None:
    mat = cls.from_young_poisson(E_TEST, NU_TEST)
    F = DEFORMATIONS[regime]()
    P = mat.pk1(F)
    assert P.shape == F.shape and P.dtype == np.float64
    # h = 1e-6: truncation ~ h^2 psi''' ~ 1e-9 even at det F = 0.05, rounding ~ 1e-10.
    assert rel_err(fd_pk1(mat, F, 1e-6), P, floor=mat.mu) < 1e-6


@pytest.mark.parametrize("cls", ALL)
@pytest.mark.parametrize("regime", list(DEFORMATIONS))
def test_energy_and_pk1_equals_the_two_calls(cls, regime: str) -> None:
    mat = cls.from_young_poisson(E_TEST, NU_TEST)
    F = DEFORMATIONS[regime]()
    psi, P = mat.energy_and_pk1(F)
    np.testing.assert_allclose(psi, mat.energy(F), rtol=1e-12, atol=1e-12 * mat.mu)
    np.testing.assert_allclose(P, mat.pk1(F), rtol=1e-12, atol=1e-12 * mat.mu)


@pytest.mark.parametrize("cls", ALL)
@pytest.mark.parametrize("regime", list(DEFORMATIONS))
def test_dpk1_is_pk1_derivative(cls, regime: str) -> None:
    mat = cls.from_young_poisson(E_TEST, NU_TEST)
    F = DEFORMATIONS[regime]()
    H = mat.dpk1(F)
    assert H.shape == (F.shape[0], 9, 9) and H.dtype == np.float64
    assert rel_err(fd_dpk1(mat, F, 1e-6), H, floor=mat.mu) < 1e-6


def test_finite_difference_check_detects_a_wrong_stress() -> None:
    """The check is sharp enough to catch a small error (a 1e-4 relative slip)."""
    mat = StVK.from_young_poisson(E_TEST, NU_TEST)
    F = moderate_F()
    assert rel_err(fd_pk1(mat, F, 1e-6), mat.pk1(F) * (1.0 + 1e-4), floor=mat.mu) > 1e-5


@pytest.mark.parametrize("cls", ALL)
def test_dpk1_major_symmetry(cls) -> None:
    mat = cls.from_young_poisson(E_TEST, NU_TEST)
    F = np.concatenate([moderate_F(), near_inversion_F(), inverted_F()])
    H = mat.dpk1(F)
    scale = np.abs(H).max(axis=(1, 2), keepdims=True)
    assert np.all(np.abs(H - np.swapaxes(H, 1, 2)) <= 1e-12 * scale)


# --- rest state, small strain, objectivity ---------------------------------------------


@pytest.mark.parametrize("cls", ALL)
def test_zero_energy_and_stress_at_rest(cls) -> None:
    mat = cls.from_young_poisson(E_TEST, NU_TEST)
    F = np.repeat(np.eye(3)[None], 2, axis=0)
    np.testing.assert_allclose(mat.energy(F), 0.0, atol=1e-12 * mat.mu)
    np.testing.assert_allclose(mat.pk1(F), 0.0, atol=1e-12 * mat.mu)


@pytest.mark.parametrize("cls", ALL)
def test_rest_tangent_is_linear_elasticity(cls) -> None:
    mat = cls.from_young_poisson(E_TEST, NU_TEST)
    lin = LinearElastic.from_young_poisson(E_TEST, NU_TEST)
    F = np.eye(3)[None]
    np.testing.assert_allclose(mat.dpk1(F), lin.dpk1(F), atol=1e-12 * mat.lam)


def test_linear_tangent_known_entries() -> None:
    mu, lam = 0.4, 0.7
    C = LinearElastic(mu, lam).dpk1(np.eye(3)[None])[0]
    assert C[0, 0] == pytest.approx(2 * mu + lam)  # dP_11/dF_11
    assert C[0, 4] == pytest.approx(lam)  # dP_11/dF_22
    assert C[1, 1] == pytest.approx(mu)  # dP_12/dF_12
    assert C[1, 3] == pytest.approx(mu)  # dP_12/dF_21
    assert C[1, 2] == 0.0


@pytest.mark.parametrize("cls", NONLINEAR)
def test_agrees_with_linear_to_second_order(cls) -> None:
    mat = cls.from_young_poisson(E_TEST, NU_TEST)
    lin = LinearElastic.from_young_poisson(E_TEST, NU_TEST)
    G = np.random.default_rng(5).uniform(-1.0, 1.0, (4, 3, 3))

    def gaps(eps: float) -> tuple[float, float]:
        F = np.eye(3) + eps * G
        dP = np.linalg.norm(mat.pk1(F) - lin.pk1(F))
        dpsi = np.linalg.norm(mat.energy(F) - lin.energy(F))
        return dP, dpsi

    (p1, e1), (p2, e2) = gaps(1e-3), gaps(5e-4)
    assert 3.5 <= p1 / p2 <= 4.5  # P difference O(eps^2)
    assert 7.0 <= e1 / e2 <= 9.0  # energy difference O(eps^3)
    assert p1 < 1e-2 * mat.mu


@pytest.mark.parametrize("cls", NONLINEAR)
@pytest.mark.parametrize("regime", list(DEFORMATIONS))
def test_objectivity(cls, regime: str) -> None:
    mat = cls.from_young_poisson(E_TEST, NU_TEST)
    F = DEFORMATIONS[regime]()
    Q = rotations(F.shape[0], seed=11)
    QF = Q @ F
    psi = mat.energy(F)
    np.testing.assert_allclose(mat.energy(QF), psi, rtol=1e-10, atol=1e-12 * mat.mu)
    P = mat.pk1(F)
    np.testing.assert_allclose(mat.pk1(QF), Q @ P, rtol=1e-9, atol=1e-10 * np.abs(P).max())
    H = mat.dpk1(F).reshape(-1, 3, 3, 3, 3)
    QHQ = np.einsum("eia,ekb,eajbl->eijkl", Q, Q, H).reshape(-1, 9, 9)
    np.testing.assert_allclose(mat.dpk1(QF), QHQ, rtol=1e-9, atol=1e-10 * np.abs(H).max())


def test_linear_is_not_objective() -> None:
    """Sanity check that the objectivity test can fail: linear elasticity fails it."""
    mat = LinearElastic.from_young_poisson(E_TEST, NU_TEST)
    F = moderate_F(4)
    Q = rotations(4, seed=11)
    assert not np.allclose(mat.energy(Q @ F), mat.energy(F), rtol=1e-6)


# --- closed forms --------------------------------------------------------------------------


def test_stvk_uniaxial_closed_form() -> None:
    mu, lam, s = 0.4, 0.7, 1.3
    F = np.diag([s, 1.0, 1.0])[None]
    E11 = 0.5 * (s**2 - 1.0)
    mat = StVK(mu, lam)
    assert mat.energy(F)[0] == pytest.approx(mu * E11**2 + 0.5 * lam * E11**2)
    assert mat.pk1(F)[0, 0, 0] == pytest.approx(s * (2 * mu + lam) * E11)
    assert mat.pk1(F)[0, 1, 1] == pytest.approx(lam * E11)


def test_linear_uniaxial_and_shear_closed_forms() -> None:
    """F = diag(1 + a, 1, 1): psi = (mu + lam/2) a^2, P_11 = (2 mu + lam) a, P_22 = lam a;
    simple shear F = I + g e1 e2^T: psi = mu g^2 / 2, P_12 = P_21 = mu g."""
    mu, lam, a, g = 0.4, 0.7, 0.3, 0.2
    mat = LinearElastic(mu, lam)
    F = np.stack([np.diag([1.0 + a, 1.0, 1.0]), np.eye(3)])
    F[1, 0, 1] = g
    psi, P = mat.energy(F), mat.pk1(F)
    np.testing.assert_allclose(psi, [(mu + 0.5 * lam) * a * a, 0.5 * mu * g * g], rtol=1e-14)
    np.testing.assert_allclose(P[0], np.diag([2 * mu + lam, lam, lam]) * a, rtol=1e-14)
    want = np.zeros((3, 3))
    want[0, 1] = want[1, 0] = mu * g
    np.testing.assert_allclose(P[1], want, atol=1e-15)


@pytest.mark.parametrize("s", [(1.4, 0.8, 1.1), (0.6, 1.3, 1.9), (1.2, 0.9, -0.5)])
def test_corotational_stretch_closed_form(s: tuple[float, float, float]) -> None:
    """F = diag(s), turned by random rotations Q: R = Q (sigma_3 < 0 too: the
    inversion-aware polar factor keeps R proper), so psi = mu sum (s_i - 1)^2 +
    lam/2 (sum s_i - 3)^2 and P = Q (2 mu (S - I) + lam (tr S - 3) I)."""
    mu, lam = 0.4, 0.7
    mat = Corotational(mu, lam)
    Q = rotations(4, seed=8)
    S = np.diag(s)
    sig = np.array(s)
    psi = mu * ((sig - 1.0) ** 2).sum() + 0.5 * lam * (sig.sum() - 3.0) ** 2
    P = 2 * mu * (S - np.eye(3)) + lam * (sig.sum() - 3.0) * np.eye(3)
    np.testing.assert_allclose(mat.energy(Q @ S), psi, rtol=1e-12)
    np.testing.assert_allclose(mat.pk1(Q @ S), Q @ P, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("s", [(1.4, 0.8, 1.1), (0.5, 0.5, 2.0), (1.2, 0.9, -0.5)])
def test_stable_neo_hookean_stretch_closed_form(s: tuple[float, float, float]) -> None:
    """Smith et al. 2018, Eq. 14 with mu' = 4/3 mu, lam' = lam + 5/6 mu, alpha =
    1 + 3 mu' / (4 lam'), at F = diag(s): I1 = sum s_i^2, J = prod s_i, psi(I) = 0, and
    P_ii = mu' (1 - 1/(I1 + 1)) s_i + lam' (J - alpha) J / s_i (cof = J F^-T)."""
    mu, lam = 0.4, 0.7
    mat = StableNeoHookean(mu, lam)
    m, l_ = 4.0 * mu / 3.0, lam + 5.0 * mu / 6.0
    alpha = 1.0 + 0.75 * m / l_
    sig = np.array(s)
    I1, J = float((sig**2).sum()), float(sig.prod())

    def psi(i1: float, j: float) -> float:
        return 0.5 * m * (i1 - 3.0) + 0.5 * l_ * (j - alpha) ** 2 - 0.5 * m * math.log(i1 + 1.0)

    F = np.diag(s)[None]
    assert mat.energy(F)[0] == pytest.approx(psi(I1, J) - psi(3.0, 1.0), rel=1e-12)
    P = m * (1.0 - 1.0 / (I1 + 1.0)) * sig + l_ * (J - alpha) * J / sig
    np.testing.assert_allclose(mat.pk1(F)[0], np.diag(P), rtol=1e-12, atol=1e-14)


def test_corotational_invariant_under_pure_rotation() -> None:
    mat = Corotational.from_young_poisson(E_TEST, NU_TEST)
    Q = rotations(5, seed=3)
    np.testing.assert_allclose(mat.energy(Q), 0.0, atol=1e-12)
    np.testing.assert_allclose(mat.pk1(Q), 0.0, atol=1e-12)


def test_neo_hookean_unchanged_above_j_min() -> None:
    mat = NeoHookean.from_young_poisson(E_TEST, NU_TEST)
    F = np.concatenate([moderate_F(), with_singular_values(np.array([[1.0, 1.0, 0.11]]), 7)])
    J = np.linalg.det(F)
    assert np.all(J > mat.j_min)
    I1 = np.einsum("eij,eij->e", F, F)
    logJ = np.log(J)
    psi = 0.5 * mat.mu * (I1 - 3.0) - mat.mu * logJ + 0.5 * mat.lam * logJ**2
    np.testing.assert_allclose(mat.energy(F), psi, rtol=1e-13)
    P = mat.mu * (F - np.swapaxes(np.linalg.inv(F), 1, 2)) + mat.lam * logJ[:, None, None] * (
        np.swapaxes(np.linalg.inv(F), 1, 2)
    )
    np.testing.assert_allclose(mat.pk1(F), P, rtol=1e-10, atol=1e-12 * mat.mu)


def test_neo_hookean_extension_is_c2_at_j_min() -> None:
    mat = NeoHookean.from_young_poisson(E_TEST, NU_TEST)
    F0 = with_singular_values(np.array([[1.3, 0.8, mat.j_min / 1.04]]), 9)
    d = 1e-9
    below = F0 @ np.diag([1.0, 1.0, 1.0 - d])  # J just below j_min
    above = F0 @ np.diag([1.0, 1.0, 1.0 + d])
    assert np.linalg.det(below)[0] < mat.j_min < np.linalg.det(above)[0]
    for method in (mat.energy, mat.pk1, mat.dpk1):
        a, b = method(below), method(above)
        assert np.abs(a - b).max() <= 1e-6 * np.abs(a).max()


# --- degenerate and inverted deformations ----------------------------------------------


def degenerate_F() -> np.ndarray:
    rng = np.random.default_rng(4)
    singular = rng.uniform(-1.0, 1.0, (3, 3, 3))
    singular[:, :, 2] = singular[:, :, 0] + 2.0 * singular[:, :, 1]  # rank 2: J = 0
    rank1 = np.outer([1.0, 2.0, -1.0], [0.5, 0.1, 0.3])[None]
    return np.concatenate(
        [
            singular,
            rank1,
            np.zeros((1, 3, 3)),
            np.diag([1.0, 1.0, 0.0])[None],
            np.diag([1.0, 1.0, -1.0])[None],  # sigma_2 + sigma_3 = 0 exactly
            -np.eye(3)[None],
            np.diag([2.0, 1e-3, -1e-3])[None],
            inverted_F(),
            inverted_F(seed=5) * 3.0,
        ]
    )


@pytest.mark.parametrize("cls", INVERSION_SAFE)
def test_degenerate_and_inverted_are_finite(cls) -> None:
    mat = cls.from_young_poisson(E_TEST, NU_TEST)
    F = degenerate_F()
    J = np.linalg.det(F)
    assert np.all(J <= 1e-12)
    assert np.any(J == 0.0)
    psi, P, H = mat.energy(F), mat.pk1(F), mat.dpk1(F)
    assert np.all(np.isfinite(psi))
    assert np.all(np.isfinite(P))
    assert np.all(np.isfinite(H))


@pytest.mark.parametrize("cls", INVERSION_SAFE)
def test_inversion_raises_energy(cls) -> None:
    """Pushing through flat to inverted costs energy: psi(det < 0) > psi(rest) = 0."""
    mat = cls.from_young_poisson(E_TEST, NU_TEST)
    s3 = np.array([0.5, 0.1, 0.0, -0.1, -0.5])
    F = np.stack([np.diag([1.0, 1.0, s]) for s in s3])
    psi = mat.energy(F)
    assert np.all(psi > 0.0)
    assert np.all(np.diff(psi) > 0.0)


def test_neo_hookean_pushes_inverted_element_back() -> None:
    """The stress on a flat or inverted element points towards growing volume."""
    mat = NeoHookean.from_young_poisson(E_TEST, NU_TEST)
    for s in (0.0, -0.2, -1.0):
        F = np.diag([1.0, 1.0, s])[None]
        assert mat.pk1(F)[0, 2, 2] < 0.0  # dpsi/dF_33 < 0: increasing F_33 lowers psi


def test_neo_hookean_whose_inversion_extension_bends_down_is_refused() -> None:
    """At nu = -0.3 (lam < -mu / (1 - log j_min)) the volume term's continuation below
    j_min was concave: energy -1152 mu at J = -10, a stress pulling an element further
    into inversion, and a squashed box's Newton solve failed. Such a material is refused
    naming the ratio; nu = -0.2 stays, with a convex continuation."""
    from nnwarp.fem.materials import material_by_name

    with pytest.raises(ParameterError, match=r"Poisson's ratio -0\.3 .* above -0\.217"):
        material_by_name("neo-hookean", 1e4, -0.3)
    m = material_by_name("neo-hookean", 1e4, -0.2)
    J = np.linspace(-10.0, 0.09, 50)
    _, _, d2h = m._volume_terms(J)
    assert np.all(d2h > 0)
    F = np.diag([1.0, 1.0, -10.0])[None]  # inverted: the energy stays above its rest value
    assert m.energy(F)[0] > 0

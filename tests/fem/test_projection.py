"""Tests of nnwarp.fem.projection.project_psd."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nnwarp.errors import ParameterError
from nnwarp.fem.materials import NeoHookean
from nnwarp.fem.projection import project_psd


def random_symmetric(m: int, k: int, seed: int) -> np.ndarray:
    A = np.random.default_rng(seed).standard_normal((m, k, k))
    return 0.5 * (A + np.swapaxes(A, 1, 2))


def reference(H: np.ndarray, eps: float) -> np.ndarray:
    """Slow, obvious per-matrix loop."""
    out = np.empty_like(H)
    for e in range(H.shape[0]):
        A = 0.5 * (H[e] + H[e].T)
        w, Q = np.linalg.eigh(A)
        out[e] = Q @ np.diag(np.maximum(w, eps)) @ Q.T
    return out


@pytest.mark.parametrize("k", [2, 9, 12])
@pytest.mark.parametrize("eps", [0.0, 1e-3])
def test_output_psd_and_symmetric(k: int, eps: float) -> None:
    H = random_symmetric(200, k, seed=k)
    P = project_psd(H, eps)
    assert P.shape == H.shape and P.dtype == np.float64
    np.testing.assert_array_equal(P, np.swapaxes(P, 1, 2))
    w = np.linalg.eigvalsh(P)
    assert w.min() >= eps - 1e-12 * max(1.0, np.abs(H).max())
    assert np.linalg.eigvalsh(H).min() < -0.1  # the input really was indefinite


@pytest.mark.parametrize("eps", [0.0, 0.05])
def test_equals_per_matrix_loop(eps: float) -> None:
    H = np.random.default_rng(1).standard_normal((150, 9, 9))  # not symmetric
    np.testing.assert_allclose(project_psd(H, eps), reference(H, eps), rtol=0, atol=1e-12)


def test_psd_matrices_unchanged() -> None:
    rng = np.random.default_rng(2)
    A = rng.standard_normal((100, 9, 6))
    H = A @ np.swapaxes(A, 1, 2)  # PSD, rank 6
    H = 0.5 * (H + np.swapaxes(H, 1, 2))
    w = np.linalg.eigvalsh(H)
    assert w.min() > -1e-12  # numerically PSD, else it would be (harmlessly) clamped
    spd = H + np.eye(9)
    np.testing.assert_array_equal(project_psd(spd), spd)
    np.testing.assert_array_equal(project_psd(spd, eps=0.5), spd)
    np.testing.assert_allclose(project_psd(H), H, rtol=0, atol=1e-12 * np.abs(H).max())


def test_mixed_batch_changes_only_indefinite_members() -> None:
    spd = np.eye(9)[None] * np.arange(1.0, 4.0)[:, None, None]
    indef = random_symmetric(3, 9, seed=3)
    H = np.concatenate([spd, indef])
    P = project_psd(H)
    np.testing.assert_array_equal(P[:3], spd)
    assert not np.allclose(P[3:], indef)


def test_projection_is_nearest_psd_matrix() -> None:
    """Moving along any PSD direction from the projection never gets closer to H."""
    H = random_symmetric(1, 9, seed=4)[0]
    P = project_psd(H[None])[0]
    rng = np.random.default_rng(5)
    d0 = np.linalg.norm(H - P)
    for _ in range(50):
        B = rng.standard_normal((9, 9))
        C = P + 0.1 * B @ B.T
        assert np.linalg.norm(H - C) >= d0 - 1e-12


def test_neo_hookean_tangent_made_psd() -> None:
    """Compressed Neo-Hookean tangents are indefinite; projected ones are PSD."""
    rng = np.random.default_rng(6)
    F = np.eye(3) + 0.4 * rng.uniform(-1.0, 1.0, (500, 3, 3))
    H = NeoHookean.from_young_poisson(1.0, 0.45).dpk1(F)
    assert np.linalg.eigvalsh(H)[:, 0].min() < 0.0
    P = project_psd(H)
    assert np.linalg.eigvalsh(P)[:, 0].min() >= -1e-12 * np.abs(H).max()


def test_empty_batch() -> None:
    assert project_psd(np.zeros((0, 9, 9))).shape == (0, 9, 9)


@pytest.mark.parametrize("shape", [(9, 9), (4, 9, 8), (9,)])
def test_bad_shape_rejected(shape: tuple[int, ...]) -> None:
    with pytest.raises(ParameterError, match="H"):
        project_psd(np.zeros(shape))


@pytest.mark.parametrize("eps", [-1e-3, math.nan, math.inf])
def test_bad_eps_rejected(eps: float) -> None:
    with pytest.raises(ParameterError, match="eps"):
        project_psd(np.eye(3)[None], eps)

"""Numpy inference of the per-node network: shapes, validation, equality with torch."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

from nnwarp.errors import ParameterError
from nnwarp.nn.mlp import MLP
from nnwarp.nn.train import torch_module_from_mlp

torch.set_num_threads(1)


def random_mlp(
    seed: int = 0, sizes: tuple[int, ...] = (7, 16, 16, 3), activation: str = "tanh"
) -> MLP:
    rng = np.random.default_rng(seed)
    pairs = list(zip(sizes[:-1], sizes[1:], strict=True))
    return MLP(
        weights=tuple(rng.normal(scale=1.0 / np.sqrt(i), size=(o, i)) for i, o in pairs),
        biases=tuple(rng.normal(scale=0.1, size=o) for _, o in pairs),
        x_mean=rng.normal(size=sizes[0]),
        x_std=rng.uniform(0.5, 2.0, size=sizes[0]),
        y_mean=rng.normal(size=sizes[-1]),
        y_std=rng.uniform(0.01, 3.0, size=sizes[-1]),
        activation=activation,
        metadata={"material": "neo-hookean"},
    )


def reference(mlp: MLP, x: np.ndarray) -> np.ndarray:
    """The definition, layer by layer, without folding or chunking."""
    h = (x - mlp.x_mean) / mlp.x_std
    for k, (w, b) in enumerate(zip(mlp.weights, mlp.biases, strict=True)):
        h = h @ w.T + b
        if k < len(mlp.weights) - 1:
            h = np.tanh(h) if mlp.activation == "tanh" else np.maximum(h, 0.0)
    return h * mlp.y_std + mlp.y_mean


def test_properties() -> None:
    mlp = random_mlp()
    assert mlp.n_inputs == 7
    assert mlp.n_outputs == 3
    assert mlp.layer_sizes == (7, 16, 16, 3)
    assert mlp.hidden == (16, 16)
    assert all(w.dtype == np.float64 and not w.flags.writeable for w in mlp.weights)


@pytest.mark.parametrize("activation", ["tanh", "relu"])
@pytest.mark.parametrize("n", [1, 5, 2048, 5000])
def test_matches_reference_and_torch(activation: str, n: int) -> None:
    mlp = random_mlp(1, activation=activation)
    x = np.random.default_rng(2).normal(scale=2.0, size=(n, 7))
    y = mlp(x)
    assert y.shape == (n, 3) and y.dtype == np.float64
    np.testing.assert_allclose(y, reference(mlp, x), rtol=0, atol=1e-12)
    with torch.no_grad():
        yt = torch_module_from_mlp(mlp)(torch.from_numpy(x)).numpy()
    assert np.max(np.abs(y - yt)) < 1e-6
    np.testing.assert_allclose(y, yt, rtol=0, atol=1e-12)


def test_deep_net_matches_reference() -> None:
    mlp = random_mlp(3, sizes=(7, 16, 16, 16, 3))
    x = np.random.default_rng(4).normal(size=(300, 7))
    np.testing.assert_allclose(mlp(x), reference(mlp, x), rtol=0, atol=1e-12)


def test_float32_path_is_close() -> None:
    mlp = random_mlp()
    x = np.random.default_rng(5).normal(size=(3000, 7))
    y32 = mlp(x, dtype=np.float32)
    assert y32.dtype == np.float32
    np.testing.assert_allclose(y32, mlp(x), rtol=0, atol=1e-4)


def test_empty_batch_and_list_input() -> None:
    mlp = random_mlp()
    assert mlp(np.zeros((0, 7))).shape == (0, 3)
    row = [[0.1] * 7]
    np.testing.assert_allclose(mlp(row), reference(mlp, np.array(row)), atol=1e-12)


@pytest.mark.parametrize("shape", [(7,), (10, 6), (2, 3, 7)])
def test_rejects_bad_feature_shape(shape: tuple[int, ...]) -> None:
    with pytest.raises(ParameterError, match=r"\(N, 7\)"):
        random_mlp()(np.zeros(shape))


def test_rejects_bad_dtype() -> None:
    with pytest.raises(ParameterError, match="float64 or float32"):
        random_mlp()(np.zeros((2, 7)), dtype=np.int64)


def _parts(mlp: MLP) -> dict:
    return {
        "weights": [w.copy() for w in mlp.weights],
        "biases": [b.copy() for b in mlp.biases],
        "x_mean": mlp.x_mean.copy(),
        "x_std": mlp.x_std.copy(),
        "y_mean": mlp.y_mean.copy(),
        "y_std": mlp.y_std.copy(),
    }


def test_construction_validates() -> None:
    good = _parts(random_mlp())

    bad = dict(good, weights=[good["weights"][0], np.zeros((16, 15)), good["weights"][2]])
    with pytest.raises(ParameterError, match="W1"):
        MLP(**bad)
    bad = dict(good, biases=[good["biases"][0], np.zeros(4), good["biases"][2]])
    with pytest.raises(ParameterError, match="b1"):
        MLP(**bad)
    w0 = good["weights"][0].copy()
    w0[0, 0] = np.nan
    with pytest.raises(ParameterError, match="W0.*non-finite"):
        MLP(**dict(good, weights=[w0, *good["weights"][1:]]))
    with pytest.raises(ParameterError, match="x_std must be positive"):
        MLP(**dict(good, x_std=np.zeros(7)))
    with pytest.raises(ParameterError, match="y_mean has shape"):
        MLP(**dict(good, y_mean=np.zeros(4)))
    with pytest.raises(ParameterError, match="activation"):
        MLP(**good, activation="swish")
    with pytest.raises(ParameterError, match="2 bias vectors"):
        MLP(**dict(good, biases=good["biases"][:2]))
    with pytest.raises(ParameterError, match="at least one layer"):
        MLP(**dict(good, weights=[], biases=[]))


def test_frozen_and_copies_inputs() -> None:
    parts = _parts(random_mlp())
    mlp = MLP(**parts)
    parts["weights"][0][0, 0] = 123.0  # the caller's array, not the net's
    assert mlp.weights[0][0, 0] != 123.0
    with pytest.raises(AttributeError):
        mlp.activation = "relu"  # type: ignore[misc]


def test_runtime_modules_do_not_import_torch() -> None:
    code = (
        "import sys, nnwarp.nn.mlp, nnwarp.nn.netfile; "
        "bad = sorted(m for m in sys.modules if m == 'torch' or m.startswith('torch.')); "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr

"""Training: convergence on a smooth target, determinism, metadata, gradcheck, plots."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from nnwarp.errors import DatasetError, ParameterError
from nnwarp.nn.mlp import MLP
from nnwarp.nn.netfile import load_net, save_net
from nnwarp.nn.train import TrainConfig, plot_history, torch_module_from_mlp, train_mlp

torch.set_num_threads(1)


def smooth_set(n: int, seed: int, nu: float | None = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """Features in [-1.5, 1.5]^6 plus a Poisson column; y = [sin(x0) x1, x2^2, tanh(x3+x4)]."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.5, 1.5, size=(n, 7))
    if nu is not None:
        x[:, 6] = nu
    y = np.stack([np.sin(x[:, 0]) * x[:, 1], x[:, 2] ** 2, np.tanh(x[:, 3] + x[:, 4])], axis=1)
    return x, y


# Few, larger-step updates keep the test fast; METHOD.md's defaults are tested for shape.
FAST = TrainConfig(epochs=5, batch_size=256, lr=1e-2, seed=0)


@pytest.fixture(scope="module")
def trained() -> tuple[MLP, dict, np.ndarray, np.ndarray, np.ndarray]:
    x, y = smooth_set(20_000, seed=0)
    xv, yv = smooth_set(4_000, seed=1)
    mlp, history = train_mlp(
        x, y, xv, yv, FAST, metadata={"material": "neo-hookean"}, progress=False
    )
    return mlp, history, x, xv, yv


def test_learns_smooth_target(trained: tuple) -> None:
    mlp, history, _, xv, yv = trained
    baseline = float(np.mean(yv.var(axis=0)))  # MSE of predicting the mean
    mse = float(np.mean((mlp(xv) - yv) ** 2))
    assert mse < 0.1 * baseline
    assert history["val_mse_physical"][-1] == pytest.approx(mse, rel=1e-9)
    assert history["val_mse"][-1] < 0.1  # standardized units: 1 is the mean predictor
    assert history["val_mse"][-1] < history["val_mse"][0]
    assert history["train_mse"][-1] < history["train_mse"][0]


def test_history_layout(trained: tuple) -> None:
    _, history, *_ = trained
    assert history["epoch"] == [1.0, 2.0, 3.0, 4.0, 5.0]
    for key in ("train_mse", "val_mse", "val_mse_physical", "seconds"):
        assert len(history[key]) == 5
        assert all(np.isfinite(history[key]))


def test_numpy_inference_equals_torch(trained: tuple) -> None:
    mlp, _, _, xv, _ = trained
    x = np.random.default_rng(7).normal(scale=2.0, size=(3000, 7))
    x[:, 6] = np.random.default_rng(8).uniform(0.2, 0.45, size=3000)
    module = torch_module_from_mlp(mlp)
    with torch.no_grad():
        for data in (x, xv):
            yt = module(torch.from_numpy(data)).numpy()
            assert np.max(np.abs(mlp(data) - yt)) < 1e-6


def test_float32_module_matches_within_single_precision(trained: tuple) -> None:
    mlp, _, _, xv, _ = trained
    module = torch_module_from_mlp(mlp, dtype=torch.float32)
    with torch.no_grad():
        yt = module(torch.from_numpy(xv.astype(np.float32))).numpy()
    np.testing.assert_allclose(yt, mlp(xv), atol=1e-4)


def test_metadata(trained: tuple, tmp_path: Path) -> None:
    mlp, history, x, xv, _ = trained
    meta = mlp.metadata
    assert meta["material"] == "neo-hookean"
    assert meta["hidden"] == [16, 16] and meta["activation"] == "tanh"
    np.testing.assert_array_equal(meta["feature_min"], x.min(axis=0))
    np.testing.assert_array_equal(meta["feature_max"], x.max(axis=0))
    np.testing.assert_allclose(meta["feature_p01"], np.percentile(x, 1, axis=0))
    np.testing.assert_allclose(meta["feature_p99"], np.percentile(x, 99, axis=0))
    assert meta["poisson_range"] == [0.3, 0.3]
    assert meta["n_train"] == 20_000 and meta["n_val"] == 4_000
    assert meta["seed"] == 0 and meta["epochs"] == 5
    assert meta["final_val_loss"] == history["val_mse"][-1]
    assert meta["final_train_loss"] == history["train_mse"][-1]
    assert meta["torch_version"] == torch.__version__
    assert meta["dataset_checksum"].startswith("sha256:")
    assert meta["train_config"]["batch_size"] == 256
    # A trained net carries every key the file format documents, and survives a save.
    back = load_net(
        save_net(tmp_path / "nh.npz", mlp), expect_material="neo-hookean", require_metadata=True
    )
    np.testing.assert_array_equal(back(xv), mlp(xv))


def test_constant_column_is_only_centered(trained: tuple) -> None:
    mlp, *_ = trained
    assert mlp.x_std[6] == 1.0
    assert mlp.x_mean[6] == pytest.approx(0.3)
    # A Poisson ratio a little off the training value changes the output a little.
    x = np.zeros((1, 7))
    x[0, 6] = 0.3
    x2 = x.copy()
    x2[0, 6] = 0.31
    assert np.max(np.abs(mlp(x2) - mlp(x))) < 0.5


def test_given_metadata_is_kept_but_computed_keys_win() -> None:
    x, y = smooth_set(600, seed=3, nu=None)
    mlp, _ = train_mlp(
        x,
        y,
        x[:100],
        y[:100],
        TrainConfig(epochs=1, batch_size=128),
        metadata={"material": "stvk", "n_train": -1, "dataset_checksum": "abc"},
        progress=False,
    )
    assert mlp.metadata["material"] == "stvk"
    assert mlp.metadata["n_train"] == 600
    assert mlp.metadata["dataset_checksum"] == "abc"
    assert mlp.metadata["poisson_range"] == [x[:, 6].min(), x[:, 6].max()]


def _small_run(seed: int, progress: bool = False) -> MLP:
    x, y = smooth_set(2_000, seed=5)
    config = TrainConfig(hidden=(8, 8), epochs=2, batch_size=128, seed=seed)
    mlp, _ = train_mlp(x, y, x[:200], y[:200], config, progress=progress)
    return mlp


def test_deterministic_for_a_seed() -> None:
    torch.manual_seed(123)  # the global RNG must not matter
    a = _small_run(seed=4)
    torch.manual_seed(456)
    b = _small_run(seed=4)
    c = _small_run(seed=5)
    for wa, wb in zip(a.weights + a.biases, b.weights + b.biases, strict=True):
        np.testing.assert_array_equal(wa, wb)
    assert not np.array_equal(a.weights[0], c.weights[0])


def test_training_leaves_the_global_torch_rng_alone_and_the_weights_as_before() -> None:
    """The layers drew their discarded Kaiming init from the global torch RNG, so after
    ``torch.manual_seed(123)`` a ``train_mlp`` call changed the next ``torch.rand(3)``
    from [0.2961, 0.5166, 0.2517] to [0.3913, 0.8494, 0.0280]. The trained weights are
    those of the code before the fix (values printed by it)."""
    x, y = smooth_set(300, seed=2)
    xv, yv = smooth_set(60, seed=3)
    torch.manual_seed(123)
    before = torch.get_rng_state().clone()
    mlp, _ = train_mlp(x, y, xv, yv, TrainConfig(epochs=2, batch_size=64, seed=5), progress=False)
    assert torch.equal(torch.get_rng_state(), before)
    torch_module_from_mlp(mlp)
    assert torch.equal(torch.get_rng_state(), before)
    np.testing.assert_allclose(
        mlp.weights[0][0, :3],
        [0.15424148253538678, -0.2543886003783724, -0.1518927924457961],
        rtol=1e-12,
    )
    np.testing.assert_allclose(
        mlp.biases[-1],
        [-0.0002931080317160211, -0.003036633982267042, -0.0020968770392944154],
        rtol=1e-12,
    )


def test_a_numpy_integer_seed_trains_and_checkpoints_like_the_int(tmp_path: Path) -> None:
    """``TrainConfig(seed=np.int64(3))`` was accepted, then ``train_mlp`` failed in
    ``torch.Generator().manual_seed`` (TypeError: an integer is required), and a
    checkpoint's key would have failed in ``json.dumps``."""
    config = TrainConfig(hidden=(8,), epochs=1, batch_size=100, seed=np.int64(3))
    assert type(config.seed) is int
    x, y = smooth_set(200, seed=7)
    got, _ = train_mlp(
        x, y, x, y, config, progress=False, checkpoint=tmp_path / "net.checkpoint.npz"
    )
    want, _ = train_mlp(
        x, y, x, y, TrainConfig(hidden=(8,), epochs=1, batch_size=100, seed=3), progress=False
    )
    np.testing.assert_array_equal(got.weights[0], want.weights[0])


def test_progress_bar_and_threads_restored(capsys: pytest.CaptureFixture[str]) -> None:
    before = torch.get_num_threads()
    x, y = smooth_set(500, seed=6)
    train_mlp(x, y, x, y, TrainConfig(epochs=2, batch_size=100, threads=2), progress=True)
    assert torch.get_num_threads() == before
    assert "epoch 2/2" in capsys.readouterr().err


def test_default_config_matches_method() -> None:
    c = TrainConfig()
    assert (c.hidden, c.activation, c.lr, c.betas, c.eps) == (
        (16, 16),
        "tanh",
        1e-3,
        (0.9, 0.999),
        1e-8,
    )
    assert (c.batch_size, c.epochs) == (1024, 10)
    assert TrainConfig(hidden=[16, 16, 16]).hidden == (16, 16, 16)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"hidden": ()}, "hidden"),
        ({"hidden": (16, 0)}, "hidden"),
        ({"activation": "swish"}, "activation"),
        ({"lr": 0.0}, "lr"),
        ({"betas": (0.9, 1.0)}, "betas"),
        ({"eps": -1.0}, "eps"),
        ({"batch_size": 0}, "batch_size"),
        ({"epochs": 0}, "epochs"),
        ({"threads": 0}, "threads"),
    ],
)
def test_config_validation(kwargs: dict, pattern: str) -> None:
    with pytest.raises(ParameterError, match=pattern):
        TrainConfig(**kwargs)


def test_dataset_validation() -> None:
    x, y = smooth_set(50, seed=0)
    with pytest.raises(DatasetError, match="training set: 50 feature rows but 49"):
        train_mlp(x, y[:49], x, y, progress=False)
    bad = x.copy()
    bad[7, 2] = np.nan
    with pytest.raises(DatasetError, match="validation set: features .*row 7"):
        train_mlp(x, y, bad, y, progress=False)
    with pytest.raises(DatasetError, match="no samples"):
        train_mlp(x, y, x[:0], y[:0], progress=False)
    with pytest.raises(DatasetError, match="validation set has 6 features"):
        train_mlp(x, y, x[:, :6], y, progress=False)


def test_gradcheck_torch_module() -> None:
    rng = np.random.default_rng(11)
    sizes = (7, 16, 16, 3)
    pairs = list(zip(sizes[:-1], sizes[1:], strict=True))
    mlp = MLP(
        weights=tuple(rng.normal(scale=0.5, size=(o, i)) for i, o in pairs),
        biases=tuple(rng.normal(scale=0.1, size=o) for _, o in pairs),
        x_mean=rng.normal(size=7),
        x_std=rng.uniform(0.5, 2.0, size=7),
        y_mean=rng.normal(size=3),
        y_std=rng.uniform(0.5, 2.0, size=3),
    )
    module = torch_module_from_mlp(mlp)
    x = torch.from_numpy(rng.normal(size=(6, 7))).requires_grad_(True)
    assert torch.autograd.gradcheck(module, (x,), eps=1e-6, atol=1e-6)
    # Parameters too: the loss gradient with respect to every weight and bias.
    params = {k: v.detach().clone().requires_grad_(True) for k, v in module.named_parameters()}
    names = list(params)

    def of_params(*values: torch.Tensor) -> torch.Tensor:
        out = torch.func.functional_call(module, dict(zip(names, values, strict=True)), (x,))
        return out.square().sum()

    assert torch.autograd.gradcheck(of_params, tuple(params.values()), eps=1e-6, atol=1e-6)


def test_plot_history(trained: tuple, tmp_path: Path) -> None:
    _, history, *_ = trained
    out = plot_history(history, tmp_path / "loss.png")
    assert out == tmp_path / "loss.png"
    data = out.read_bytes()
    assert len(data) > 1000 and data[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["loss.png"]
    with pytest.raises(ParameterError, match="val_mse"):
        plot_history({"train_mse": [1.0]}, tmp_path / "x.png")


def _weights(mlp: MLP) -> list[np.ndarray]:
    return [*mlp.weights, *mlp.biases]


def test_an_interrupted_training_resumes_to_the_uninterrupted_net(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Stopped in the middle of epoch 2, a rerun resumes after epoch 1 from the
    checkpoint and ends with the uninterrupted run's weights and history, bit for bit."""
    x, y = smooth_set(2_000, seed=2)
    xv, yv = smooth_set(400, seed=3)
    config = TrainConfig(epochs=3, batch_size=200, lr=1e-2, seed=1)
    straight, history = train_mlp(x, y, xv, yv, config, progress=False)

    checkpoint = tmp_path / "net.checkpoint.npz"
    adam_step = torch.optim.Adam.step
    calls = {"n": 0}

    def interrupted_in_epoch_2(self, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003
        calls["n"] += 1
        if calls["n"] == 13:  # 10 batches an epoch
            raise KeyboardInterrupt
        return adam_step(self, *args, **kwargs)

    monkeypatch.setattr(torch.optim.Adam, "step", interrupted_in_epoch_2)
    with pytest.raises(KeyboardInterrupt):
        train_mlp(x, y, xv, yv, config, progress=False, checkpoint=checkpoint)
    monkeypatch.setattr(torch.optim.Adam, "step", adam_step)
    assert checkpoint.exists()

    resumed, resumed_history = train_mlp(x, y, xv, yv, config, progress=True, checkpoint=checkpoint)
    for a, b in zip(_weights(straight), _weights(resumed), strict=True):
        np.testing.assert_array_equal(a, b)
    for key in ("epoch", "train_mse", "val_mse", "val_mse_physical"):
        assert resumed_history[key] == history[key]

    # The finished checkpoint extends to more epochs: the 4-epoch run's net.
    four = TrainConfig(epochs=4, batch_size=200, lr=1e-2, seed=1)
    longer, _ = train_mlp(x, y, xv, yv, four, progress=False)
    extended, _ = train_mlp(x, y, xv, yv, four, progress=False, checkpoint=checkpoint)
    for a, b in zip(_weights(longer), _weights(extended), strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_checkpoint_of_another_training_is_refused(tmp_path: Path) -> None:
    x, y = smooth_set(500, seed=2)
    config = TrainConfig(epochs=2, batch_size=100, seed=1)
    checkpoint = tmp_path / "net.checkpoint.npz"
    train_mlp(x, y, x, y, config, progress=False, checkpoint=checkpoint)
    other_lr = TrainConfig(epochs=2, batch_size=100, seed=1, lr=2e-3)
    with pytest.raises(ParameterError, match=r"another training \(it differs in config\)"):
        train_mlp(x, y, x, y, other_lr, progress=False, checkpoint=checkpoint)
    with pytest.raises(ParameterError, match="differs in train_checksum, val_checksum"):
        train_mlp(x + 1.0, y, x + 1.0, y, config, progress=False, checkpoint=checkpoint)
    with pytest.raises(ParameterError, match="finished 2 epochs, more than the 1 asked"):
        one = TrainConfig(epochs=1, batch_size=100, seed=1)
        train_mlp(x, y, x, y, one, progress=False, checkpoint=checkpoint)
    checkpoint.write_bytes(b"not a zip")
    with pytest.raises(ParameterError, match=r"not a valid \.npz checkpoint.*remove .* afresh"):
        train_mlp(x, y, x, y, config, progress=False, checkpoint=checkpoint)

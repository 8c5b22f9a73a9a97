"""Training the per-node NNWarp network with torch (docs/pipeline.md).

A fully connected net ``7 -> 16 -> 16 -> 3`` (tanh hidden layers, linear output) is fit
to the per-node targets by minimizing the mean squared error with Adam (lr 1e-3, betas
(0.9, 0.999), eps 1e-8), minibatches of 1024 and about 10 epochs, no dropout.

Inputs and targets are standardized with the training set's per-column mean and
standard deviation (population std). A column whose std is below ``std_floor`` (a
constant column, such as a single Poisson ratio) is only centered, with scale 1, so it
neither divides by zero nor turns a small change at run time into a huge input. Losses
are reported in these standardized units, and the validation loss also in physical
units.

Training runs in float64: the network is tiny, so this costs little, and the numpy
inference in :mod:`nnwarp.nn.mlp` then reproduces the torch model to round-off.
Initialization (Glorot-uniform weights, zero biases) and shuffling draw from one
``torch.Generator`` seeded with ``config.seed``; the global torch RNG is not touched, so
a seed fixes the result.

torch is imported by this module only; the runtime path (``mlp``, ``netfile``) does not
need it.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from nnwarp.errors import DatasetError, ParameterError, TrainingError
from nnwarp.files import atomic_path
from nnwarp.nn.checkpoint import load_checkpoint, save_checkpoint
from nnwarp.nn.mlp import ACTIVATIONS, MLP

__all__ = ["TorchMLP", "TrainConfig", "plot_history", "torch_module_from_mlp", "train_mlp"]

_TORCH_ACTIVATIONS: dict[str, type[torch.nn.Module]] = {
    "tanh": torch.nn.Tanh,
    "relu": torch.nn.ReLU,
}

# Rows per forward pass when evaluating losses over a whole set (bounded memory).
_EVAL_CHUNK = 65536


@dataclass(frozen=True)
class TrainConfig:
    """Hyper-parameters of :func:`train_mlp` (defaults: docs/pipeline.md).

    Parameters
    ----------
    hidden : tuple of int
        Hidden-layer widths; ``(16, 16)`` for co-rotational and Neo-Hookean,
        ``(16, 16, 16)`` for StVK.
    activation : str
        Hidden activation, ``"tanh"`` (or ``"relu"``).
    lr : float
        Adam learning rate.
    betas : tuple of float
        Adam moment decay rates.
    eps : float
        Adam denominator offset.
    batch_size : int
        Minibatch size.
    epochs : int
        Passes over the training set.
    seed : int
        Seed of initialization and shuffling.
    threads : int, optional
        torch intra-op threads during training; ``None`` leaves torch's setting alone.
    std_floor : float
        A column whose standard deviation is below this is treated as constant and
        standardized with scale 1 (centering only).
    """

    hidden: tuple[int, ...] = (16, 16)
    activation: str = "tanh"
    lr: float = 1e-3
    betas: tuple[float, float] = (0.9, 0.999)
    eps: float = 1e-8
    batch_size: int = 1024
    epochs: int = 10
    seed: int = 0
    threads: int | None = None
    std_floor: float = 1e-8

    def __post_init__(self) -> None:
        hidden = tuple(self.hidden)
        if len(hidden) == 0 or not all(
            isinstance(h, int | np.integer) and not isinstance(h, bool) and h > 0 for h in hidden
        ):
            raise ParameterError(f"hidden must be positive layer widths, got {self.hidden}")
        object.__setattr__(self, "hidden", tuple(int(h) for h in hidden))
        object.__setattr__(self, "betas", tuple(float(b) for b in self.betas))
        if self.activation not in _TORCH_ACTIVATIONS or self.activation not in ACTIVATIONS:
            raise ParameterError(
                f"activation {self.activation!r} is not one of {sorted(_TORCH_ACTIVATIONS)}"
            )
        if not (self.lr > 0 and math.isfinite(self.lr)):
            raise ParameterError(f"lr must be positive, got {self.lr}")
        if len(self.betas) != 2 or not all(0.0 <= b < 1.0 for b in self.betas):
            raise ParameterError(f"betas must be two numbers in [0, 1), got {self.betas}")
        if not self.eps > 0:
            raise ParameterError(f"eps must be positive, got {self.eps}")
        if not (isinstance(self.batch_size, int) and self.batch_size > 0):
            raise ParameterError(f"batch_size must be a positive integer, got {self.batch_size}")
        if not (isinstance(self.epochs, int) and self.epochs > 0):
            raise ParameterError(f"epochs must be a positive integer, got {self.epochs}")
        if self.threads is not None and not (isinstance(self.threads, int) and self.threads > 0):
            raise ParameterError(f"threads must be a positive integer or None, got {self.threads}")
        if not self.std_floor > 0:
            raise ParameterError(f"std_floor must be positive, got {self.std_floor}")
        seed = self.seed  # torch's generator takes [0, 2**64), -1 was 2**64 - 1's alias
        if (
            isinstance(seed, bool)
            or not isinstance(seed, int | np.integer)
            or not 0 <= seed < 2**63
        ):
            raise ParameterError(f"seed must be >= 0 and an integer below 2**63, got {seed!r}")
        # a numpy integer broke torch.Generator.manual_seed and json.dumps
        object.__setattr__(self, "seed", int(seed))


def _tensor(value: np.ndarray, dtype: torch.dtype) -> torch.Tensor:
    """A torch copy of ``value`` (MLP arrays are read-only, which torch cannot wrap)."""
    return torch.from_numpy(np.array(value, dtype=np.float64)).to(dtype)


class TorchMLP(torch.nn.Module):
    """The torch twin of :class:`~nnwarp.nn.mlp.MLP`, in physical units.

    ``forward`` standardizes the input, applies ``core`` (the trainable layers) and
    de-standardizes the output, exactly as ``MLP.__call__`` does.

    Parameters
    ----------
    sizes : sequence of int
        Layer widths from input to output, e.g. ``(7, 16, 16, 3)``.
    activation : str
        Hidden activation name.
    x_mean, x_std : (n_inputs,) array_like
        Input standardization.
    y_mean, y_std : (n_outputs,) array_like
        Output standardization.
    dtype : torch.dtype
        Parameter dtype (float64 by default).
    """

    def __init__(
        self,
        sizes: tuple[int, ...],
        activation: str,
        x_mean: np.ndarray,
        x_std: np.ndarray,
        y_mean: np.ndarray,
        y_std: np.ndarray,
        dtype: torch.dtype = torch.float64,
    ) -> None:
        super().__init__()
        layers: list[torch.nn.Module] = []
        for k, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
            layers.append(torch.nn.Linear(n_in, n_out, dtype=dtype))
            if k < len(sizes) - 2:
                layers.append(_TORCH_ACTIVATIONS[activation]())
        self.core = torch.nn.Sequential(*layers)
        self.activation = activation
        for name, value in (
            ("x_mean", x_mean),
            ("x_std", x_std),
            ("y_mean", y_mean),
            ("y_std", y_std),
        ):
            self.register_buffer(name, _tensor(value, dtype))

    def linears(self) -> list[torch.nn.Linear]:
        """The affine layers of ``core``, input to output."""
        return [m for m in self.core if isinstance(m, torch.nn.Linear)]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Map ``(N, n_inputs)`` physical features to ``(N, n_outputs)`` physical outputs."""
        z = (x - self.x_mean) / self.x_std
        return self.core(z) * self.y_std + self.y_mean

    def to_mlp(self, metadata: dict[str, Any] | None = None) -> MLP:
        """Copy the parameters into a numpy :class:`~nnwarp.nn.mlp.MLP` (float64)."""

        def arr(t: torch.Tensor) -> np.ndarray:
            return t.detach().cpu().to(torch.float64).numpy().copy()

        lin = self.linears()
        return MLP(
            weights=tuple(arr(m.weight) for m in lin),
            biases=tuple(arr(m.bias) for m in lin),
            x_mean=arr(self.x_mean),
            x_std=arr(self.x_std),
            y_mean=arr(self.y_mean),
            y_std=arr(self.y_std),
            activation=self.activation,
            metadata=dict(metadata or {}),
        )


def _module_to_fill(
    sizes: tuple[int, ...],
    activation: str,
    standardization: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    dtype: torch.dtype,
) -> TorchMLP:
    """A `TorchMLP` whose parameters the caller overwrites, built without moving the
    global torch RNG (each ``torch.nn.Linear`` draws its own initialization from it).

    ``standardization`` is (x_mean, x_std, y_mean, y_std), see `TorchMLP`.
    """
    with torch.random.fork_rng(devices=[]):
        return TorchMLP(sizes, activation, *standardization, dtype)


def torch_module_from_mlp(mlp: MLP, dtype: torch.dtype = torch.float64) -> TorchMLP:
    """Build the torch module that computes the same function as ``mlp``.

    Parameters
    ----------
    mlp : MLP
        A numpy network.
    dtype : torch.dtype
        Parameter dtype of the module.

    Returns
    -------
    TorchMLP
        Module whose ``forward`` maps ``(N, 7)`` features to ``(N, 3)`` outputs, equal to
        ``mlp(features)`` to round-off in float64.
    """
    standardization = (mlp.x_mean, mlp.x_std, mlp.y_mean, mlp.y_std)
    module = _module_to_fill(mlp.layer_sizes, mlp.activation, standardization, dtype)
    with torch.no_grad():
        for lin, w, b in zip(module.linears(), mlp.weights, mlp.biases, strict=True):
            lin.weight.copy_(_tensor(w, dtype))
            lin.bias.copy_(_tensor(b, dtype))
    return module


def _check_xy(name: str, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(x)
    y = np.asarray(y)
    if x.ndim != 2 or y.ndim != 2:
        raise DatasetError(
            f"{name}: features and targets must be 2-D, got shapes {x.shape} and {y.shape}"
        )
    if x.shape[0] != y.shape[0]:
        raise DatasetError(
            f"{name}: {x.shape[0]} feature rows but {y.shape[0]} target rows; they must match"
        )
    if x.shape[0] == 0:
        raise DatasetError(f"{name}: no samples")
    for what, a in (("features", x), ("targets", y)):
        if a.dtype.kind not in "fiu":
            raise DatasetError(f"{name}: {what} must be numeric, got dtype {a.dtype}")
        bad = ~np.isfinite(a)
        if bad.any():
            row = int(np.argwhere(bad)[0, 0])
            raise DatasetError(f"{name}: {what} hold non-finite values (first at row {row})")
    return x.astype(np.float64, copy=False), y.astype(np.float64, copy=False)


def _standardization(a: np.ndarray, floor: float) -> tuple[np.ndarray, np.ndarray]:
    """Column means and standard deviations of ``(N, d)`` data, ``(d,)`` each.

    A column whose std is below ``floor`` (constant, e.g. one Poisson ratio) gets scale
    1: it is only centered. Dividing by the floor instead would blow any later deviation
    from the training value up by ``1 / floor`` and saturate the first layer.
    """
    mean = a.mean(axis=0)
    std = a.std(axis=0)
    std = np.where(std < floor, 1.0, std)
    return mean, std


def _glorot_(weight: torch.Tensor, gen: torch.Generator) -> None:
    fan_out, fan_in = weight.shape
    bound = math.sqrt(6.0 / (fan_in + fan_out))
    u = torch.rand(weight.shape, generator=gen, dtype=weight.dtype)
    weight.copy_((2.0 * u - 1.0) * bound)


def _mse(core: torch.nn.Module, x: torch.Tensor, y: torch.Tensor) -> float:
    """Mean squared error of ``core`` over a whole (standardized) set, in chunks."""
    total = 0.0
    with torch.no_grad():
        for s in range(0, x.shape[0], _EVAL_CHUNK):
            d = core(x[s : s + _EVAL_CHUNK]) - y[s : s + _EVAL_CHUNK]
            total += float(torch.sum(d * d))
    return total / (x.shape[0] * y.shape[1])


def train_mlp(
    x_train: np.ndarray,
    y_train: np.ndarray,
    x_val: np.ndarray,
    y_val: np.ndarray,
    config: TrainConfig | None = None,
    metadata: dict[str, Any] | None = None,
    progress: bool = True,
    checkpoint: str | os.PathLike[str] | None = None,
) -> tuple[MLP, dict[str, list[float]]]:
    """Fit the per-node network to ``(features, target)`` pairs.

    Parameters
    ----------
    x_train : (N, 7) array_like
        Training features (`nnwarp.nn.features`; column 6 is the Poisson ratio).
    y_train : (N, 3) array_like
        Training targets, in physical units.
    x_val : (M, 7) array_like
        Validation features.
    y_val : (M, 3) array_like
        Validation targets.
    config : TrainConfig, optional
        Hyper-parameters; ``TrainConfig()`` by default.
    metadata : dict, optional
        Provenance to store with the net: ``material``, ``dataset_checksum`` and, when
        the features are not NNWarp's, ``poisson_range``. Keys the trainer computes
        (``feature_min``, ``n_train``, losses, ...) replace same-named keys given here.
    progress : bool
        Show a tqdm bar over the minibatches of each epoch.
    checkpoint : path, optional
        Write the trainer's state there after every epoch (`nnwarp.nn.checkpoint`), and
        resume from it when it exists: the result is the uninterrupted run's, bit for
        bit. A checkpoint of another configuration or other data is refused. It is left
        in place; the caller removes it once the net is written.

    Returns
    -------
    mlp : MLP
        The trained network (float64), with metadata filled in.
    history : dict of str to list of float
        One entry per epoch: ``epoch`` (1-based), ``train_mse`` and ``val_mse``
        (standardized units, evaluated after the epoch over the whole set),
        ``val_mse_physical`` (physical units) and ``seconds`` (wall time).

    Raises
    ------
    DatasetError
        If shapes disagree, a set is empty or a value is not finite.
    ParameterError
        If ``config`` is invalid.
    """
    config = TrainConfig() if config is None else config
    x_train, y_train = _check_xy("training set", x_train, y_train)
    x_val, y_val = _check_xy("validation set", x_val, y_val)
    if x_val.shape[1] != x_train.shape[1] or y_val.shape[1] != y_train.shape[1]:
        raise DatasetError(
            f"validation set has {x_val.shape[1]} features and {y_val.shape[1]} targets, "
            f"training set {x_train.shape[1]} and {y_train.shape[1]}"
        )

    x_mean, x_std = _standardization(x_train, config.std_floor)
    y_mean, y_std = _standardization(y_train, config.std_floor)

    old_threads = torch.get_num_threads()
    if config.threads is not None:
        torch.set_num_threads(config.threads)
    try:
        module, history = _fit(
            config,
            (x_train, y_train, x_val, y_val),
            (x_mean, x_std, y_mean, y_std),
            progress,
            None if checkpoint is None else Path(checkpoint),
        )
    finally:
        if config.threads is not None:
            torch.set_num_threads(old_threads)

    meta = dict(metadata or {})
    meta.update(_computed_metadata(config, x_train, x_val, history))
    if "poisson_range" not in meta and x_train.shape[1] == 7:
        meta["poisson_range"] = [float(x_train[:, 6].min()), float(x_train[:, 6].max())]
    if "dataset_checksum" not in meta:
        meta["dataset_checksum"] = _checksum(x_train, y_train)
    return module.to_mlp(meta), history


def _resume_key(config: TrainConfig, sets: tuple[np.ndarray, ...]) -> dict[str, Any]:
    """What a checkpoint must share with this training to be resumed (all but the
    epoch count and the thread count, which change no epoch's result)."""
    settings = {k: v for k, v in asdict(config).items() if k not in ("epochs", "threads")}
    x_train, y_train, x_val, y_val = sets
    return {
        "config": json.loads(json.dumps(settings)),
        "train_checksum": _checksum(x_train, y_train),
        "val_checksum": _checksum(x_val, y_val),
    }


def _fit(
    config: TrainConfig,
    sets: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    standardization: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    progress: bool,
    checkpoint: Path | None,
) -> tuple[TorchMLP, dict[str, list[float]]]:
    """Train from scratch, or from ``checkpoint``; ``sets`` is (x_train, y_train, x_val,
    y_val), ``standardization`` (x_mean, x_std, y_mean, y_std)."""
    x_train, y_train, x_val, y_val = sets
    x_mean, x_std, y_mean, y_std = standardization
    dtype = torch.float64
    gen = torch.Generator().manual_seed(config.seed)
    sizes = (x_train.shape[1], *config.hidden, y_train.shape[1])
    module = _module_to_fill(sizes, config.activation, standardization, dtype)
    with torch.no_grad():
        for lin in module.linears():
            _glorot_(lin.weight, gen)
            lin.bias.zero_()

    xt = torch.as_tensor((x_train - x_mean) / x_std, dtype=dtype)
    yt = torch.as_tensor((y_train - y_mean) / y_std, dtype=dtype)
    xv = torch.as_tensor((x_val - x_mean) / x_std, dtype=dtype)
    yv = torch.as_tensor((y_val - y_mean) / y_std, dtype=dtype)
    # Physical-unit validation MSE = mean over columns of std_j^2 * standardized MSE_j.
    y_var = torch.as_tensor(y_std**2, dtype=dtype)

    core = module.core
    optimizer = torch.optim.Adam(
        core.parameters(), lr=config.lr, betas=config.betas, eps=config.eps
    )
    n = xt.shape[0]
    n_batches = -(-n // config.batch_size)
    history: dict[str, list[float]] = {
        "epoch": [],
        "train_mse": [],
        "val_mse": [],
        "val_mse_physical": [],
        "seconds": [],
    }
    done = 0
    key = None if checkpoint is None else _resume_key(config, sets)
    if checkpoint is not None and checkpoint.exists():
        done, history = load_checkpoint(checkpoint, key, config.epochs, core, optimizer, gen)
        if progress:
            tqdm.write(f"resuming from {checkpoint}: {done} of {config.epochs} epochs done")
    for epoch in range(done + 1, config.epochs + 1):
        t0 = time.perf_counter()
        perm = torch.randperm(n, generator=gen)
        bar = tqdm(
            range(n_batches),
            desc=f"epoch {epoch}/{config.epochs}",
            unit="batch",
            disable=not progress,
            leave=True,
        )
        core.train()
        for i in bar:
            idx = perm[i * config.batch_size : (i + 1) * config.batch_size]
            optimizer.zero_grad(set_to_none=True)
            loss = torch.nn.functional.mse_loss(core(xt[idx]), yt[idx])
            loss.backward()
            optimizer.step()
        core.eval()
        train_mse = _mse(core, xt, yt)
        with torch.no_grad():
            per_col = torch.zeros(yv.shape[1], dtype=dtype)
            for s in range(0, xv.shape[0], _EVAL_CHUNK):
                d = core(xv[s : s + _EVAL_CHUNK]) - yv[s : s + _EVAL_CHUNK]
                per_col += torch.sum(d * d, dim=0)
            per_col /= xv.shape[0]
        val_mse = float(per_col.mean())
        val_phys = float((per_col * y_var).mean())
        if not (np.isfinite(train_mse) and np.isfinite(val_mse)):
            bar.close()  # (the net's weights were refused later, unsaid why: "W0 holds nan")
            raise TrainingError(
                f"training diverged at epoch {epoch}: the training MSE is {train_mse:.3g},"
                f" the validation MSE {val_mse:.3g}; nothing written (lower the learning"
                f" rate, {config.lr:g} now)"
            )
        history["epoch"].append(float(epoch))
        history["train_mse"].append(train_mse)
        history["val_mse"].append(val_mse)
        history["val_mse_physical"].append(val_phys)
        history["seconds"].append(time.perf_counter() - t0)
        bar.set_postfix(train=f"{train_mse:.3e}", val=f"{val_mse:.3e}")
        bar.close()
        if checkpoint is not None:
            save_checkpoint(checkpoint, key, epoch, core, optimizer, gen, history)
    return module, history


def _computed_metadata(
    config: TrainConfig,
    x_train: np.ndarray,
    x_val: np.ndarray,
    history: dict[str, list[float]],
) -> dict[str, Any]:
    p01, p99 = np.percentile(x_train, [1.0, 99.0], axis=0)
    meta: dict[str, Any] = {
        "hidden": list(config.hidden),
        "activation": config.activation,
        "feature_min": x_train.min(axis=0).tolist(),
        "feature_max": x_train.max(axis=0).tolist(),
        "feature_p01": p01.tolist(),
        "feature_p99": p99.tolist(),
        "n_train": int(x_train.shape[0]),
        "n_val": int(x_val.shape[0]),
        "seed": config.seed,
        "epochs": config.epochs,
        "train_config": {
            k: list(v) if isinstance(v, tuple) else v for k, v in asdict(config).items()
        },
        "final_train_loss": history["train_mse"][-1],
        "final_val_loss": history["val_mse"][-1],
        "final_val_mse_physical": history["val_mse_physical"][-1],
        "torch_version": torch.__version__,
        "numpy_version": np.__version__,
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
    }
    return meta


def _checksum(x: np.ndarray, y: np.ndarray) -> str:
    """SHA-256 of the training arrays (float64, C order), as ``"sha256:<hex>"``."""
    h = hashlib.sha256()
    for a in (x, y):
        a = np.ascontiguousarray(a, dtype=np.float64)
        h.update(str(a.shape).encode())
        h.update(a.data)
    return f"sha256:{h.hexdigest()}"


def plot_history(history: dict[str, list[float]], path_png: str | os.PathLike[str]) -> Path:
    """Plot training and validation MSE per epoch (log scale) to a PNG, atomically.

    Parameters
    ----------
    history : dict
        As returned by :func:`train_mlp` (``epoch``, ``train_mse``, ``val_mse``).
    path_png : str or os.PathLike
        Destination PNG; written to a temporary file in the same directory first and
        moved into place with :func:`os.replace`.

    Returns
    -------
    pathlib.Path
        The path written.

    Raises
    ------
    ParameterError
        If ``history`` lacks the curves or they are empty.
    """
    # Figure + Agg canvas directly: no pyplot global state, no backend switch.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    for key in ("train_mse", "val_mse"):
        if not history.get(key):
            raise ParameterError(f"history has no {key!r} values to plot")
    train = np.asarray(history["train_mse"], dtype=np.float64)
    val = np.asarray(history["val_mse"], dtype=np.float64)
    epochs = np.asarray(history.get("epoch") or np.arange(1, train.size + 1), dtype=np.float64)

    fig = Figure(figsize=(5.0, 3.5), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(epochs, train, marker="o", label="train")
    ax.plot(epochs, val, marker="s", label="validation")
    if np.all(train > 0) and np.all(val > 0):
        ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("MSE (standardized)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()

    path = Path(path_png)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    return path


#: The paper's network per material (Sec. 5): 7 -> 16 -> 16 -> 3, and a third hidden
#: layer for StVK.
DEFAULT_HIDDEN: dict[str, tuple[int, ...]] = {
    "linear": (16, 16),
    "corotational": (16, 16),
    "neo-hookean": (16, 16),
    "stvk": (16, 16, 16),
}

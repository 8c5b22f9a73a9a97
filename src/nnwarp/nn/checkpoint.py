"""Resumable training: the trainer's state after each finished epoch, in a safe ``.npz``.

A checkpoint holds everything the next epoch needs to go on exactly as an uninterrupted
run would: the trainable parameters, Adam's moments and step counts, the state of the
``torch.Generator`` that shuffles the minibatches, and the history so far. A run resumed
from it ends with the same weights, bit for bit, as one that was never stopped.

Layout (format version 1), one array per key, loaded with ``allow_pickle=False``:

==========================  =========================================================
key                         meaning
==========================  =========================================================
``format_version``          int64 ``()``, 1
``epoch``                   int64 ``()``, epochs finished
``key_json``                uint8 bytes, UTF-8 JSON of what must match to resume
``param{i}``                the ``i``-th trainable parameter (``core.parameters()``)
``adam{i}_{name}``          Adam's state of parameter ``i`` (``step``, ``exp_avg``, ...)
``generator``               uint8, the shuffling generator's state
``history_{name}``          float64 ``(epoch,)``, one history column
==========================  =========================================================

The match key holds the training configuration (except ``epochs``, so a finished run
can also be extended, and ``threads``) and the checksums of the training and
validation arrays: a checkpoint of another training is refused by name, never mixed in.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

import numpy as np
import torch

from nnwarp.errors import NetFileError, ParameterError
from nnwarp.files import atomic_path
from nnwarp.nn.netfile import read_arrays

__all__ = [
    "CHECKPOINT_VERSION",
    "beside_net",
    "checkpoint_path",
    "load_checkpoint",
    "save_checkpoint",
]

#: Version written by `save_checkpoint`; `load_checkpoint` reads this version only.
CHECKPOINT_VERSION = 1


def beside_net(out: str | os.PathLike[str], suffix: str) -> Path:
    """A file named after a net file: ``net.npz`` -> ``net<suffix>``; a name that does not
    end in ``.npz`` keeps its whole name (``run.a`` -> ``run.a<suffix>``): replacing any
    last suffix made ``--out X.png`` write its loss curve over the net, and ``run.a`` and
    ``run.b`` share one checkpoint, which ``--restart`` on one deleted."""
    out = Path(out)
    stem = out.stem if out.suffix.lower() == ".npz" else out.name
    return out.with_name(stem + suffix)


def checkpoint_path(out: str | os.PathLike[str]) -> Path:
    """The checkpoint beside a net file: ``net.npz`` -> ``net.checkpoint.npz``
    (`beside_net`)."""
    return beside_net(out, ".checkpoint.npz")


def _key_bytes(key: dict[str, Any]) -> bytes:
    return json.dumps(key, sort_keys=True, separators=(",", ":")).encode()


def save_checkpoint(
    path: str | os.PathLike[str],
    key: dict[str, Any],
    epoch: int,
    core: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    generator: torch.Generator,
    history: dict[str, list[float]],
) -> Path:
    """Write the trainer's state after ``epoch`` finished epochs to ``path``, atomically.

    Parameters
    ----------
    path : the checkpoint file (``.npz``).
    key : JSON-serializable description of the training that must match to resume.
    epoch : epochs finished.
    core : the trainable module.
    optimizer : its optimizer (each parameter's state is a dict of tensors).
    generator : the generator that draws the minibatch order.
    history : the history so far, one list of ``epoch`` floats per name.
    """
    arrays: dict[str, np.ndarray] = {
        "format_version": np.array(CHECKPOINT_VERSION, dtype=np.int64),
        "epoch": np.array(epoch, dtype=np.int64),
        "key_json": np.frombuffer(_key_bytes(key), dtype=np.uint8),
        "generator": generator.get_state().numpy().copy(),
    }
    state = optimizer.state_dict()["state"]
    for i, p in enumerate(core.parameters()):
        arrays[f"param{i}"] = p.detach().cpu().numpy().copy()
        for name, value in state.get(i, {}).items():
            arrays[f"adam{i}_{name}"] = torch.as_tensor(value).detach().cpu().numpy().copy()
    for name, values in history.items():
        arrays[f"history_{name}"] = np.asarray(values, dtype=np.float64)
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)
        fh.flush()
        os.fsync(fh.fileno())
    return path


CHECKPOINT_NAMES = re.compile(
    r"format_version|epoch|key_json|generator|param\d{1,4}|adam\d{1,4}_\w{1,40}|history_\w{1,40}"
)
"""The names of a checkpoint's arrays (`save_checkpoint`)."""


def load_checkpoint(
    path: str | os.PathLike[str],
    key: dict[str, Any],
    epochs: int,
    core: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    generator: torch.Generator,
) -> tuple[int, dict[str, list[float]]]:
    """Restore the trainer's state from ``path`` into ``core``, ``optimizer``, ``generator``.

    Parameters
    ----------
    path : a file written by `save_checkpoint`.
    key : the training's match key (see `save_checkpoint`); the file's must be equal.
    epochs : the epochs the run is to reach; the checkpoint must not be past them.
    core, optimizer, generator : freshly built, as for epoch 1; overwritten in place.

    Returns
    -------
    epoch : epochs the checkpoint had finished.
    history : its history, one list of ``epoch`` floats per name.

    Raises
    ------
    ParameterError
        If the file cannot be read, holds an array of objects (never unpickled), text
        or a history of another length than its epochs, is of another format version or
        another training (the differing fields named), or is past ``epochs``; the
        message says to remove it to start afresh.
    """
    path = Path(path)
    afresh = f"; remove {path} to start training afresh"
    try:
        arrays = read_arrays(path, "checkpoint", names=CHECKPOINT_NAMES)
    except NetFileError as exc:
        raise ParameterError(f"{exc}{afresh}") from None
    try:
        version = int(arrays["format_version"])
        epoch = int(arrays["epoch"])
        old_key = json.loads(arrays["key_json"].astype(np.uint8).tobytes())
    except (KeyError, TypeError, ValueError) as exc:
        raise ParameterError(f"{path}: not an nnwarp training checkpoint ({exc}){afresh}") from None
    if epoch < 0:  # (a bare KeyError)
        raise ParameterError(f"{path}: epoch {epoch} is negative{afresh}")
    # object arrays were refused unread (read_arrays); text or other non-numbers are
    # refused here, by name, before torch or the history meets them
    odd = next((k for k, a in arrays.items() if a.dtype.kind not in "biuf"), None)
    if odd is not None:
        raise ParameterError(
            f"{path}: array {odd!r} holds {arrays[odd].dtype} values, not numbers; not an"
            f" nnwarp training checkpoint{afresh}"
        )
    short = next(
        (k for k, a in arrays.items() if k.startswith("history_") and a.shape != (epoch,)), None
    )
    if short is not None:
        raise ParameterError(
            f"{path}: history {short.removeprefix('history_')!r} has shape"
            f" {arrays[short].shape}, not ({epoch},) for its {epoch} epochs{afresh}"
        )
    if version != CHECKPOINT_VERSION:
        raise ParameterError(
            f"{path}: checkpoint format {version}, not {CHECKPOINT_VERSION}{afresh}"
        )
    new_key = json.loads(_key_bytes(key))
    if old_key != new_key:
        fields = sorted(k for k in {*old_key, *new_key} if old_key.get(k) != new_key.get(k))
        raise ParameterError(
            f"{path}: a checkpoint of another training (it differs in {', '.join(fields)}){afresh}"
        )
    if epoch > epochs:
        raise ParameterError(
            f"{path}: the checkpoint has finished {epoch} epochs, more than the {epochs}"
            f" asked for{afresh}"
        )
    params = list(core.parameters())
    for i, p in enumerate(params):  # (a (1,7) W0 was broadcast to every row, unsaid; a NaN
        # read as a diverged training; Adam's state met torch unchecked)
        for key in [f"param{i}", *(k for k in arrays if k.startswith(f"adam{i}_"))]:
            if key not in arrays:
                raise ParameterError(f"{path}: no array {key!r}; not this net's checkpoint{afresh}")
            a = arrays[key]
            want = () if key == f"adam{i}_step" else tuple(p.shape)  # Adam's moments: p's
            if a.shape != want or not np.isfinite(a).all():
                what = f"shape {a.shape}, not {want}" if a.shape != want else "values not finite"
                raise ParameterError(f"{path}: array {key!r} has {what}{afresh}")
    try:
        with torch.no_grad():
            for i, p in enumerate(params):
                p.copy_(torch.from_numpy(arrays[f"param{i}"].copy()))
        state = optimizer.state_dict()
        state["state"] = {
            i: {
                k.removeprefix(f"adam{i}_"): torch.from_numpy(v.copy())
                for k, v in arrays.items()
                if k.startswith(f"adam{i}_")
            }
            for i in range(len(params))
            if any(k.startswith(f"adam{i}_") for k in arrays)
        }
        optimizer.load_state_dict(state)
        generator.set_state(torch.from_numpy(arrays["generator"].copy()))
    except (KeyError, RuntimeError, TypeError, ValueError) as exc:
        raise ParameterError(
            f"{path}: the checkpoint does not fit this net ({exc}){afresh}"
        ) from None
    history = {
        k.removeprefix("history_"): v.tolist()
        for k, v in arrays.items()
        if k.startswith("history_")
    }
    return epoch, history

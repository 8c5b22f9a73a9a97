"""Training a net on generated datasets: one or several pooled, checked, written safely.

`train_dataset` reads the poses of `nnwarp.data.dataset.Dataset` folders, trains the
per-node MLP on them with `nnwarp.nn.train.train_mlp` (relative outputs, see
`nnwarp.nn.warp`), refuses a net that is no better than predicting no correction (the
sanity gate) and writes it with `nnwarp.nn.netfile.save_net`, its loss curve beside it.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from nnwarp.data.dataset import DATASET_FILES, Dataset
from nnwarp.errors import ParameterError, TrainingError
from nnwarp.files import prepare_output_file
from nnwarp.nn.checkpoint import beside_net, checkpoint_path
from nnwarp.nn.mlp import MLP
from nnwarp.nn.netfile import save_net
from nnwarp.nn.train import DEFAULT_HIDDEN, TrainConfig, plot_history, train_mlp
from nnwarp.nn.warp import RELATIVE_FLOOR, relative_scale


def train_dataset(
    folder: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    out: str | os.PathLike[str],
    config: TrainConfig | None = None,
    progress: bool = True,
    plot: bool = True,
    force: bool = False,
    resume: bool = True,
) -> tuple[MLP, dict[str, list[float]]]:
    """Train a net on a generated dataset and save it (and its loss-curve PNG).

    A sanity gate ends training: a net whose validation MSE (physical units) is not
    below that of the zero net (predicting no correction, i.e. plain rotated linear
    FEM) is not written, unless ``force``. Its metadata records both
    (``final_val_mse_physical``, ``zero_val_mse_physical``). With relative outputs
    these units are the net's, the targets divided by max(|a|/r, 1e-3), not those of y
    itself (docs/pipeline.md).

    After every epoch the trainer's state goes to ``<stem>.checkpoint.npz`` beside
    ``out`` (`nnwarp.nn.checkpoint`); an interrupted call, made again with the same
    datasets and settings, resumes after the last finished epoch and ends with the net
    an uninterrupted call writes. The checkpoint is removed once training has ended.

    Parameters
    ----------
    folder : dataset folder (see `nnwarp.data.dataset`), or several: their splits are
        pooled (e.g. a family of shapes and anchor layouts, one dataset each); they must
        be of one material.
    out : the net file to write (`.npz`); the plot goes beside it as `<stem>.png`.
        Its folder is checked before training.
    config : training settings; by default the paper's, with the hidden layers of
        `DEFAULT_HIDDEN` for the dataset's material.
    progress : show progress bars.
    plot : write the loss-curve PNG.
    force : write the net even when it fails the sanity gate.
    resume : resume from the checkpoint when there is one; ``False`` removes it and
        starts from epoch 1.

    Raises
    ------
    TrainingError
        If the net fails the sanity gate (and not ``force``); nothing is written.
    ParameterError
        If the checkpoint is of other datasets or settings (and ``resume``).
    """
    prepare_output_file(out, "--out")  # before training, not after
    checkpoint = checkpoint_path(out)
    prepare_output_file(checkpoint, "--out's training checkpoint")
    if not resume:
        checkpoint.unlink(missing_ok=True)
    if plot:
        prepare_output_file(beside_net(out, ".png"), "--out's loss-curve PNG")
    folders = [folder] if isinstance(folder, str | os.PathLike) else list(folder)
    if not folders:
        raise ParameterError("train: no dataset folder given")
    outputs = [(out, "--out"), (checkpoint, "--out's training checkpoint")]
    if plot:
        outputs.append((beside_net(out, ".png"), "--out's loss-curve PNG"))
    _refuse_writing_into(folders, outputs)
    datasets = [Dataset(f) for f in folders]
    material = datasets[0].material
    for f, d in zip(folders, datasets, strict=True):
        if d.material != material:
            raise ParameterError(
                f"{f}: a {d.material!r} dataset cannot be pooled with {folders[0]}'s"
                f" {material!r} poses"
            )
    seen: dict[str, str | os.PathLike[str]] = {}
    for f, d in zip(folders, datasets, strict=True):
        if d.checksum in seen:  # a copy: its poses would count twice, in both splits
            raise ParameterError(f"{f} holds the same poses as {seen[d.checksum]} (a copy)")
        seen[d.checksum] = f
    _refuse_shared_fields(folders, datasets)
    if config is None:
        config = TrainConfig(hidden=DEFAULT_HIDDEN.get(material, (16, 16)))

    def pooled(split: str) -> tuple[np.ndarray, np.ndarray]:
        xs, ys = zip(*(d.arrays(split) for d in datasets), strict=True)
        return np.concatenate(xs), np.concatenate(ys)

    x_train, y_train = pooled("train")
    x_val, y_val = pooled("val")
    # Relative outputs (see nnwarp.nn.warp): the net learns correction / max(|a|/r, floor).
    y_train = y_train / relative_scale(x_train)
    y_val = y_val / relative_scale(x_val)
    if len(x_val) == 0:
        named = ", ".join(str(f) for f in folders)  # (the list was printed as a list)
        raise ParameterError(
            f"{named}: no validation split (a dataset of one force field has none; generate"
            " more --poses)"
        )
    ranges = np.array([d.config.poisson_range for d in datasets])
    one = len(datasets) == 1
    checksums = ["sha256:" + d.checksum for d in datasets]
    meshes = [d.manifest["mesh"] for d in datasets]
    metadata = {
        "material": material,
        "poisson_range": [float(ranges[:, 0].min()), float(ranges[:, 1].max())],
        "dataset_checksum": checksums[0] if one else checksums,
        "dataset_poses": int(sum(d.part("totals").get("poses", 0) for d in datasets)),
        "training_mesh": meshes[0] if one else meshes,
        "output_scaling": "relative",
        "relative_floor": RELATIVE_FLOOR,
    }
    zero = float(np.mean(np.square(y_val)))  # mean over columns and rows, as val_mse
    metadata["zero_val_mse_physical"] = zero
    try:
        mlp, history = train_mlp(
            x_train, y_train, x_val, y_val, config, metadata, progress, checkpoint
        )
    except TrainingError:  # diverged: its last checkpoint would diverge again
        checkpoint.unlink(missing_ok=True)
        raise
    val = history["val_mse_physical"][-1]
    if not force and not val < zero:  # NaN fails too
        # the checkpoint is kept (it was removed, and the message's --force retrained
        # from epoch 1): --force writes this net, a larger --epochs trains on from it
        raise TrainingError(
            f"{out} not written: the trained net's validation MSE {val:.3e} is not below"
            f" the zero net's {zero:.3e} (predicting no correction), so it would only"
            f" make NNWarp worse; training is too short or its lr too high (lr"
            f" {config.lr:g}, {config.epochs} epochs). Its checkpoint {checkpoint} is kept:"
            " --force writes this net without retraining, a larger --epochs trains on"
            " from it"
        )
    out = Path(out)
    save_net(out, mlp)
    if plot:
        plot_history(history, beside_net(out, ".png"))
    checkpoint.unlink(missing_ok=True)
    return mlp, history


def _refuse_writing_into(
    folders: list[str | os.PathLike[str]], outputs: list[tuple[str | os.PathLike[str], str]]
) -> None:
    """Refuse an output (path, what) that is a file of a dataset folder being trained on
    (`DATASET_FILES`): the net replaced a shard or the manifest, atomically and unsaid,
    and the dataset could not be read again."""
    for folder in folders:
        home = Path(folder).resolve()
        for path, what in outputs:
            path = Path(path)
            if path.resolve().parent == home and DATASET_FILES.fullmatch(path.name):
                raise ParameterError(
                    f"{what} {path} is a file of the dataset {folder} being trained on;"
                    " write the net outside the dataset folder"
                )


def _refuse_shared_fields(folders: list, datasets: list[Dataset]) -> None:
    """Refuse pooled datasets of one mesh that share a force field: the fields come from
    the seed alone, the split from the seed and the number of fields, so two datasets of
    one seed and different ``--poses`` (or ``--steps``) put one field in the validation
    split of one and the training split of the other (all 1,200 validation rows of a
    20-pose dataset were training rows of the 40-pose one), and the validation MSE and
    the write gate measured fitted poses.

    A field is known by its spec without its Poisson ratio (another ``--poisson-min`` or
    ``--poisson-max`` moves only that draw: 2 of 3 pooled validation fields were training
    fields to 3e-4), on a mesh known by its node, tet and anchor counts rather than its
    file's checksum (the same body with its nodes renumbered has another checksum and
    bit-identical fields)."""
    owner: dict[tuple[str, str], object] = {}
    for f, d in zip(folders, datasets, strict=True):
        about = d.manifest["mesh"]
        mesh = f"{about.get('nodes')}/{about.get('tets')}/{about.get('anchors')}"
        keys = {
            (mesh, json.dumps({k: v for k, v in spec.items() if k != "poisson"}, sort_keys=True))
            for spec in d.part("fields")
        }
        for key in keys:
            if key in owner:
                raise ParameterError(
                    f"{f} shares force fields with {owner[key]} (one body and seed):"
                    " their splits differ, so one's validation poses would be the other's"
                    " training poses; pool datasets generated with different --seed"
                )
        owner.update(dict.fromkeys(keys, f))

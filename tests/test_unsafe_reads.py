"""A training checkpoint (`nnwarp train` resumes from it) is read like the net files and
shards: an object array is refused unread, and text where numbers belong is refused by
name, not met by torch as a TypeError traceback."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nnwarp.errors import ParameterError

torch = pytest.importorskip("torch")
from nnwarp.nn.checkpoint import load_checkpoint, save_checkpoint  # noqa: E402 - needs torch

KEY = {"lr": 0.01}


class Tripwire:
    """Unpickling this writes a marker file: proof that something was unpickled."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):  # noqa: ANN204
        return (Path(self.marker).write_text, ("unpickled",))


def _trainer():  # noqa: ANN202
    core = torch.nn.Linear(2, 2, dtype=torch.float64)
    return core, torch.optim.Adam(core.parameters()), torch.Generator()


def _edited(tmp_path: Path, **changes: np.ndarray) -> Path:
    """A genuine checkpoint after 2 epochs with some arrays replaced."""
    core, opt, gen = _trainer()
    good = save_checkpoint(
        tmp_path / "run.checkpoint.npz", KEY, 2, core, opt, gen, {"loss": [2.0, 1.0]}
    )
    with np.load(good, allow_pickle=False) as archive:
        arrays = {k: archive[k] for k in archive.files}
    path = tmp_path / "edited.checkpoint.npz"
    np.savez(path, **{**arrays, **changes})
    return path


def test_a_genuine_checkpoint_loads(tmp_path):
    path = _edited(tmp_path)
    assert load_checkpoint(path, KEY, 3, *_trainer()) == (2, {"loss": [2.0, 1.0]})


def test_an_object_array_in_a_checkpoint_is_refused_unread(tmp_path):
    marker = tmp_path / "marker"
    path = _edited(tmp_path, param0=np.array([[Tripwire(str(marker))] * 2] * 2, dtype=object))
    with pytest.raises(ParameterError, match=r"array 'param0' holds Python objects.*remove"):
        load_checkpoint(path, KEY, 3, *_trainer())
    assert not marker.exists()


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"param0": np.array([["a", "b"], ["c", "d"]])}, r"array 'param0' holds <U1 values"),
        ({"history_loss": np.array(["2.0", "1.0"])}, r"array 'history_loss' holds <U3 values"),
        ({"history_loss": np.array([1.0])}, r"history 'loss' has shape \(1,\), not \(2,\)"),
    ],
)
def test_text_or_a_short_history_in_a_checkpoint_is_refused_by_name(tmp_path, changes, message):
    path = _edited(tmp_path, **changes)
    with pytest.raises(ParameterError, match=message):
        load_checkpoint(path, KEY, 3, *_trainer())

"""Security: nnwarp never unpickles, never evaluates input, and refuses object arrays.

Network files and dataset shards come from other people; numpy's ``.npy`` format can
carry pickled Python objects, and unpickling runs arbitrary code. The source tree is
checked statically (its syntax trees, so docstrings that *say* "pickle" do not count),
and the two ``.npz`` readers are fed object arrays and bare pickles whose unpickling
would leave a marker file.
"""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

from nnwarp.data.dataset import encode_shard, read_shard
from nnwarp.errors import DatasetError, NetFileError
from nnwarp.nn.mlp import MLP
from nnwarp.nn.netfile import load_net, save_net

SRC = Path(__file__).resolve().parents[1] / "src" / "nnwarp"
UNSAFE_MODULES = {
    "pickle",
    "cPickle",
    "_pickle",
    "dill",
    "cloudpickle",
    "joblib",
    "shelve",
    "marshal",
}


def _sources() -> list[tuple[Path, ast.Module]]:
    files = sorted(SRC.rglob("*.py"))
    assert len(files) > 20, SRC
    return [(p, ast.parse(p.read_text(), filename=str(p))) for p in files]


def _call_name(node: ast.Call) -> str:
    """Dotted name of a call's target, e.g. 'np.load', or '' when it is not a plain name."""
    parts = []
    f = node.func
    while isinstance(f, ast.Attribute):
        parts.append(f.attr)
        f = f.value
    if isinstance(f, ast.Name):
        parts.append(f.id)
        return ".".join(reversed(parts))
    return ""


def _keyword(node: ast.Call, name: str) -> ast.expr | None:
    return next((k.value for k in node.keywords if k.arg == name), None)


def _is_const(value: ast.expr | None, const: object) -> bool:
    return isinstance(value, ast.Constant) and value.value is const


def test_no_unsafe_deserialization_modules_are_imported() -> None:
    found = []
    for path, tree in _sources():
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name.split(".")[0] for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module.split(".")[0]]
            found += [f"{path}:{node.lineno}: {n}" for n in names if n in UNSAFE_MODULES]
    assert not found, found


def test_no_pickle_in_code() -> None:
    """No identifier or attribute mentions pickle, except ``allow_pickle=False``."""
    found = []
    for path, tree in _sources():
        for node in ast.walk(tree):
            name = (
                node.id
                if isinstance(node, ast.Name)
                else node.attr
                if isinstance(node, ast.Attribute)
                else ""
            )
            if "pickle" in name.lower():
                found.append(f"{path}:{node.lineno}: {name}")
            if isinstance(node, ast.keyword) and node.arg and "pickle" in node.arg:
                if not (node.arg == "allow_pickle" and _is_const(node.value, False)):
                    found.append(f"{path}:{node.value.lineno}: {node.arg}=...")
    assert not found, found


def test_text_grep_finds_no_allow_pickle_true() -> None:
    for path in SRC.rglob("*.py"):
        text = path.read_text().replace(" ", "")
        assert "allow_pickle" + "=True" not in text.replace(" ", ""), path
        assert "importpickle" not in text.replace("\n", ""), path


def test_every_load_call_is_safe() -> None:
    """np.load says allow_pickle=False; torch.load says weights_only=True; no eval/exec."""
    found = []
    for path, tree in _sources():
        for node in ast.walk(tree):
            if not isinstance(node, ast.Call):
                continue
            name = _call_name(node)
            where = f"{path}:{node.lineno}: {name}"
            if name in ("np.load", "numpy.load") and not _is_const(
                _keyword(node, "allow_pickle"), False
            ):
                found.append(where + " without allow_pickle=False")
            if name.endswith("torch.load") and not _is_const(_keyword(node, "weights_only"), True):
                found.append(where + " without weights_only=True")
            if name in ("eval", "exec", "pickle.loads", "pickle.load", "__import__"):
                found.append(where)
    assert not found, found


def test_shipped_net_files_hold_no_objects() -> None:
    nets = sorted(SRC.rglob("*.npz"))
    assert nets
    for path in nets:
        with np.load(path, allow_pickle=False) as archive:
            for key in archive.files:
                assert archive[key].dtype != object, (path, key)


class Tripwire:
    """Unpickling this writes a marker file: proof that something was unpickled."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple:
        return (Path(self.marker).write_text, ("unpickled",))


def _net() -> MLP:
    sizes = (7, 4, 3)
    return MLP(
        weights=tuple(np.ones((o, i)) for i, o in zip(sizes[:-1], sizes[1:], strict=True)),
        biases=(np.zeros(4), np.zeros(3)),
        x_mean=np.zeros(7),
        x_std=np.ones(7),
        y_mean=np.zeros(3),
        y_std=np.ones(3),
        metadata={"material": "neo-hookean"},
    )


def test_net_with_an_object_weight_matrix_is_refused(tmp_path: Path) -> None:
    """The existing tests cover object metadata and extra keys; this is a layer's W."""
    marker = tmp_path / "marker"
    saved = save_net(tmp_path / "good.npz", _net())
    with np.load(saved, allow_pickle=False) as archive:
        arrays = {k: archive[k] for k in archive.files}
    arrays["W0"] = np.array([[Tripwire(str(marker))] * 7] * 4, dtype=object)
    evil = tmp_path / "evil.npz"
    np.savez(evil, **arrays)
    with pytest.raises(NetFileError, match=r"evil\.npz: array 'W0' holds Python objects"):
        load_net(evil)
    assert not marker.exists()


def test_shard_with_an_object_target_array_is_refused(tmp_path: Path) -> None:
    marker = tmp_path / "marker"
    i32 = np.int32
    good = {
        "features": np.zeros((1, 7), np.float32),
        "targets": np.zeros((1, 3), np.float32),
        "field": np.zeros(1, i32),
        "pose": np.zeros(1, i32),
        "node": np.zeros(1, i32),
        "pose_field": np.zeros(1, i32),
        "pose_index": np.zeros(1, i32),
        "pose_magnitude": np.ones(1),
        "pose_newton_iterations": np.ones(1, i32),
    }
    encode_shard(good)  # the good arrays are a valid shard
    evil = tmp_path / "shard_00000.npz"
    np.savez(evil, **{**good, "targets": np.array([[Tripwire(str(marker))] * 3], dtype=object)})
    with pytest.raises(DatasetError, match=r"shard_00000\.npz: shard holds object arrays"):
        read_shard(evil)
    assert not marker.exists()


@pytest.mark.parametrize("reader", ["net", "shard"])
def test_bare_pickle_named_npz_is_refused(tmp_path: Path, reader: str) -> None:
    marker = tmp_path / "marker"
    path = tmp_path / "disguised.npz"
    # np.save pickles object arrays by default: a .npy whose payload is a pickle
    with open(path, "wb") as fh:
        np.save(fh, np.array([Tripwire(str(marker))], dtype=object))
    error = NetFileError if reader == "net" else DatasetError
    with pytest.raises(error, match=r"disguised\.npz"):
        (load_net if reader == "net" else read_shard)(path)
    assert not marker.exists()

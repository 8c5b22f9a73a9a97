"""Network files: round trip, atomic writes, and refusal of bad or foreign files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from nnwarp.errors import NetFileError, ParameterError
from nnwarp.nn.mlp import MLP
from nnwarp.nn.netfile import FORMAT_VERSION, METADATA_KEYS, load_net, save_net


def make_mlp(metadata: dict | None = None) -> MLP:
    rng = np.random.default_rng(0)
    sizes = (7, 16, 16, 3)
    pairs = list(zip(sizes[:-1], sizes[1:], strict=True))
    return MLP(
        weights=tuple(rng.normal(size=(o, i)) for i, o in pairs),
        biases=tuple(rng.normal(size=o) for _, o in pairs),
        x_mean=rng.normal(size=7),
        x_std=rng.uniform(0.5, 2.0, size=7),
        y_mean=rng.normal(size=3),
        y_std=rng.uniform(0.5, 2.0, size=3),
        metadata={"material": "neo-hookean", "hidden": [16, 16], "activation": "tanh"}
        if metadata is None
        else metadata,
    )


def arrays_of(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as f:
        return {k: f[k] for k in f.files}


def write_variant(tmp_path: Path, name: str, arrays: dict[str, np.ndarray]) -> Path:
    path = tmp_path / name
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)
    return path


@pytest.fixture
def saved(tmp_path: Path) -> Path:
    return save_net(tmp_path / "net.npz", make_mlp())


def test_round_trip(tmp_path: Path) -> None:
    meta = {
        "material": "neo-hookean",
        "hidden": [16, 16],
        "poisson_range": np.array([0.2, 0.45]),
        "n_train": np.int64(1800000),
        "nested": {"a": [1, 2.5, "x"]},
    }
    mlp = make_mlp(meta)
    path = save_net(tmp_path / "net.npz", mlp)
    assert path == tmp_path / "net.npz"
    back = load_net(path)
    assert back.layer_sizes == mlp.layer_sizes
    assert back.activation == mlp.activation
    for a, b in zip(back.weights + back.biases, mlp.weights + mlp.biases, strict=True):
        np.testing.assert_array_equal(a, b)
    for key in ("x_mean", "x_std", "y_mean", "y_std"):
        np.testing.assert_array_equal(getattr(back, key), getattr(mlp, key))
    assert back.metadata == {
        "material": "neo-hookean",
        "hidden": [16, 16],
        "poisson_range": [0.2, 0.45],
        "n_train": 1800000,
        "nested": {"a": [1, 2.5, "x"]},
    }
    x = np.random.default_rng(1).normal(size=(50, 7))
    np.testing.assert_array_equal(back(x), mlp(x))


def test_file_layout(saved: Path) -> None:
    arrays = arrays_of(saved)
    assert int(arrays["format_version"]) == FORMAT_VERSION
    assert int(arrays["n_layers"]) == 3
    assert str(arrays["activation"]) == "tanh"
    assert arrays["metadata_json"].dtype == np.uint8
    assert json.loads(arrays["metadata_json"].tobytes())["material"] == "neo-hookean"
    assert {"W0", "b0", "W1", "b1", "W2", "b2", "x_mean", "x_std", "y_mean", "y_std"} <= set(arrays)


def test_save_is_atomic_and_overwrites(tmp_path: Path) -> None:
    path = tmp_path / "net.npz"
    save_net(path, make_mlp())
    save_net(path, make_mlp({"material": "stvk"}))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["net.npz"]
    assert load_net(path).metadata == {"material": "stvk"}


def test_failed_save_leaves_old_file_and_no_temp(tmp_path: Path) -> None:
    path = save_net(tmp_path / "net.npz", make_mlp())
    with pytest.raises(ParameterError, match="JSON"):
        save_net(path, make_mlp({"loss": float("nan")}))
    with pytest.raises(ParameterError, match="JSON"):
        save_net(path, make_mlp({"thing": object()}))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["net.npz"]
    assert load_net(path).metadata["material"] == "neo-hookean"


def test_expect_material(saved: Path, tmp_path: Path) -> None:
    assert load_net(saved, expect_material="neo-hookean").metadata["material"] == "neo-hookean"
    with pytest.raises(NetFileError, match=r"net\.npz.*'neo-hookean', not 'corotational'"):
        load_net(saved, expect_material="corotational")
    bare = save_net(tmp_path / "bare.npz", make_mlp({}))
    with pytest.raises(NetFileError, match="names no material"):
        load_net(bare, expect_material="neo-hookean")


def test_require_metadata(saved: Path) -> None:
    with pytest.raises(NetFileError, match="lacks keys"):
        load_net(saved, require_metadata=True)
    assert "material" in METADATA_KEYS and "feature_p99" in METADATA_KEYS


class _Tripwire:
    """Unpickling this writes a file, so a test can see whether it was unpickled."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __setstate__(self, state: dict) -> None:
        Path(state["marker"]).write_text("unpickled")
        self.__dict__.update(state)


def test_object_arrays_are_refused_not_unpickled(saved: Path, tmp_path: Path) -> None:
    marker = tmp_path / "was_unpickled"
    arrays = arrays_of(saved)
    arrays["metadata_json"] = np.array([_Tripwire(str(marker))], dtype=object)
    path = write_variant(tmp_path, "evil.npz", arrays)
    with pytest.raises(NetFileError, match=r"evil\.npz.*'metadata_json'.*object"):
        load_net(path)
    assert not marker.exists()


def test_extra_object_array_is_refused(saved: Path, tmp_path: Path) -> None:
    arrays = arrays_of(saved)
    arrays["x_mean"] = np.array([{"a": 1}], dtype=object)
    with pytest.raises(NetFileError, match="'x_mean'.*object"):
        load_net(write_variant(tmp_path, "object.npz", arrays))
    arrays = arrays_of(saved)  # a name no net file has is refused before it is read
    arrays["extra"] = np.array([{"a": 1}], dtype=object)
    with pytest.raises(NetFileError, match=r"unexpected arrays \['extra'\]"):
        load_net(write_variant(tmp_path, "extra.npz", arrays))


def test_pickle_file_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "pickled.npz"
    np.array([{"a": 1}], dtype=object).dump(path)  # a bare pickle
    with pytest.raises(NetFileError, match=r"pickled\.npz"):
        load_net(path)


@pytest.mark.parametrize("keep", [0.0, 0.5, 0.9])
def test_truncated_file(saved: Path, keep: float) -> None:
    data = saved.read_bytes()
    saved.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(NetFileError, match=r"net\.npz"):
        load_net(saved)


def test_garbage_file(tmp_path: Path) -> None:
    path = tmp_path / "garbage.npz"
    path.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(NetFileError, match=r"garbage\.npz"):
        load_net(path)


def test_missing_file_and_directory(tmp_path: Path) -> None:
    with pytest.raises(NetFileError, match=r"nope\.npz: no such network file"):
        load_net(tmp_path / "nope.npz")
    with pytest.raises(NetFileError, match="not a regular file"):
        load_net(tmp_path)


def test_single_npy_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "w.npy"
    np.save(path, np.zeros(3))
    with pytest.raises(NetFileError, match="single .npy"):
        load_net(path)


def test_error_is_a_value_error(tmp_path: Path) -> None:
    with pytest.raises(ValueError):
        load_net(tmp_path / "nope.npz")


def _mutated(saved: Path, **changes: np.ndarray | None) -> dict[str, np.ndarray]:
    arrays = arrays_of(saved)
    for key, value in changes.items():
        if value is None:
            del arrays[key]
        else:
            arrays[key] = value
    return arrays


@pytest.mark.parametrize(
    ("changes", "pattern"),
    [
        ({"x_std": None}, r"missing arrays \['x_std'\]"),
        ({"W2": None, "b2": None, "n_layers": np.array(4)}, r"missing arrays \['W2', 'W3'"),
        ({"W9": np.zeros((2, 2))}, r"unexpected arrays \['W9'\]"),
        ({"format_version": np.array(99)}, "format_version 99 is not supported"),
        ({"format_version": None}, "missing array 'format_version'"),
        ({"n_layers": np.array(0)}, "n_layers must be at least 1"),
        ({"n_layers": np.array(3.0)}, "'n_layers' must be an integer"),
        ({"W1": np.zeros((16, 15))}, "W1 has shape"),
        ({"b0": np.zeros(5)}, "b0 has shape"),
        ({"x_mean": np.zeros(6)}, "x_mean has shape"),
        ({"y_std": np.array([1.0, -1.0, 1.0])}, "y_std must be positive"),
        ({"W0": np.full((16, 7), np.inf)}, "'W0' holds non-finite"),
        ({"W0": np.zeros((16, 7), dtype=np.int64)}, "'W0' must be floating point"),
        ({"b1": np.zeros((16, 1))}, "'b1' must be 1-D"),
        ({"activation": np.array("swish")}, "activation 'swish'"),
        ({"activation": np.array(3)}, "'activation' must be a string"),
        ({"metadata_json": np.frombuffer(b"{not json", dtype=np.uint8)}, "not valid UTF-8 JSON"),
        ({"metadata_json": np.frombuffer(b"[1, 2]", dtype=np.uint8)}, "JSON object"),
        ({"metadata_json": np.zeros(3, dtype=np.int32)}, "1-D uint8"),
        (
            {"metadata_json": np.frombuffer(b'{"hidden": [32, 32]}', dtype=np.uint8)},
            "hidden layers",
        ),
        (
            {"metadata_json": np.frombuffer(b'{"activation": "relu"}', dtype=np.uint8)},
            "metadata says activation 'relu'",
        ),
    ],
)
def test_inconsistent_files_are_refused(
    saved: Path, tmp_path: Path, changes: dict, pattern: str
) -> None:
    path = write_variant(tmp_path, "bad.npz", _mutated(saved, **changes))
    with pytest.raises(NetFileError, match=r"bad\.npz: .*" + pattern):
        load_net(path)


def test_the_poisson_column_of_the_coverage_is_the_declared_range():
    """The shipped net was trained on Poisson ratios drawn from [0.2, 0.45], but its
    stored maximum was the largest draw, 0.44873: a body at 0.45 had every node outside
    the coverage, and under "fallback" was warped by modal warping instead of the net."""
    from nnwarp.nn.features import FEATURE_NAMES
    from nnwarp.nn.netfile import coverage
    from nnwarp.nn.nets import load_shipped_net

    net = load_shipped_net("neo-hookean")
    meta = dict(net.metadata)
    k = FEATURE_NAMES.index("poisson")
    assert meta["feature_max"][k] < 0.45 <= meta["poisson_range"][1]
    lo, hi = coverage(meta, net.n_inputs)
    assert (lo[k], hi[k]) == (min(meta["feature_min"][k], 0.2), 0.45)
    others = [j for j in range(len(FEATURE_NAMES)) if j != k]
    assert np.array_equal(hi[others], np.asarray(meta["feature_max"])[others])
    del meta["poisson_range"]
    assert coverage(meta, net.n_inputs)[1][k] == net.metadata["feature_max"][k]

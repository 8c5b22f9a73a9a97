"""What data generation and training refuse or report, found by a defect hunt: shards of
unknown configuration, damaged manifests, pooled datasets that share force fields, output
names that collide, a training that diverges, seeds and caps out of range."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import pytest

from nnwarp.data.dataset import Dataset, GenerationConfig, split_fields
from nnwarp.data.poses import PoseConfig
from nnwarp.data.runner import generate_dataset
from nnwarp.errors import DatasetError, ParameterError, TrainingError
from nnwarp.nn.checkpoint import beside_net, checkpoint_path

SMALL = GenerationConfig(poses=8, pose=PoseConfig(steps=2), fields_per_shard=1, seed=3)


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("small")
    generate_dataset(SMALL, out, workers=1, progress=False)
    return out


def test_shards_without_their_configuration_are_not_resumed_under_another(small, tmp_path):
    """A copy without config.json was "resumed" under --seed 4: seed 3's shards were kept
    and the manifest claimed seed 4."""
    copy = shutil.copytree(small, tmp_path / "copy")
    (copy / "config.json").unlink()
    with pytest.raises(DatasetError, match=r"holds shards but no config\.json"):
        generate_dataset(replace(SMALL, seed=4), copy, workers=1, progress=False)
    assert json.loads((copy / "manifest.json").read_text())["config"]["seed"] == 3


@pytest.mark.parametrize(
    "damage, words",
    [
        (lambda m: [m], "not a dataset manifest"),
        (lambda m: {k: v for k, v in m.items() if k != "config"}, "'config' is missing"),
        (lambda m: {**m, "splits": "all"}, "'splits' is a str, not a JSON dict"),
        (lambda m: {**m, "config": {**m["config"], "pose": "x"}}, "no 'pose' object"),
        (lambda m: {**m, "config": {**m["config"], "new_key": 1}}, "not one this nnwarp reads"),
        (lambda m: {**m, "shards": [{"file": "shard_00000.npz"}]}, "shard entry #1 lacks"),
    ],
)
def test_a_damaged_manifest_is_a_dataset_error_naming_it(small, tmp_path, damage, words):
    copy = shutil.copytree(small, tmp_path / "copy")
    path = copy / "manifest.json"
    path.write_text(json.dumps(damage(json.loads(path.read_text()))))
    with pytest.raises(DatasetError, match=words) as err:
        Dataset(copy)
    assert str(err.value).startswith(str(path))


def test_a_manifest_of_other_bytes_than_utf8_is_a_dataset_error(small, tmp_path):
    copy = shutil.copytree(small, tmp_path / "copy")
    (copy / "manifest.json").write_bytes(b'{"format_version": 1, "c\xff\xfe": 1}')
    with pytest.raises(DatasetError, match="not valid JSON"):
        Dataset(copy)


def test_pooled_datasets_that_share_force_fields_are_refused(small, tmp_path):
    """The same seed with more poses draws the same first fields but splits them anew:
    one's validation fields were the other's training fields."""
    from nnwarp.data.training import train_dataset
    from nnwarp.nn.train import TrainConfig

    bigger = tmp_path / "bigger"
    generate_dataset(replace(SMALL, poses=12), bigger, workers=1, progress=False)
    small_val = set(Dataset(small).manifest["splits"]["val"])
    assert small_val & set(Dataset(bigger).manifest["splits"]["train"])  # the leak
    with pytest.raises(ParameterError, match="shares force fields with .* different --seed"):
        train_dataset([small, bigger], tmp_path / "n.npz", TrainConfig(epochs=1), False, False)
    assert not (tmp_path / "n.npz").exists()


def test_pooled_datasets_of_another_poisson_range_share_their_fields(small, tmp_path):
    """Another --poisson-max with the same seed moves only each field's Poisson draw:
    the directions are the same and the splits differ (2 of 3 pooled validation fields
    were training fields to 3e-4). They are refused as sharing fields."""
    from nnwarp.data.training import train_dataset
    from nnwarp.nn.train import TrainConfig

    other = tmp_path / "other"
    config = replace(SMALL, poses=12, poisson_range=(0.2, 0.449))
    generate_dataset(config, other, workers=1, progress=False)
    a, b = Dataset(small).part("fields"), Dataset(other).part("fields")
    assert a[0]["direction"] == b[0]["direction"] and a[0]["poisson"] != b[0]["poisson"]
    with pytest.raises(ParameterError, match="shares force fields with .* different --seed"):
        train_dataset([small, other], tmp_path / "n.npz", TrainConfig(epochs=1), False, False)


@pytest.mark.parametrize("name", ["shard_00000.npz", "manifest.json", "config.json"])
def test_a_net_is_not_written_over_its_datasets_files(small, tmp_path, name):
    """--out DS/shard_00000.npz (or the manifest) replaced that file by the net,
    atomically and unsaid: the dataset could not be read again."""
    from nnwarp.data.training import train_dataset
    from nnwarp.nn.train import TrainConfig

    copy = shutil.copytree(small, tmp_path / "copy")
    before = (copy / name).read_bytes()
    with pytest.raises(ParameterError, match=f"--out .*{name} is a file of the dataset"):
        train_dataset(copy, copy / name, TrainConfig(epochs=1), False, False)
    assert (copy / name).read_bytes() == before


def test_a_material_alias_is_stored_by_its_one_name_and_an_unknown_one_is_refused():
    """ "StVK" was stored as typed: its dataset got the 2-layer net instead of StVK's
    3-layer one, and "corot" was refused beside "corotational"; "rubber" failed only
    inside the first task, after the folder was made."""
    assert PoseConfig(material="StVK").material == "stvk"
    assert PoseConfig(material="corot").material == "corotational"
    with pytest.raises(ParameterError, match="unknown material 'rubber'"):
        PoseConfig(material="rubber")


def test_a_nets_companion_files_keep_its_whole_name():
    """--out X.png wrote its loss curve over the net; run.a and run.b shared a checkpoint."""
    assert beside_net("out/net.npz", ".png") == Path("out/net.png")
    assert beside_net("X.png", ".png") == Path("X.png.png")
    assert checkpoint_path("run.a") != checkpoint_path("run.b")
    assert checkpoint_path("run.a") == Path("run.a.checkpoint.npz")
    assert checkpoint_path("net.npz") == Path("net.checkpoint.npz")


def test_a_training_that_diverges_says_so_and_leaves_no_checkpoint(small, tmp_path):
    from nnwarp.data.training import train_dataset
    from nnwarp.nn.train import TrainConfig

    out = tmp_path / "net.npz"
    config = TrainConfig(epochs=3, lr=1e300)
    with pytest.raises(TrainingError, match=r"training diverged at epoch \d+: .* 1e\+300"):
        train_dataset(small, out, config, False, False, force=True)
    assert not out.exists() and not checkpoint_path(out).exists()


@pytest.mark.parametrize("seed", [-1, 2**64, True, 1.5])
def test_seeds_out_of_range_are_refused_by_both(seed):
    from nnwarp.nn.train import TrainConfig

    with pytest.raises(ParameterError, match="seed must be >= 0 and an integer below 2"):
        TrainConfig(seed=seed)
    with pytest.raises(ParameterError, match="seed must be >= 0 and an integer below 2"):
        GenerationConfig(seed=seed)


@pytest.mark.parametrize("cap", [float("inf"), 1e300, 0.0])
def test_an_unbounded_displacement_cap_is_refused_by_name(cap):
    with pytest.raises(ParameterError, match=r"max_displacement \(--max-displacement\)"):
        PoseConfig(max_displacement=cap)


@pytest.mark.parametrize("n, val, test", [(3, 0.5, 0.45), (10, 0.55, 0.44), (4, 0.4, 0.4)])
def test_held_out_fractions_leave_a_field_to_train_on(n, val, test):
    splits = split_fields(n, 0, val, test)
    assert len(splits["train"]) >= 1 and splits["val"] and splits["test"]
    assert sorted(splits["train"] + splits["val"] + splits["test"]) == list(range(n))


def test_data_generate_takes_a_shipped_mesh_by_name_and_refuses_a_beam_shape(
    tmp_path, monkeypatch, capsys
):
    from nnwarp import cli
    from nnwarp.data import runner
    from nnwarp.mesh.shipped import find_mesh

    shipped = find_mesh("nnwarp-authors/dummybar.1")
    if shipped is None:
        pytest.skip("the authors' beam is not shipped here")
    seen = []
    monkeypatch.setattr(runner, "generate_dataset", lambda config, *a, **k: seen.append(config))
    monkeypatch.setattr(cli, "_generation_summary", lambda out, manifest: "generated")
    monkeypatch.chdir(tmp_path)  # not where the name is a file
    args = ["data", "generate", "--poses", "4", "--steps", "2", "--anchors", "x > 2.9"]
    assert cli.main([*args, "--mesh", "nnwarp-authors/dummybar.1", "--out", "ds", "--quiet"]) == 0
    assert Path(seen[0].mesh) == shipped
    assert cli.main([*args, "--mesh", "T", "--out", "ds2", "--quiet"]) == 2
    assert "--mesh T: data generate makes poses of a mesh file or of 'beam'" in (
        capsys.readouterr().err
    )

"""`nnwarp data generate` checks its whole configuration before it writes anything, a
dataset's mesh is found from any working directory (or is a clear error, never the
default beam instead), and `train` / `evaluate` name a dataset folder that does not
exist as such."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from nnwarp.cli import main
from nnwarp.data.dataset import Dataset, GenerationConfig
from nnwarp.data.poses import PoseConfig
from nnwarp.data.runner import _mesh_checksum, generate_dataset, load_dataset_mesh
from nnwarp.errors import DatasetError, ParameterError
from nnwarp.evaluate.accuracy import load_beam
from nnwarp.mesh.anchors import anchors_from_file
from nnwarp.mesh.generate import box_beam
from nnwarp.mesh.io import read_mesh, write_mesh
from nnwarp.mesh.shipped import find_mesh

GENERATE = ["data", "generate", "--quiet", "--poses", "4", "--steps", "2"]


@pytest.fixture
def tiny(tmp_path: Path) -> Path:
    """A 2x1x1-cell beam written as tiny.node / tiny.ele in tmp_path."""
    write_mesh(box_beam(resolution=(2, 1, 1)), tmp_path / "tiny.node")
    return tmp_path / "tiny.node"


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (
            ["--poisson-min", "0.4", "--poisson-max", "0.2"],
            "the minimum 0.4 is above the maximum 0.2",
        ),
        (["--poisson-max", "0.6"], "the maximum 0.6 is outside (-1, 0.5)"),
        (["--poisson-min", "-1"], "the minimum -1 is outside (-1, 0.5)"),
        (["--circular-fraction", "2"], "must be in [0, 1], got 2.0"),
        (["--young", "-1"], "must be > 0, got -1.0"),
        (["--seed", "-1"], "seed must be >= 0"),
        (["--anchors", "x > 100"], "selects no node"),
    ],
)
def test_a_bad_option_writes_nothing_and_the_next_run_works(
    tiny, tmp_path, capsys, options, message
):
    out = tmp_path / "dsA"
    assert main([*GENERATE, "--mesh", str(tiny), "--out", str(out), *options]) == 2
    err = capsys.readouterr().err
    assert err.startswith("nnwarp: error:") and message in err, err
    assert not out.exists()  # nothing written, not even the folder
    assert main([*GENERATE, "--mesh", str(tiny), "--out", str(out)]) == 0
    assert (out / "manifest.json").is_file()


def test_min_above_max_is_said_so_by_the_configuration():
    with pytest.raises(ParameterError, match="minimum 0.4 is above the maximum 0.2"):
        GenerationConfig(poisson_range=(0.4, 0.2))
    with pytest.raises(ParameterError, match=r"young \(Young's modulus\) must be > 0"):
        PoseConfig(young=0.0)


def test_a_configuration_without_shards_does_not_block_the_folder(tiny, tmp_path):
    """A run that stopped before its first shard leaves only config.json: nothing to
    keep, so a run of another configuration starts afresh there."""
    out = tmp_path / "ds"
    out.mkdir()
    (out / "config.json").write_text('{"config": {"seed": 99}, "mesh_sha256": "0"}\n')
    config = GenerationConfig(mesh=str(tiny), poses=4, pose=PoseConfig(steps=2))
    generate_dataset(config, out, progress=False)
    assert Dataset(out).config == config


def test_a_dataset_mesh_is_found_from_another_directory(tiny, tmp_path, monkeypatch):
    """The audit's case: a relative ``--mesh tiny.node`` (and the basename ``tiny``)."""
    monkeypatch.chdir(tmp_path)
    for name, folder in (("tiny.node", "dsC"), ("tiny", "dsD")):
        assert main([*GENERATE, "--mesh", name, "--out", folder]) == 0
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    want = read_mesh(tiny)
    for folder in ("dsC", "dsD"):
        mesh, anchors, where = load_beam(tmp_path / folder)
        assert (mesh.n_nodes, mesh.n_tets) == (want.n_nodes, want.n_tets), folder
        assert Path(where).resolve().parent == tmp_path and len(anchors) > 0
        assert "dummybar" not in where


def test_a_missing_or_changed_mesh_is_an_error_not_the_default_beam(tiny, tmp_path, capsys):
    out = tmp_path / "ds"
    config = GenerationConfig(mesh=str(tiny), poses=4, pose=PoseConfig(steps=2))
    generate_dataset(config, out, progress=False)
    small = box_beam(resolution=(2, 1, 1))
    write_mesh(small.with_positions(small.X * 1.1), tiny)  # another mesh at the same path
    with pytest.raises(DatasetError, match=rf"{out}: the dataset's mesh .*tiny.node.* differs"):
        load_beam(out)
    tiny.unlink()
    (tmp_path / "tiny.ele").unlink()
    with pytest.raises(DatasetError, match=rf"^{out}: the dataset's mesh '{tiny}'.*not found"):
        load_beam(out)
    # the command line: exit 2 with that message, before any evaluation
    assert main(["evaluate", "--quick", "--quiet", "--dataset", str(out), "--out", "x"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"nnwarp: error: {out}: the dataset's mesh") and "not found" in err


def test_old_dataset_naming_a_shipped_mesh_elsewhere_resolves_to_the_shipped_one(tmp_path):
    """A manifest of an older nnwarp (no ``mesh_files``) whose mesh path no longer exists
    but ends in a shipped mesh's name: the shipped mesh, checked by its checksum."""
    beam = find_mesh("nnwarp-authors/dummybar.1")
    if beam is None:
        pytest.skip("the authors' beam is not shipped here")
    mesh = read_mesh(beam)
    anchors = anchors_from_file(f"{beam}.constraint.txt", mesh)
    gone = "/nonexistent/meshes/nnwarp-authors/dummybar.1"
    config = GenerationConfig(mesh=gone, anchors=gone + ".constraint.txt")
    folder = tmp_path / "old"
    folder.mkdir()
    manifest = {
        "format_version": 1,
        "config": config.as_dict(),
        "mesh": {"sha256": _mesh_checksum(mesh, anchors)},
        "splits": {"train": [], "val": [], "test": []},
        "fields": [],
        "shards": [],
    }
    (folder / "manifest.json").write_text(json.dumps(manifest))
    got, got_anchors, where = load_dataset_mesh(folder)
    assert Path(where) == beam and got.n_nodes == mesh.n_nodes
    assert list(got_anchors) == list(anchors)


def test_generated_beam_dataset_uses_the_box_beam(tmp_path):
    folder = tmp_path / "beamds"
    folder.mkdir()
    manifest = {"format_version": 1, "config": GenerationConfig().as_dict(), "mesh": {}}
    (folder / "manifest.json").write_text(json.dumps(manifest))
    mesh, anchors, where = load_beam(folder)
    beam = box_beam(size=(6.0, 1.0, 1.0), resolution=(24, 4, 4))
    assert where == "generated box beam 24x4x4" and mesh.n_tets == beam.n_tets
    assert len(anchors) == (beam.X[:, 0] > 2.9).sum()


def test_a_dataset_folder_that_does_not_exist_is_said_so(tmp_path, capsys):
    nonexist = tmp_path / "nonexist"
    with pytest.raises(DatasetError, match="does not exist"):
        Dataset(nonexist)
    assert main(["train", str(nonexist), "--quiet", "--out", str(tmp_path / "n.npz")]) == 2
    err = capsys.readouterr().err
    assert f"{nonexist}: no such dataset folder (it does not exist)" in err
    assert "manifest" not in err
    (tmp_path / "afile").write_text("")
    with pytest.raises(DatasetError, match="not a folder"):
        Dataset(tmp_path / "afile")

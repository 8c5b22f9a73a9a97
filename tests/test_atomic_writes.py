"""Every kind of writer nnwarp has leaves no partial file under the final name when it
fails (or is interrupted) in the middle, and what a killed run left is cleaned up.

Each test makes the underlying write (bytes, a writer callback such as meshio's or
matplotlib's, numpy's savez and savetxt) write part of the file and then raise, and
checks that the path holds what it held before (or nothing) and that no temporary is
left beside it.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

import nnwarp.files as files
from nnwarp.data.dataset import GenerationConfig
from nnwarp.data.poses import PoseConfig
from nnwarp.data.runner import generate_dataset
from nnwarp.files import atomic_path, write_json
from nnwarp.mesh.generate import box_beam
from nnwarp.mesh.io import read_mesh, write_domains, write_mesh
from nnwarp.nn.netfile import load_net, save_net
from nnwarp.nn.nets import load_shipped_net
from nnwarp.sim.recording import FrameWriter, write_vtu


class Cut(OSError):
    """The write failing halfway (a full disk, a Ctrl-C inside the writer)."""


def _names(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def _killed_mid_write(path: Path, data: bytes = b"half") -> Path:
    """The temporary `atomic_path` makes for ``path``, left as a process killed while
    writing it (SIGKILL: no clean-up runs) leaves it."""
    tmp = atomic_path(path).__enter__()  # never exited: the process "died" here
    tmp.write_bytes(data)
    return tmp


@pytest.fixture
def mesh():
    return box_beam(size=(2.0, 1.0, 1.0), resolution=(2, 1, 1))


def test_bytes_writer_cut_halfway_leaves_the_old_file(tmp_path, monkeypatch):
    """atomic_write_bytes (JSON, PVD, OBJ, glTF, shards, Markdown)."""
    path = tmp_path / "figures.json"
    write_json(path, {"old": 1})

    def half(self: Path, data: bytes) -> int:
        with open(self, "wb") as fh:
            fh.write(data[: len(data) // 2])
        raise Cut("disk full")

    monkeypatch.setattr(Path, "write_bytes", half)
    with pytest.raises(Cut):
        write_json(path, {"new": list(range(100))})
    monkeypatch.undo()
    assert path.read_text() == '{\n "old": 1\n}' and _names(tmp_path) == ["figures.json"]


def test_callback_writer_cut_halfway_leaves_no_file(tmp_path, monkeypatch, mesh):
    """atomic_write_with (meshio's VTU writer, matplotlib's savefig, pyvista's
    screenshot): a VTU frame."""
    import meshio

    def half(path: str, *args: object, **kwargs: object) -> None:
        Path(path).write_bytes(b"<VTKFile")
        raise Cut("disk full")

    monkeypatch.setattr(meshio, "write", half)
    with pytest.raises(Cut):
        write_vtu(tmp_path / "f_00000.vtu", mesh.X, mesh.tets, {})
    assert _names(tmp_path) == []


def test_savefig_cut_halfway_leaves_no_png(tmp_path, monkeypatch):
    from matplotlib.figure import Figure

    from nnwarp.evaluate.compare import plot_errors

    def half(self: Figure, fname: str, **kwargs: object) -> None:
        Path(fname).write_bytes(b"\x89PNG")
        raise Cut("disk full")

    monkeypatch.setattr(Figure, "savefig", half)
    result = {
        "mesh": {"name": "beam"},
        "config": {"static": False},
        "methods": {"full": {}, "linear": {"mean_error": 0.1, "final_error": 0.2}},
    }
    with pytest.raises(Cut):
        plot_errors(result, tmp_path / "errors.png")
    assert _names(tmp_path) == []


def test_savez_cut_halfway_leaves_the_old_net(tmp_path, monkeypatch):
    """np.savez into the temporary (net files and training checkpoints)."""
    net = load_shipped_net("neo-hookean")
    path = tmp_path / "net.npz"
    save_net(path, net)
    before = path.read_bytes()

    def half(fh, **arrays: np.ndarray) -> None:  # noqa: ANN001
        fh.write(b"PK\x03\x04 half an archive")
        raise Cut("disk full")

    monkeypatch.setattr(np, "savez", half)
    with pytest.raises(Cut):
        save_net(path, net)
    monkeypatch.undo()
    assert path.read_bytes() == before and _names(tmp_path) == ["net.npz"]
    assert load_net(path).layer_sizes == net.layer_sizes


def test_savetxt_cut_halfway_leaves_no_domains_file(tmp_path, monkeypatch):
    def half(fname: str, *args: object, **kwargs: object) -> None:
        Path(fname).write_text("3\n")
        raise Cut("disk full")

    monkeypatch.setattr(np, "savetxt", half)
    with pytest.raises(Cut):
        write_domains(tmp_path / "b.domains.txt", np.array([0, 1, 2]))
    assert _names(tmp_path) == []


@pytest.mark.parametrize("suffix", [".vtu", ".msh"])
def test_mesh_writer_cut_halfway_leaves_the_old_mesh(tmp_path, monkeypatch, mesh, suffix):
    import meshio

    path = tmp_path / f"m{suffix}"
    write_mesh(mesh, path)
    before = path.read_bytes()

    def half(self: meshio.Mesh, fname: str, *args: object, **kwargs: object) -> None:
        Path(fname).write_bytes(before[: len(before) // 2])
        raise Cut("disk full")

    monkeypatch.setattr(meshio.Mesh, "write", half)
    with pytest.raises(Cut):
        write_mesh(box_beam(resolution=(4, 1, 1)), path)
    assert path.read_bytes() == before and _names(tmp_path) == [path.name]


def test_a_tetgen_pair_cut_between_its_files_keeps_the_old_pair(tmp_path, monkeypatch, mesh):
    """The .node and .ele are renamed once both are written: a failure writing the .ele
    left the new .node beside the old .ele (a mesh of the new nodes and the old tets)."""
    base = tmp_path / "m"
    write_mesh(mesh, base.with_suffix(".node"))
    old = {s: base.with_suffix(s).read_bytes() for s in (".node", ".ele")}
    real, calls = np.savetxt, []

    def second_fails(fname: str, *args: object, **kwargs: object) -> None:
        calls.append(fname)
        if len(calls) == 2:  # the .ele
            Path(fname).write_text("12 4 0\n")
            raise Cut("disk full")
        real(fname, *args, **kwargs)

    monkeypatch.setattr(np, "savetxt", second_fails)
    with pytest.raises(Cut):
        write_mesh(box_beam(resolution=(4, 1, 1)), base.with_suffix(".node"))
    monkeypatch.undo()
    assert {s: base.with_suffix(s).read_bytes() for s in (".node", ".ele")} == old
    assert _names(tmp_path) == ["m.ele", "m.node"]
    assert read_mesh(base.with_suffix(".node")).n_tets == mesh.n_tets


def test_atomic_paths_renames_none_until_all_are_written(tmp_path):
    a, b = tmp_path / "a.txt", tmp_path / "b.txt"
    with pytest.raises(Cut), files.atomic_paths(a, b) as (ta, tb):
        ta.write_text("a")
        raise Cut("the second one fails")
    assert _names(tmp_path) == []
    with files.atomic_paths(a, b) as (ta, tb):
        ta.write_text("a")
        tb.write_text("b")
        assert _names(tmp_path) == sorted([ta.name, tb.name])  # none renamed yet
    assert (a.read_text(), b.read_text()) == ("a", "b") and _names(tmp_path) == ["a.txt", "b.txt"]


def test_stale_temporaries_are_the_writers_own_and_no_one_elses(tmp_path):
    mine = _killed_mid_write(tmp_path / "shard_00001.npz")
    older = tmp_path / ".shard_00002.json.k3j_x9ab.tmp"  # the writers' earlier naming
    older.write_text("half")
    other = _killed_mid_write(tmp_path / "notes.txt")
    theirs = tmp_path / ".shard_00003.npz"  # someone's hidden file, not a temporary
    theirs.write_text("keep")
    found = files.stale_temporaries(tmp_path, re.compile(r"shard_\d{5}\.(npz|json)"))
    assert found == sorted([mine, older])
    assert other.exists() and files.stale_temporaries(tmp_path / "nowhere", re.compile(".*")) == []


def test_a_resumed_generation_removes_what_a_killed_run_half_wrote(tmp_path):
    """The stale-temporary clean-up of `data generate` looked for ``.NAME.XXXX.tmp``,
    while the atomic writer names temporaries otherwise: a killed run's half-written
    shard stayed in the folder for good."""
    config = GenerationConfig(poses=4, pose=PoseConfig(steps=2), fields_per_shard=1, seed=3)
    out = tmp_path / "ds"
    out.mkdir()
    half = _killed_mid_write(out / "shard_00000.npz", b"PK\x03\x04 half a shard")
    theirs = out / ".draft.txt"
    theirs.write_text("someone's")
    generate_dataset(config, out, progress=False)
    assert not half.exists() and theirs.exists()
    assert not [p for p in out.iterdir() if p.name.startswith(".") and p != theirs]


def test_a_new_frame_series_removes_a_killed_runs_half_frames(tmp_path, mesh):
    half = _killed_mid_write(tmp_path / "frame_00003.vtu")
    pvd = _killed_mid_write(tmp_path / "frame.pvd")
    other = _killed_mid_write(tmp_path / "other_00000.vtu")  # another series: kept
    FrameWriter(mesh, tmp_path, name="frame")
    assert not half.exists() and not pvd.exists() and other.exists()


def test_a_new_frame_series_removes_frames_past_99999(tmp_path, mesh):
    """``{index:05d}`` writes frame 100,000 with six digits: a rerun removes those too
    (a five-digit pattern left them beside the new series), and no other stem's."""
    old = [tmp_path / f"frame_{k}.vtu" for k in ("00007", "100000", "1234567")]
    kept = [tmp_path / "frame_1234.vtu", tmp_path / "frames_100000.vtu"]
    for path in old + kept:
        path.write_text("old")
    FrameWriter(mesh, tmp_path, name="frame")
    assert [p.exists() for p in old] == [False] * 3
    assert all(p.exists() for p in kept)


def test_a_new_series_removes_the_old_index_before_its_frames(tmp_path, mesh, monkeypatch):
    """An interrupt while a rerun cleared the old series (10,000 files take seconds) left
    the old index listing frames partly deleted (render then failed on a missing VTU):
    the index, GIF and glTF go first, so what is left is frames with no index."""
    old = [tmp_path / f"frame_{k:05d}.vtu" for k in range(20)]
    made = [tmp_path / "frame.pvd", tmp_path / "frame.gif", tmp_path / "frame.glb"]
    for path in old + made:
        path.write_text("old")
    gone = []
    real = Path.unlink

    def unlink(self, missing_ok=False):  # noqa: ANN001, ANN202
        if len(gone) == 5:
            raise KeyboardInterrupt
        gone.append(self.name)
        real(self, missing_ok=missing_ok)

    monkeypatch.setattr(Path, "unlink", unlink)
    with pytest.raises(KeyboardInterrupt):
        FrameWriter(mesh, tmp_path, name="frame")
    assert not any(p.exists() for p in made)

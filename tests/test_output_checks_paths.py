"""Output paths are checked before any work: a folder given for a file, or a file given
for (or above) a folder, is one clear error (`nnwarp.files`), never an OSError from
inside the atomic writers after the computing."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import pytest

from nnwarp.cli import main
from nnwarp.errors import ParameterError
from nnwarp.files import (
    atomic_path,
    atomic_write_bytes,
    atomic_write_with,
    check_output_file,
    check_output_folder,
)


@pytest.fixture
def places(tmp_path: Path) -> tuple[Path, Path]:
    """(an empty regular file, an existing empty folder)."""
    afile = tmp_path / "afile"
    afile.write_bytes(b"")
    folder = tmp_path / "o2"
    folder.mkdir()
    return afile, folder


def test_atomic_writers_name_a_folder_given_as_a_file(places):
    _, folder = places
    with pytest.raises(ParameterError, match=rf"^{folder}: is a directory"):
        atomic_write_bytes(folder, b"{}")
    with pytest.raises(ParameterError, match="is a directory"):
        atomic_write_with(folder, lambda tmp: Path(tmp).write_text("x"))
    assert not list(folder.iterdir())  # no temporary file left in or beside it
    assert sorted(p.name for p in folder.parent.iterdir()) == ["afile", "o2"]


def test_atomic_writers_name_a_file_above_the_path(places):
    afile, _ = places
    for target in (afile / "x.json", afile / "deeper" / "x.json"):
        with pytest.raises(ParameterError, match=rf"a parent, {afile}, is an existing file"):
            atomic_write_bytes(target, b"{}")
        with pytest.raises(ParameterError, match="not a folder"), atomic_path(target):
            pass  # pragma: no cover - atomic_path refuses before yielding
    assert afile.read_bytes() == b""


def test_atomic_write_still_makes_folders_and_replaces_files(tmp_path):
    target = tmp_path / "a" / "b" / "x.json"
    atomic_write_bytes(target, b"1")
    atomic_write_bytes(target, b"2")
    assert target.read_bytes() == b"2" and sorted(p.name for p in target.parent.iterdir()) == [
        "x.json"
    ]


def test_check_helpers_refuse_wrong_kinds_and_make_nothing(places, tmp_path):
    afile, folder = places
    with pytest.raises(ParameterError, match=rf"^--json {folder}: is a directory"):
        check_output_file(folder, "--json")
    with pytest.raises(ParameterError, match=rf"^--out {afile}: is an existing file, not a"):
        check_output_folder(afile, "--out")
    with pytest.raises(ParameterError, match=rf"--json {afile}/x.json: a parent, {afile}, is"):
        check_output_file(afile / "x.json", "--json")
    with pytest.raises(ParameterError, match="is an existing file, not a folder"):
        check_output_folder(afile / "sub" / "dir", "--out")
    # good places pass, existing or not, and nothing is made by checking
    assert check_output_file(afile, "--json") == afile  # an existing file is replaced
    assert check_output_file(tmp_path / "new" / "x.json", "--json") == tmp_path / "new/x.json"
    assert check_output_folder(folder, "--out") == folder
    assert check_output_folder(tmp_path / "n1" / "n2", "--out") == tmp_path / "n1" / "n2"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "o2"]


def test_a_place_where_no_file_can_be_made_is_refused_up_front(tmp_path, monkeypatch):
    """os.access lets root pass where nothing can be written (a path under /proc passed
    and the run failed at its end); a probe file, made and removed, finds it."""
    import os

    monkeypatch.setattr(os, "access", lambda *a, **k: True)  # as root
    monkeypatch.setattr(
        tempfile, "mkstemp", lambda **k: (_ for _ in ()).throw(OSError(30, "Read-only file system"))
    )
    with pytest.raises(ParameterError, match=r"^--json .*: cannot write there \(.*Read-only"):
        check_output_file(tmp_path / "x.json", "--json")
    with pytest.raises(ParameterError, match=r"^--out .*: cannot write there"):
        check_output_folder(tmp_path / "out", "--out")
    monkeypatch.undo()
    assert check_output_file(tmp_path / "x.json", "--json") == tmp_path / "x.json"
    assert list(tmp_path.iterdir()) == []  # the probe is gone


def _cases(afile: Path, folder: Path) -> list[tuple[list[str], str]]:
    parent = f"a parent, {afile}, is an existing file, not a folder"
    return [
        (["simulate", "--frames", "1", "--quiet", "--json", str(folder)], "is a directory"),
        (["compare", "beam", "--quiet", "--json", str(folder)], "is a directory"),
        (["bench", "--quiet", "--json", str(folder)], "is a directory"),
        (["mesh", "domains", "beam", "--out", str(folder)], "is a directory"),
        (["view", "beam", "--screenshot", str(folder)], "is a directory"),
        (["evaluate", "--quick", "--quiet", "--out", str(afile)], "is an existing file"),
        (["compare", "beam", "--quiet", "--out", str(afile)], "is an existing file"),
        (["demo", "--quick", "--out", str(afile)], "is an existing file, not a folder"),
        (["extrapolation", "--quick", "--out", str(afile)], "is an existing file"),
        (["simulate", "--quiet", "--json", str(afile / "x.json")], parent),
        (["view", "beam", "--screenshot", str(afile / "s.png")], parent),
        (["mesh", "domains", "beam", "--out", str(afile / "d.txt")], parent),
        (["isomorphism", "--quick", "--quiet", "--json", str(afile / "i.json")], parent),
        (["render", "f.pvd", "--out", str(folder)], "is a directory"),
    ]


def test_cli_refuses_bad_output_paths_up_front(places, capsys):
    afile, folder = places
    for argv, message in _cases(afile, folder):
        t0 = time.perf_counter()
        assert main(argv) == 2, argv
        seconds = time.perf_counter() - t0
        err = capsys.readouterr().err
        option = [a for a in argv if a.startswith("--")][-1]
        assert err.startswith(f"nnwarp: error: {option} "), (argv, err)
        assert message in err and "Traceback" not in err, (argv, err)
        assert seconds < 2.0, (argv, seconds)  # refused before the work, not after
    assert afile.read_bytes() == b"" and not list(folder.iterdir())


@pytest.mark.parametrize("json", ["o/frames", "o"])
def test_simulate_refuses_a_json_on_its_output_folder_before_the_run(tmp_path, json, capsys):
    """``--json`` naming the output folder (or one above it) passed the up-front check,
    the folder not being there yet, and failed only after the whole run."""
    out = tmp_path / "o" / "frames"
    argv = ["simulate", "--frames", "1", "--quiet", "--out", str(out)]
    assert main([*argv, "--json", str(tmp_path / json)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"nnwarp: error: --json {tmp_path / json}: is "), err
    assert f"output folder {out}, which the run makes; give a file name" in err, err
    assert not out.exists()


@pytest.mark.parametrize("name", ["frame.pvd", "frame_00001.vtu", "frame.gif"])
def test_simulate_refuses_a_json_on_a_file_of_its_frame_series(tmp_path, name, capsys):
    """``--json out/frame.pvd`` replaced the run's own PVD index with the JSON, silently;
    a JSON beside the frames under another name is fine."""
    out = tmp_path / "frames"
    argv = ["simulate", "--frames", "1", "--quiet", "--out", str(out)]
    assert main([*argv, "--json", str(out / name)]) == 2
    err = capsys.readouterr().err
    assert f"the run writes {name} itself" in err, err
    assert not out.exists()
    assert main([*argv, "--json", str(out / "run.json")]) == 0
    assert (out / "run.json").is_file() and (out / "frame.pvd").is_file()


def test_write_json_is_strict_json_with_null_for_non_finite_numbers(tmp_path):
    """NaN and inf become null (json.dumps would write NaN / Infinity, which JSON readers
    refuse); numpy scalars and arrays become numbers and lists; a folder is refused."""
    import json

    import numpy as np

    from nnwarp.files import write_json

    data = {"a": float("nan"), "b": [1.0, float("inf")], "c": np.float32(2.5), "d": np.arange(3)}
    path = write_json(tmp_path / "f.json", data)
    text = path.read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"a": None, "b": [1.0, None], "c": 2.5, "d": [0, 1, 2]}
    with pytest.raises(ParameterError, match="is a directory"):
        write_json(tmp_path, data)

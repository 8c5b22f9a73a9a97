"""The commands `nnwarp demo --quick`, `mesh`, `data generate` + `train`, `compare`,
`bench` and `extrapolation`, run in-process through `nnwarp.cli.main`, each checked by
the numbers it prints or writes. (Signals, kills and the installed entry point are
tested in subprocesses elsewhere: tests/test_loud_failures.py, tests/test_packaging.py.)
"""

from __future__ import annotations

import json
import re
from importlib.util import find_spec
from pathlib import Path

import numpy as np
import pytest

from conftest import AUTHORS, MESHES
from nnwarp.cli import main
from nnwarp.mesh.io import read_mesh


def nnwarp(capsys: pytest.CaptureFixture, *args: str) -> tuple[int, str, str]:
    """Run one command in-process: (exit code, stdout, stderr)."""
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def test_demo_quick_writes_animation_table_and_beats_linear(tmp_path, capsys):
    out = tmp_path / "out"
    code, _, err = nnwarp(capsys, "demo", "--quick", "--out", out)
    assert code == 0, err
    assert len(list((out / "beam").glob("beam_*.vtu"))) == 40
    row = next(line for line in (out / "summary.md").read_text().splitlines() if "| beam |" in line)
    cells = [c.strip() for c in row.strip("|").split("|")]
    dyn_linear, dyn_nnwarp = (float(c.split("%")[0]) for c in cells[3:5])
    static_linear, static_nnwarp = (float(c.rstrip("%")) for c in cells[5:7])
    # the settled shape: NNWarp far closer to full FEM than linear (measured 3.7% vs 25.6%)
    assert static_nnwarp < 0.5 * static_linear
    assert dyn_nnwarp < dyn_linear
    # NNWarp's frame against full FEM's on the same mesh: the column is the ratio of the
    # two medians. Its size depends on the machine's load (measured 4x under the parallel
    # test run, 40x alone), so only its sign is asserted: one pre-factorized solve and a
    # net are cheaper than a Newton frame with its refactorizations.
    nnwarp_ms, full_ms = float(cells[7]), float(cells[8])
    speedup = float(cells[9].rstrip("x"))
    assert speedup == pytest.approx(full_ms / nnwarp_ms, rel=0.2, abs=1)
    assert full_ms > nnwarp_ms


def test_mesh_info_and_convert(tmp_path, capsys):
    code, out, err = nnwarp(capsys, "mesh", "info", AUTHORS / "dummybar.1")
    assert code == 0, err
    data = json.loads(out)
    assert (data["nodes"], data["tets"]) == (967, 2629)
    assert abs(data["volume"] - 6.0) < 1e-9
    vtu = tmp_path / "beam.vtu"
    code, _, err = nnwarp(capsys, "mesh", "convert", AUTHORS / "dummybar.1", vtu)
    assert code == 0, err
    _, out, _ = nnwarp(capsys, "mesh", "info", vtu)
    again = json.loads(out)
    assert (again["nodes"], again["tets"]) == (967, 2629)
    assert abs(again["volume"] - 6.0) < 1e-9


def test_convert_says_when_the_numbering_changes(tmp_path, capsys):
    """A 1-based Vega file converted to .node is numbered from 0: the same anchor file
    then held the next node, and convert said nothing. It notes it; a 0-based file
    converts without a note."""
    code, _, err = nnwarp(
        capsys, "mesh", "convert", MESHES / "classic" / "beam3_tet.veg", tmp_path / "b.node"
    )
    assert code == 0 and "numbered its nodes from 1" in err and "pick other nodes" in err
    code, _, err = nnwarp(capsys, "mesh", "convert", tmp_path / "b.node", tmp_path / "b.vtu")
    assert code == 0 and "note" not in err


def test_bad_mesh_is_a_clear_error_not_a_traceback(tmp_path, capsys):
    bad = tmp_path / "bad.node"
    bad.write_text("3 3 0 0\n0 0 0 0\n1 1 0\n")
    (tmp_path / "bad.ele").write_text("1 4 0\n0 0 1 2 3\n")
    code, _, err = nnwarp(capsys, "mesh", "info", bad)
    assert code == 2
    assert "bad.node" in err and "Traceback" not in err


def test_data_generate_then_train(tmp_path, capsys):
    data = tmp_path / "ds"
    code, out, err = nnwarp(
        capsys,
        *("data", "generate", "--quiet", "--poses", "6", "--steps", "2"),
        *("--fields-per-shard", "3", "--out", data),
    )
    assert code == 0, err
    manifest = json.loads((data / "manifest.json").read_text())
    assert manifest["totals"]["poses"] >= 6
    net = tmp_path / "net.npz"
    if find_spec("torch") is None:  # no train extra: an install hint, not a traceback
        code, _, err = nnwarp(capsys, "train", data, "--out", net, "--epochs", "2", "--quiet")
        assert code == 2 and "pip install 'nnwarp[train]'" in err
        return
    code, out, err = nnwarp(capsys, "train", data, "--out", net, "--epochs", "2", "--quiet")
    assert code == 0, err
    # the MSE the write gate compares, beside the zero net's (it printed the standardized
    # MSE, about 1 for any net, as if worse than the zero net's)
    shown = re.search(r"validation MSE (\S+) \(the zero net's: (\S+)\)", out)
    assert shown and float(shown[1]) < float(shown[2]), out
    from nnwarp.nn.netfile import load_net

    mlp = load_net(net, expect_material="neo-hookean")
    assert mlp.layer_sizes == (7, 16, 16, 3)
    assert mlp.metadata["output_scaling"] == "relative"
    assert mlp.metadata["dataset_poses"] == manifest["totals"]["poses"]


def test_tetrahedralize_gives_a_valid_mesh(tmp_path, capsys):
    tets = tmp_path / "bunny.vtu"
    code, _, err = nnwarp(capsys, "mesh", "tetrahedralize", MESHES / "classic" / "bunny.off", tets)
    assert code == 0, err
    mesh = read_mesh(tets)
    assert mesh.n_tets > 1000 and mesh.volumes.min() > 0
    # the bunny is closed: the tets fill its bounding box only partly
    box = np.prod(np.ptp(mesh.X, axis=0))
    assert 0.2 * box < mesh.volume < box


def test_compare_and_bench_report_their_figures(tmp_path, capsys):
    cmp_json = tmp_path / "compare.json"
    code, out, err = nnwarp(
        capsys,
        *("compare", "beam", "--methods", "linear,modal,nnwarp", "--static", "--young", "2e3"),
        *("--timing-frames", "2", "--resolution", "12,2,2", "--json", cmp_json),
        *("--out", tmp_path / "c"),
    )
    assert code == 0, err
    rows = json.loads(cmp_json.read_text())["methods"]
    assert list(rows) == ["linear", "modal", "nnwarp", "full"]
    assert rows["full"]["mean_error"] == 0.0
    # the beam sagging under gravity at E = 2e3: NNWarp well below linear
    assert 0 < rows["nnwarp"]["mean_error"] < 0.5 * rows["linear"]["mean_error"]
    assert "| NNWarp |" in out
    bench_json = tmp_path / "bench.json"
    code, out, err = nnwarp(
        capsys, "bench", "--models", "beam", "--frames", "2", "--json", bench_json
    )
    assert code == 0, err
    (row,) = json.loads(bench_json.read_text())["rows"]
    assert (row["model"], row["tets"]) == ("beam", 2629)
    assert 0 < row["solve_ms"] < row["frame_ms"] and row["fps"] == pytest.approx(
        1e3 / row["frame_ms"]
    )


@pytest.mark.slow
def test_extrapolation_writes_its_study(tmp_path, capsys):
    ext_json = tmp_path / "ext.json"
    code, _, err = nnwarp(
        capsys, "extrapolation", "--quick", "--json", ext_json, "--out", tmp_path / "x"
    )
    assert code == 0, err
    rows = json.loads(ext_json.read_text())["magnitude"]["rows"]
    inside = [r for r in rows if r["in_coverage"]]
    assert inside and all(r["err_clamp"] < r["err_linear"] for r in inside)
    assert list(Path(tmp_path / "x").glob("*.png"))


def test_simulates_end_of_run_files_are_checked_first_and_json_comes_before_exports(
    tmp_path, capsys, monkeypatch
):
    """A folder named frame.glb was found after the whole run, and the --json file was
    lost with it; a full disk in the export was a traceback after the frames, also
    without --json. The GIF and export names are checked before the run, and --json is
    written before the exports."""
    out = tmp_path / "run"
    (out / "frame.glb").mkdir(parents=True)
    base = ["simulate", "--method", "linear", "--frames", "3", "--out", out]
    code, _, err = nnwarp(capsys, *base, "--export", "gltf", "--json", tmp_path / "a.json")
    assert code == 2 and "frame.glb: is a directory" in err
    assert not (out / "frame.pvd").exists() and not (tmp_path / "a.json").exists()

    import nnwarp.render.export as export

    def full_disk(*args, **kwargs):
        raise OSError(27, "File too large", str(out / "frame.glb"))

    (out / "frame.glb").rmdir()
    monkeypatch.setattr(export, "export_series", full_disk)
    code, _, err = nnwarp(capsys, *base, "--export", "gltf", "--json", tmp_path / "b.json")
    assert code == 2 and "could not write" in err and "Traceback" not in err
    assert json.loads((tmp_path / "b.json").read_text())["frames"] == 3

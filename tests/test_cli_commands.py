"""`nnwarp demo --quick`, the mesh commands and data generate + train in a subprocess."""

from __future__ import annotations

import json
import subprocess
import sys
from importlib.util import find_spec
from pathlib import Path

from conftest import AUTHORS, MESHES  # noqa: E402


def nnwarp(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "nnwarp.cli", *args],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=cwd,
    )


def test_demo_quick_writes_animation_table_and_beats_linear(tmp_path):
    out = tmp_path / "out"
    done = nnwarp("demo", "--quick", "--out", str(out))
    assert done.returncode == 0, done.stderr
    pvd = out / "beam" / "beam.pvd"
    assert pvd.is_file() and len(list((out / "beam").glob("beam_*.vtu"))) == 40
    summary = (out / "summary.md").read_text()
    assert "| beam |" in summary
    row = next(line for line in summary.splitlines() if line.startswith("| beam |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    static_linear, static_nnwarp = (float(c.rstrip("%")) for c in cells[5:7])
    # the settled shape: NNWarp far closer to full FEM than linear (measured 3.7% vs 25.6%)
    assert static_nnwarp < 0.5 * static_linear
    if (out / "beam.gif").exists():
        assert (out / "beam_comparison.png").stat().st_size > 0


def test_mesh_info_and_convert(tmp_path):
    info = nnwarp("mesh", "info", str(AUTHORS / "dummybar.1"))
    assert info.returncode == 0, info.stderr
    data = json.loads(info.stdout)
    assert (data["nodes"], data["tets"]) == (967, 2629)
    assert abs(data["volume"] - 6.0) < 1e-9
    out = tmp_path / "beam.vtu"
    conv = nnwarp("mesh", "convert", str(AUTHORS / "dummybar.1"), str(out))
    assert conv.returncode == 0, conv.stderr
    again = json.loads(nnwarp("mesh", "info", str(out)).stdout)
    assert (again["nodes"], again["tets"]) == (967, 2629)


def test_bad_mesh_is_a_clear_error_not_a_traceback(tmp_path):
    bad = tmp_path / "bad.node"
    bad.write_text("3 3 0 0\n0 0 0 0\n1 1 0\n")
    (tmp_path / "bad.ele").write_text("1 4 0\n0 0 1 2 3\n")
    done = nnwarp("mesh", "info", str(bad))
    assert done.returncode == 2
    assert "bad.node" in done.stderr and "Traceback" not in done.stderr


def test_data_generate_then_train(tmp_path):
    data = tmp_path / "ds"
    gen = nnwarp(
        "data",
        "generate",
        "--quiet",
        "--poses",
        "6",
        "--steps",
        "2",
        "--fields-per-shard",
        "3",
        "--out",
        str(data),
    )
    assert gen.returncode == 0, gen.stderr
    assert "poses" in gen.stdout and (data / "manifest.json").is_file()
    net = tmp_path / "net.npz"
    train = nnwarp("train", str(data), "--out", str(net), "--epochs", "2", "--quiet")
    if find_spec("torch") is None:  # no train extra: an install hint, not a traceback
        assert train.returncode == 2 and "pip install 'nnwarp[train]'" in train.stderr
        assert "Traceback" not in train.stderr
        return
    assert train.returncode == 0, train.stderr
    assert net.stat().st_size > 1000 and net.with_suffix(".png").stat().st_size > 0
    from nnwarp.nn.netfile import load_net

    mlp = load_net(net, expect_material="neo-hookean")
    assert mlp.layer_sizes == (7, 16, 16, 3)
    assert mlp.metadata["output_scaling"] == "relative"


SHARED = MESHES


def test_tetrahedralize_compare_bench_extrapolation(tmp_path):
    tets = tmp_path / "bunny.vtu"
    done = nnwarp("mesh", "tetrahedralize", str(SHARED / "classic" / "bunny.off"), str(tets))
    assert done.returncode == 0, done.stderr
    assert json.loads(nnwarp("mesh", "info", str(tets)).stdout)["tets"] > 1000
    cmp_json = tmp_path / "compare.json"
    done = nnwarp(
        "compare",
        "beam",
        "--methods",
        "linear,modal,nnwarp",
        "--frames",
        "2",
        "--resolution",
        "12,2,2",
        "--json",
        str(cmp_json),
        "--out",
        str(tmp_path / "c"),
    )
    assert done.returncode == 0, done.stderr
    assert cmp_json.stat().st_size > 0
    bench_json = tmp_path / "bench.json"
    done = nnwarp("bench", "--models", "beam", "--frames", "2", "--json", str(bench_json))
    assert done.returncode == 0, done.stderr
    assert "beam" in bench_json.read_text()
    ext_json = tmp_path / "ext.json"
    done = nnwarp("extrapolation", "--quick", "--json", str(ext_json), "--out", str(tmp_path / "x"))
    assert done.returncode == 0, done.stderr
    assert ext_json.stat().st_size > 0 and list((tmp_path / "x").glob("*.png"))

"""Every example runs at a small size (``main(quick=True)``) and gives a sane number."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path
from types import ModuleType

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def load(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_example_is_tested():
    tested = {
        "01_linear_beam",
        "02_nnwarp_beam",
        "03_train_small_net",
        "04_run_scene",
        "05_bouncing_bunny",
    }
    assert {p.stem for p in EXAMPLES.glob("*.py")} == tested


def test_01_linear_beam(tmp_path):
    tip = load("01_linear_beam").main(quick=True, out=tmp_path)
    assert -0.2 < tip < -0.01  # the free end sags
    assert len(list(tmp_path.glob("linear_beam_*.vtu"))) == 10
    assert (tmp_path / "linear_beam.pvd").is_file()


def test_02_nnwarp_beam():
    errors = load("02_nnwarp_beam").main(quick=True)
    assert set(errors) == {"nnwarp", "linear"}
    assert all(math.isfinite(e) and 0 <= e < 0.25 for e in errors.values())


def test_03_train_small_net(tmp_path):
    pytest.importorskip("torch")
    result = load("03_train_small_net").main(quick=True, out=tmp_path)
    assert (tmp_path / "net.npz").is_file()
    rows = result["methods"]
    assert set(rows) == {"linear", "nnwarp", "full"}
    assert all(math.isfinite(r["mean_error"]) for r in rows.values())
    assert rows["full"]["mean_error"] == 0.0


def test_04_run_scene(tmp_path):
    result = load("04_run_scene").main(quick=True, out=tmp_path)
    assert result.frames == 5 and result.stopped is None
    assert result.pvd == tmp_path / "frame.pvd" and result.pvd.is_file()


def test_05_bouncing_bunny(tmp_path):
    pytest.importorskip("tetgen")
    example = load("05_bouncing_bunny")
    result = example.main(quick=True, out=tmp_path, gif=False)
    assert result["contact_steps"] >= 1 and 0 < result["rebound_speed"] < result["impact_speed"]
    assert 0 < result["max_local_u"] < 0.2 and result["lowest_node"] > -0.01
    # issue 22's bouncing bunny, at the quick size: no popping, at rest, no penetration
    assert result["max_jump_ratio"] <= 3.0 and result["penetration"] <= 0.01
    assert result["rest_after_impact"] < 0.5


@pytest.mark.parametrize("frames", [0, -3])
def test_05_bouncing_bunny_refuses_a_frame_count_below_one(frames):
    from nnwarp.errors import ParameterError

    with pytest.raises(ParameterError, match="frames must be a positive integer"):
        load("05_bouncing_bunny").main(quick=True, frames=frames, gif=False)


def test_05_bouncing_bunny_gif_of_one_frame(tmp_path):
    pytest.importorskip("tetgen")
    pytest.importorskip("pyvista")
    load("05_bouncing_bunny").main(quick=True, frames=1, out=tmp_path)
    assert (tmp_path / "bouncing_bunny.gif").is_file()

"""The extrapolation study (nnwarp.evaluate.extrapolation) on a small generated beam."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from nnwarp.evaluate.extrapolation import METHODS, markdown_table, run_study, to_json
from nnwarp.mesh.anchors import anchors_where
from nnwarp.mesh.generate import box_beam
from nnwarp.nn.nets import load_shipped_net


@pytest.fixture(scope="module")
def result(tmp_path_factory: pytest.TempPathFactory) -> dict:
    mesh = box_beam(size=(6.0, 1.0, 1.0), resolution=(12, 2, 2))
    out = tmp_path_factory.mktemp("extrapolation")
    return run_study(
        mesh,
        anchors_where(mesh, "x > 2.9"),
        load_shipped_net("neo-hookean"),
        out=out,
        fractions=(0.3, 1.0, 1.5, 2.0),
        angles=(0.6, 2.2, 3.0),
    )


def test_numbers_are_finite(result: dict) -> None:
    for key in ("magnitude", "direction"):
        for row in result[key]["rows"]:
            for m in METHODS:
                assert math.isfinite(row[f"err_{m}"]), (key, m, row)
            assert 0.0 <= row["outside_fraction"] <= 1.0
    assert [r["fraction"] for r in result["magnitude"]["rows"]] == [0.3, 1.0, 1.5, 2.0]


def test_outside_grows_beyond_coverage(result: dict) -> None:
    out = [r["outside_fraction"] for r in result["magnitude"]["rows"]]
    assert out[-1] > out[0]
    assert np.all(np.diff(out[1:]) >= 0.0)


def test_fallback_bounds_the_error(result: dict) -> None:
    last = result["magnitude"]["rows"][-1]
    assert last["err_fallback"] <= last["err_warn"] + 1e-12
    s = result["summary"]["magnitude"]
    assert s["fallback"] <= s["warn"] + 1e-12


def test_tables_plots_json(result: dict) -> None:
    text = markdown_table(result)
    assert "Magnitude sweep" in text and "Direction sweep" in text
    assert len(result["plots"]) == 2
    for p in result["plots"]:
        assert Path(p).stat().st_size > 1000
    clean = to_json(result)
    assert "NaN" not in __import__("json").dumps(clean)

"""benchmarks/warp_ceiling.py: the in-sample fit that bounds a per-node warp."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import MESHES  # noqa: E402
from nnwarp.evaluate.generalization import models
from nnwarp.evaluate.metrics import relative_l2
from nnwarp.nn.features import from_aligned, to_aligned
from nnwarp.nn.warp import RELATIVE_FLOOR

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def ceiling(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    import warp_ceiling

    yield warp_ceiling
    sys.modules.pop("warp_ceiling", None)


def test_case_arrays_hold_the_aligned_target_of_full_fem(ceiling):
    """The target brought back by the warp is full FEM's pose, exactly; the linear,
    rotated and family errors are the suite's."""
    case = ceiling.case_arrays(models(MESHES, quick=True)[0], "gravity", 0.1)
    u = case["a"] + case["frame"].radius * from_aligned(case["Q"], case["target"])
    assert np.allclose(u, case["full"], atol=1e-12 * np.abs(case["full"]).max())
    assert case["x"].shape == (len(case["a"]), 7)
    assert relative_l2(case["a"], case["full"]) == pytest.approx(case["errors"]["rotated"])
    assert 0 < case["errors"]["linear"] < 1


def test_fit_recovers_a_correction_a_net_can_represent(ceiling):
    """With full FEM's pose replaced by a warp of a known smooth correction of the
    runtime's form s (h(x) - h(x_0)), the fit gets far below linear's error, and a
    one-unit net does worse than a 16 x 16 one (the fit is not a constant)."""
    case = ceiling.case_arrays(models(MESHES, quick=True)[0], "gravity", 0.1)
    x = case["x"]
    x0 = x.copy()
    x0[:, :2] = 0.0
    lift = np.array([[0.8, -0.5, 0.3], [1.5, 0.2, -0.7], [0.1, 0.9, 0.4]])

    def h(v):
        return np.tanh(v[:, :3] @ lift)

    s = np.maximum(x[:, 0], RELATIVE_FLOOR)[:, None]
    y = 0.05 * s * (h(x) - h(x0))
    case["full"] = case["a"] + case["frame"].radius * from_aligned(case["Q"], y)
    case["target"] = to_aligned(case["Q"], case["full"] - case["a"]) / case["frame"].radius
    case["errors"]["linear"] = relative_l2(case["a"], case["full"])  # the no-net error
    [good] = ceiling.fit([case], (16, 16), steps=1500, batch=len(x))
    [poor] = ceiling.fit([case], (1,), steps=300, batch=len(x))
    assert good < 0.05 * case["errors"]["linear"]
    assert poor > good

"""The trajectory suite (`nnwarp.evaluate.dynamics`, benchmarks/dynamics.py)."""

from __future__ import annotations

import json
import math
import runpy
import sys
from pathlib import Path

import numpy as np
import pytest

from nnwarp.evaluate.dynamics import Case, Run, Variant, oscillation, plot_run, run_case
from nnwarp.mesh.load import beam_like

ROOT = Path(__file__).resolve().parents[2]


def test_oscillation_of_a_damped_cosine():
    """Frequency and logarithmic decrement of exp(-zeta w t) cos(w_d t) from its extrema."""
    dt, f_d, zeta = 1 / 150, 1.3, 0.05
    wd = 2 * math.pi * f_d
    w = wd / math.sqrt(1 - zeta**2)
    t = np.arange(0, 4.0 + dt / 2, dt)
    y = 0.2 + np.exp(-zeta * w * t) * np.cos(wd * t)
    osc = oscillation(y, dt, equilibrium=0.2)
    assert osc["frequency"] == pytest.approx(f_d, rel=0.01)
    decrement = 2 * math.pi * zeta / math.sqrt(1 - zeta**2)
    assert osc["log_decrement"] == pytest.approx(decrement, rel=0.03)


def test_run_case_and_its_plot(tmp_path):
    """A tiny drop: full FEM's row, every variant's, and the Fig. 15 plot is written."""
    mesh = beam_like("box", (8, 2, 2))
    variants = [
        Variant("linear", "linear"),
        Variant("nnwarp+warp-inertia", "nnwarp", 0, "warp-inertia"),
    ]
    res = run_case(Case("box", young=2e3), Run("drop", "newmark", 1 / 30, 0.4), variants, mesh=mesh)
    assert set(res["methods"]) == {"linear", "nnwarp+warp-inertia"}
    assert len(res["time"]) == len(res["full"]["signal"]) == 13
    for r in res["methods"].values():
        assert 0 <= r["mean_error"] < 1 and r["ms_per_frame"] > 0
    png = plot_run(res, tmp_path / "fig15.png")
    assert png.stat().st_size > 1000


@pytest.mark.slow
def test_benchmark_tiny_mode_runs(tmp_path, monkeypatch):
    """benchmarks/dynamics.py --tiny writes its JSON and a plot per run (about 10 s)."""
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    out, js = tmp_path / "plots", tmp_path / "dyn.json"
    argv = ["dynamics.py", "--tiny", "--no-corotational", "--json", str(js), "--out", str(out)]
    monkeypatch.setattr(sys, "argv", argv)
    with pytest.raises(SystemExit) as done:
        runpy.run_path(str(ROOT / "benchmarks" / "dynamics.py"), run_name="__main__")
    assert done.value.code == 0
    assert len(json.loads(js.read_text())["runs"]) == 2
    assert len(list(out.glob("*.png"))) == 2

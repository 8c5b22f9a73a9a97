"""The trajectory suite (`nnwarp.evaluate.dynamics`, benchmarks/dynamics.py)."""

from __future__ import annotations

import json
import math
import runpy
import sys
from pathlib import Path

import numpy as np
import pytest

from nnwarp.evaluate import dynamics
from nnwarp.evaluate.dynamics import Case, Run, Variant, oscillation, plot_run, run_case
from nnwarp.mesh.load import beam_like

ROOT = Path(__file__).resolve().parents[2]


def _drop(eq: float, f_d: float, zeta: float, duration: float, dt: float = 1 / 150):
    """A linear oscillator dropped from rest onto the offset equilibrium ``eq``: y(0) = 0,
    y'(0) = 0, so t = 0 is an extremum; (t, y, the analytic log decrement)."""
    wd = 2 * math.pi * f_d
    sigma = zeta * wd / math.sqrt(1 - zeta**2)
    t = np.arange(0, duration + dt / 2, dt)
    y = eq * (1 - np.exp(-sigma * t) * (np.cos(wd * t) + sigma / wd * np.sin(wd * t)))
    return t, y, 2 * math.pi * zeta / math.sqrt(1 - zeta**2)


def test_oscillation_of_a_damped_cosine():
    """Frequency and logarithmic decrement of 0.2 + exp(-zeta w t) cos(w_d t) from its
    extrema, and the centre it decays toward."""
    dt, f_d, zeta = 1 / 150, 1.3, 0.05
    wd = 2 * math.pi * f_d
    w = wd / math.sqrt(1 - zeta**2)
    t = np.arange(0, 4.0 + dt / 2, dt)
    y = 0.2 + np.exp(-zeta * w * t) * np.cos(wd * t)
    osc = oscillation(y, dt)
    assert osc["frequency"] == pytest.approx(f_d, rel=0.01)
    decrement = 2 * math.pi * zeta / math.sqrt(1 - zeta**2)
    assert osc["log_decrement"] == pytest.approx(decrement, rel=0.03)
    assert osc["centre"] == pytest.approx(0.2, abs=0.01)


def test_decrement_of_a_drop_is_its_own_not_a_static_equilibrium_s():
    """A heavily damped drop onto an offset equilibrium, three extrema in all (t = 0, the
    first swing's end, the second's): the decrement is the analytic one and the centre
    the equilibrium, with no equilibrium given. The old arithmetic (deviations from a
    given equilibrium) gave it exactly only at the true one: 6.5 % low, as the refined
    NNWarp's static solve on the beam, it was off by more than a quarter."""
    dt = 1 / 150
    t, y, decrement = _drop(4.84, 0.27, 0.3, duration=4.0, dt=dt)
    osc = oscillation(y, dt)
    assert len(osc["extrema_v"]) == 3
    assert osc["log_decrement"] == pytest.approx(decrement, rel=0.01)
    assert osc["centre"] == pytest.approx(4.84, rel=0.005)
    v = np.asarray(osc["extrema_v"])

    def old(eq: float) -> float:  # 2 x mean log ratio of deviations from eq
        dev = np.abs(v - eq)
        return 2 * float(np.mean(np.log(dev[:-1] / dev[1:])))

    assert old(4.84) == pytest.approx(decrement, rel=0.01)
    assert abs(old(4.526) / decrement - 1) > 0.25


def test_fewer_than_three_extrema_give_no_decrement():
    """Two extrema (t = 0 and the first swing's end: 3 s of the beam's 0.27 Hz drop) are
    one ratio, about whatever equilibrium: NaN (null in JSON), the frequency kept."""
    dt = 1 / 30
    _, y, _ = _drop(4.84, 0.27, 0.3, duration=3.0, dt=dt)
    osc = oscillation(y, dt)
    assert len(osc["extrema_v"]) == 2
    assert math.isnan(osc["log_decrement"]) and math.isnan(osc["centre"])
    assert osc["frequency"] == pytest.approx(0.27, rel=0.02)


def test_run_case_decrement_does_not_read_the_static_equilibrium(monkeypatch):
    """A method whose static solve is off (here 10 % short, as a refined NNWarp's two
    static iterations are of where its refined steps go) keeps the decrement of its
    trajectory: the same as with its true static solve (before the fix, deviations
    from the short one gave 0.339 against 0.299), and its centre is near the true
    equilibrium."""
    mesh = beam_like("box", (8, 2, 2))
    case, run = Case("box", young=5e4, rayleigh=(0.5, 0.002)), Run("drop", "newmark", 1 / 30, 1.0)
    variants = [Variant("linear", "linear")]
    true = run_case(case, run, variants, mesh=mesh)["methods"]["linear"]
    real = dynamics.build

    def short(method, setup, options=None):
        sim = real(method, setup) if options is None else real(method, setup, options)
        if method == "linear":
            solve = sim.equilibrium
            sim.equilibrium = lambda forces: (0.9 * solve(forces)[0], True)
        return sim

    monkeypatch.setattr(dynamics, "build", short)
    off = run_case(case, run, variants, mesh=mesh)["methods"]["linear"]
    assert off["static_equilibrium"] == pytest.approx(0.9 * true["static_equilibrium"])
    assert len(off["extrema_v"]) >= 3 and math.isfinite(off["log_decrement"])
    assert off["log_decrement"] == pytest.approx(true["log_decrement"], rel=1e-9)
    assert off["centre"] == pytest.approx(true["static_equilibrium"], rel=0.03)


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
    runpy.run_path(str(ROOT / "benchmarks" / "dynamics.py"), run_name="__main__")  # no exit
    text = js.read_text()
    assert "NaN" not in text  # strict JSON: a decrement of too few extrema is null
    runs = json.loads(text)["runs"]
    assert len(runs) == 2
    assert any(r["full"]["log_decrement"] is None for r in runs)
    assert len(list(out.glob("*.png"))) == 2


@pytest.mark.parametrize(
    "bad",
    [
        ["--fixes", "nosuch"],
        ["--tiny", "--cases", "nosuch"],
        ["--tiny", "--cases", "beam"],
        ["--tiny", "--integrators", "implicit-euler"],
        ["--tiny", "--steps", "150"],
        ["--refine", "-1"],
    ],
)
def test_benchmark_refuses_a_choice_that_selects_nothing(bad, monkeypatch, capsys):
    """A filter naming nothing the mode runs is a usage error (exit 2) naming the
    mode's choices, before any run."""
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    monkeypatch.setattr(sys, "argv", ["dynamics.py", *bad])
    with pytest.raises(SystemExit) as done:
        runpy.run_path(str(ROOT / "benchmarks" / "dynamics.py"), run_name="__main__")
    assert done.value.code == 2
    err = capsys.readouterr().err
    assert "error:" in err and "Traceback" not in err
    if bad[0] == "--tiny":
        assert "choose from" in err

"""Evaluation: error measure, static NNWarp vs linear, frequency detector, CLI."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from nnwarp.data.fields import FieldSpec
from nnwarp.errors import ConvergenceError, ParameterError
from nnwarp.evaluate.accuracy import dynamic_errors, markdown_table, static_errors
from nnwarp.evaluate.metrics import relative_l2, relative_l2_series, summarize
from nnwarp.evaluate.trajectory import crossing_frequency, dominant_frequency, fft_peak_frequency
from nnwarp.mesh.anchors import anchors_where
from nnwarp.mesh.generate import box_beam
from nnwarp.mesh.load import beam_like
from nnwarp.nn.nets import load_shipped_net


def test_relative_l2_basics():
    rng = np.random.default_rng(0)
    u = rng.normal(size=(10, 3))
    assert relative_l2(u, u) == 0.0
    assert relative_l2(np.zeros_like(u), u) == pytest.approx(1.0)
    assert relative_l2(2 * u, u) == pytest.approx(1.0)
    assert relative_l2(1.1 * u, u) == pytest.approx(0.1)
    assert relative_l2(np.zeros((2, 3)), np.zeros((2, 3))) == 0.0
    assert relative_l2(np.ones((2, 3)), np.zeros((2, 3))) == np.inf
    np.testing.assert_allclose(relative_l2_series([u, 2 * u], [u, u]), [0.0, 1.0])
    with pytest.raises(ParameterError):
        relative_l2(u, u[:5])
    s = summarize([0.1, 0.3, float("nan")])
    assert s["count"] == 2 and s["mean"] == pytest.approx(0.2) and s["max"] == 0.3


def test_static_nnwarp_beats_linear_in_distribution():
    mesh = box_beam(size=(6.0, 1.0, 1.0), resolution=(12, 2, 2))
    anchors = anchors_where(mesh, "x > 2.9")
    spec = FieldSpec("directional", (0.3, 0.9, 0.3), (3.0, 0.0, 0.0), 0.35)
    rows = static_errors(mesh, anchors, load_shipped_net("neo-hookean"), spec, (0.3, 0.7))
    assert len(rows) == 2
    for r in rows:
        assert r.fixed_point in ("plain", "relaxed")
        # relative L2 to full FEM's equilibrium, measured: linear 0.24 / 0.50, NNWarp
        # 0.065 / 0.11 (max |u| / r 0.96 / 1.9); the stated tolerance is 15 %
        assert r.err_nnwarp < 0.15, r
        assert r.err_nnwarp < 0.5 * r.err_linear, r
    assert rows[1].err_linear > 0.4 and rows[1].max_disp > 1.5  # far outside linear's range
    table = markdown_table(
        {
            "summary": [
                {
                    "name": "x",
                    "cases": 2,
                    "max_disp_range": [0.5, 1.0],
                    "linear_mean": 0.4,
                    "nnwarp_mean": 0.05,
                    "nnwarp_median": 0.05,
                    "nnwarp_max": 0.06,
                    "relaxed": 1,
                    "failed": 1,
                }
            ]
        }
    )
    assert "| x | 2 |" in table and "5.0%" in table and "| 1 / 1 |" in table


def test_dynamic_nnwarp_tracks_full_fem_within_a_stated_tolerance():
    """The NNWarp step against full FEM, frame by frame: the training beam under a
    downward load bending it by about its radius (max |u| / r 0.96), 60 implicit Euler
    steps of 0.02 s from rest, Neo-Hookean at the training modulus. Measured: NNWarp 5.4 %
    at worst (mean 3.5 %), with the warp-inertia fix 6.7 % (4.2 %), linear 28 % (18 %);
    asserted: every frame within 8 % and 10 %, means within 5 % and 6 %, and a third of
    linear's."""
    mesh = box_beam(size=(6.0, 1.0, 1.0), resolution=(12, 2, 2))
    anchors = anchors_where(mesh, "x > 2.9")
    spec = FieldSpec("directional", (0.0, -1.0, 0.0), (3.0, 0.0, 0.0), 0.35)
    r = dynamic_errors(mesh, anchors, load_shipped_net("neo-hookean"), spec, 20.0, 60, 0.02)
    assert not r.diverged
    assert 0.8 < np.nanmax(r.max_disp) < 1.2
    assert r.err_nnwarp.max() < 0.08 and r.err_nnwarp.mean() < 0.05
    assert r.err_fixed.max() < 0.10 and r.err_fixed.mean() < 0.06
    assert r.err_linear.max() > 0.2
    assert r.err_nnwarp.mean() < r.err_linear.mean() / 3.0
    assert r.err_fixed.mean() < r.err_linear.mean() / 3.0


def test_beam_like_is_anchored_at_plus_x_without_inverted_tets():
    for kind in ("bent", "L", "twisted"):
        mesh, anchors = beam_like(kind, (12, 2, 2))
        assert np.all(mesh.volumes > 0)
        assert np.allclose(mesh.X[anchors, 0], mesh.X[:, 0].max())


@pytest.mark.parametrize("dt", [1 / 30, 1 / 150])
def test_frequency_detector_recovers_a_damped_sinusoid(dt):
    t = np.arange(0.0, 6.0, dt)
    y = 2.0 + np.exp(-0.15 * t) * np.cos(2 * np.pi * 0.62 * t + 0.4)
    assert crossing_frequency(y, dt) == pytest.approx(0.62, rel=0.02)
    assert fft_peak_frequency(y, dt) == pytest.approx(0.62, rel=0.05)
    assert dominant_frequency(y, dt)["frequency"] == pytest.approx(0.62, rel=0.02)


def test_cli_evaluate_quick_writes_json(tmp_path, capsys):
    # measured: about 6 s on 2 shared cores (quick: 2 fields, 4 coarse shapes, 30 frames)
    from nnwarp.cli import main

    out = tmp_path / "json.json"
    args = ["evaluate", "--quick", "--quiet", "--out", str(tmp_path / "ev"), "--json", str(out)]
    code = main(args)
    stdout, stderr = capsys.readouterr()
    assert code == 0, stderr
    data = json.loads(out.read_text())
    for key in ("static", "summary", "dynamic", "renders", "beam"):
        assert key in data
    assert data["net"].startswith("the shipped")  # named, as in the partial result
    assert data["trajectory"] is None
    assert all(os.path.getsize(p) > 0 for p in data["renders"])
    assert "| beam fresh dir." in stdout
    # NNWarp (with the dynamics fix) against full FEM, measured: dynamic 0.9 % against
    # linear's 3.2 %; static on the beam 2.3 % and 4.2 %, on the four shapes 5-16 %,
    # against linear's 42-52 %
    dynamic = data["dynamic"]
    assert dynamic["diverged"] == {}
    assert dynamic["mean_err_fixed"] < 0.03
    assert dynamic["mean_err_fixed"] < 0.5 * dynamic["mean_err_linear"]
    rows = {row["name"]: row for row in data["summary"]}
    assert rows["beam fresh dir."]["nnwarp_mean"] < 0.08
    assert rows["beam tension dir."]["nnwarp_mean"] < 0.08
    assert rows["all shapes"]["nnwarp_mean"] < 0.12
    for name, row in rows.items():
        assert row["nnwarp_mean"] < 0.4 * row["linear_mean"], name
    assert "| dynamic, NNWarp + warp-inertia" in stdout


@pytest.mark.parametrize("failing", ["nnwarp", "full"])
def test_a_dynamic_run_that_blows_up_is_reported_not_raised(failing, monkeypatch):
    """NNWarp's state turns NaN (or full FEM's Newton fails) at frame 2 of 5: the run
    returns, names the method and the frame, keeps the errors before it and reports
    the rest as not finite; the table says so and the JSON has no NaN."""
    import dataclasses

    import nnwarp.evaluate.accuracy as accuracy
    from nnwarp.files import json_safe

    real = accuracy.build_exact

    def build_failing(kind, setup, net):  # noqa: ANN001, ANN202
        sim = real(kind, setup, net)
        if kind == failing:
            step, calls = sim.step, []

            def step_then_fail(state, forces):  # noqa: ANN001, ANN202
                new = step(state, forces)
                calls.append(1)
                if len(calls) == 3:  # frame 2
                    if kind == "full":
                        raise ConvergenceError("Newton did not converge")
                    new = dataclasses.replace(new, u=np.full_like(new.u, np.nan))
                return new

            sim.step = step_then_fail
        return sim

    monkeypatch.setattr(accuracy, "build_exact", build_failing)
    mesh = box_beam(size=(6.0, 1.0, 1.0), resolution=(6, 1, 1))
    anchors = anchors_where(mesh, "x > 2.9")
    spec = FieldSpec("directional", (0.0, -1.0, 0.0), (3.0, 0.0, 0.0), 0.3)
    net = load_shipped_net("neo-hookean")
    result = dynamic_errors(mesh, anchors, net, spec, 0.5, frames=5, case="tiny")

    assert list(result.diverged) == [failing]
    assert result.diverged[failing]["frame"] == 2
    reason = result.diverged[failing]["reason"]
    assert reason.startswith("ConvergenceError" if failing == "full" else "SimulationError")
    broken = ("nnwarp", "linear", "fixed") if failing == "full" else ("nnwarp",)
    for name, err in [
        ("nnwarp", result.err_nnwarp),
        ("linear", result.err_linear),
        ("fixed", result.err_fixed),
    ]:
        assert err.shape == (5,)
        assert np.all(np.isfinite(err[:2])), name
        assert np.all(np.isfinite(err[2:])) == (name not in broken), name
    assert not np.isfinite(result.mean_nnwarp)

    data = result.as_dict()
    assert data["diverged"][failing]["frame"] == 2
    text = json.dumps(json_safe(data), allow_nan=False)
    loaded = json.loads(text)
    assert loaded["err_nnwarp"][2:] == [None] * 3 and None not in loaded["err_nnwarp"][:2]
    table = markdown_table({"summary": [], "dynamic": data})
    assert table == markdown_table({"summary": [], "dynamic": loaded})  # from the JSON too
    if failing == "nnwarp":
        assert "| diverged at frame 2 |" in table
        assert "NNWarp failed at frame 2 (SimulationError: frame 2: displacement" in table
    else:
        assert "| dynamic (5 frames), full FEM failed at frame 2 |" in table
        assert "full FEM, the reference, failed at frame 2 (ConvergenceError" in table


def test_evaluate_warns_when_the_dataset_is_not_one_the_net_was_trained_on(tmp_path, monkeypatch):
    """A dataset whose checksum is not in the net's dataset_checksum (one or a pooled
    list) is warned about, naming both; a net without it is said to be uncheckable.
    Everything after the check is stubbed out."""
    import warnings
    from dataclasses import replace

    from nnwarp.cli import main
    from nnwarp.data.dataset import Dataset, GenerationConfig
    from nnwarp.data.poses import PoseConfig
    from nnwarp.data.runner import generate_dataset
    from nnwarp.errors import DatasetError
    from nnwarp.evaluate import accuracy
    from nnwarp.nn.netfile import save_net

    ds = tmp_path / "ds"
    config = GenerationConfig(poses=8, pose=PoseConfig(steps=2), fields_per_shard=1, seed=3)
    generate_dataset(config, ds, progress=False)
    checksum = "sha256:" + Dataset(ds).checksum
    other = "sha256:" + "0" * 64

    def stop(dataset):  # noqa: ANN001, ANN202 - the evaluation proper is not needed
        raise DatasetError("stub")

    monkeypatch.setattr(accuracy, "load_beam", stop)
    base = load_shipped_net("neo-hookean")

    def messages(trained: object) -> list[str]:
        meta = {k: v for k, v in base.metadata.items() if k != "dataset_checksum"}
        if trained is not None:
            meta["dataset_checksum"] = trained
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            with pytest.raises(DatasetError, match="stub"):
                accuracy.run_evaluation(replace(base, metadata=meta), ds, net_name="N")
        return [str(w.message) for w in caught]

    assert messages(checksum) == [] and messages([other, checksum]) == []
    for trained in (other, [other, other]):
        assert messages(trained) == [
            f"{ds} is not the dataset N was trained on (its checksum is not in the net's"
            " dataset_checksum): its test-split fields are not held-out fields of this net"
        ]
    assert messages(None) == [
        f"N has no dataset_checksum metadata: whether {ds} is the dataset it was trained on"
        " cannot be checked"
    ]
    net = save_net(tmp_path / "other.npz", replace(base, metadata={**base.metadata}))
    with pytest.warns(UserWarning, match=f"{ds} is not the dataset {net} was trained on"):
        argv = ["evaluate", "--net", str(net), "--dataset", str(ds), "--out", str(tmp_path / "e")]
        assert main([*argv, "--quiet"]) == 2


def test_a_failed_fixed_point_is_counted_as_failed_not_relaxed():
    """The summary counts the under-relaxed fixed points and the failed ones apart (a
    failed one was counted as "relaxed", and nothing said a fixed point had failed)."""
    from nnwarp.evaluate.accuracy import StaticRow, _summary_row

    def row(how: str, err: float) -> StaticRow:
        return StaticRow("g", "c", "directional", 0.3, 1.0, 0.5, 0.4, err, how, 3)

    summary = _summary_row("x", [row("plain", 0.01), row("relaxed", 0.02), row("failed", 0.9)])
    assert (summary["relaxed"], summary["failed"], summary["cases"]) == (1, 1, 3)
    assert "| 1 / 1 |" in markdown_table({"summary": [summary]})

"""Ctrl-C (KeyboardInterrupt) or SIGTERM (`Terminated`) in a long command keeps the units
it finished: the command prints them and writes them to ``--json`` (marked
"interrupted"), and exits 130 (143) with "finished work is kept"; a library error
midway (`NNWarpError`) keeps them too, marked with the error, and exits 2 with its line.

Each test lets the first unit of work run and stops the command at its second, by
making an inner function raise there.
"""

from __future__ import annotations

import json

import pytest

from nnwarp.cli import main
from nnwarp.errors import ConvergenceError, Terminated

STOPS = [(KeyboardInterrupt, 130), (Terminated, 143)]


def _second_call_stops(
    monkeypatch, module, name: str, stop: BaseException | type[BaseException], at: int = 2
) -> list:
    """Make ``module.name`` raise ``stop`` on its second call (its ``at``-th); returns the
    calls list."""
    real, calls = getattr(module, name), []

    def wrapped(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        calls.append(1)
        if len(calls) == at:
            raise stop
        return real(*args, **kwargs)

    monkeypatch.setattr(module, name, wrapped)
    return calls


def _stopped(capsys, code: int, expected: int) -> str:
    """The command's stdout, after checking its status and its last line."""
    out, err = capsys.readouterr()
    assert code == expected, err
    how = "terminated (SIGTERM)" if expected == 143 else "interrupted"
    assert err.splitlines()[-1] == f"nnwarp: {how}; finished work is kept"
    return out


@pytest.mark.parametrize(("stop", "code"), STOPS)
def test_compare_keeps_the_methods_it_finished(tmp_path, monkeypatch, capsys, stop, code):
    import nnwarp.evaluate.compare as compare

    _second_call_stops(monkeypatch, compare, "simulate", stop)  # full FEM runs, linear stops
    js = tmp_path / "cmp.json"
    args = ["compare", "tapered", "--resolution", "6,2,2", "--methods", "linear,modal"]
    args += ["--frames", "2", "--quiet", "--json", str(js)]
    out = _stopped(capsys, main(args), code)
    kept = json.loads(js.read_text())
    assert kept["interrupted"] is True and list(kept["methods"]) == ["full"]
    assert (
        kept["methods"]["full"]["mean_error"] == 0.0 and len(kept["methods"]["full"]["errors"]) == 2
    )
    assert kept["mesh"]["name"] == "tapered" and "summary" in kept
    assert "| full FEM |" in out and "| linear" not in out  # the table of what was done


@pytest.mark.parametrize(
    ("stop", "code", "at"),
    [(KeyboardInterrupt, 130, 3), (Terminated, 143, 3), (Terminated, 143, 2)],
)
def test_compare_writes_its_report_of_the_methods_it_finished(
    tmp_path, monkeypatch, capsys, stop, code, at
):
    """--out DIR: compare.md of the methods done, marked interrupted, and errors.png once
    a method besides full FEM is done; no frames.png (no final displacements are kept)."""
    import nnwarp.evaluate.compare as compare

    _second_call_stops(monkeypatch, compare, "simulate", stop, at)  # full, [linear,] stop
    out = tmp_path / "cmp"
    args = ["compare", "tapered", "--resolution", "6,2,2", "--methods", "linear,modal"]
    said = _stopped(capsys, main([*args, "--frames", "2", "--quiet", "--out", str(out)]), code)
    report = (out / "compare.md").read_text()
    assert report.startswith("**Interrupted**: only the methods in the table finished.")
    assert "| full FEM |" in report and "| modal" not in report.lower()
    assert ("| linear" in report.lower()) == (at == 3)
    assert (out / "errors.png").is_file() == (at == 3) and not (out / "frames.png").exists()
    assert f"wrote {out / 'compare.md'}" in said


def test_a_static_compare_keeps_the_methods_it_finished(tmp_path, monkeypatch, capsys):
    import nnwarp.evaluate.compare as compare

    _second_call_stops(monkeypatch, compare, "_static_row", KeyboardInterrupt)
    js = tmp_path / "cmp.json"
    args = ["compare", "beam", "--static", "--methods", "linear", "--resolution", "6,1,1"]
    args += ["--timing-frames", "1", "--quiet", "--json", str(js)]
    _stopped(capsys, main(args), 130)
    kept = json.loads(js.read_text())
    assert list(kept["methods"]) == ["full"] and kept["methods"]["full"]["converged"]


def test_bench_keeps_the_models_it_timed(tmp_path, monkeypatch, capsys):
    import nnwarp.evaluate.bench as bench

    _second_call_stops(monkeypatch, bench, "bench_model", KeyboardInterrupt)
    js = tmp_path / "bench.json"
    code = main(["bench", "--models", "beam,dragon", "--frames", "2", "--quiet", "--json", str(js)])
    out = _stopped(capsys, code, 130)
    kept = json.loads(js.read_text())
    assert kept["interrupted"] is True and [r["model"] for r in kept["rows"]] == ["beam"]
    assert kept["rows"][0]["fps"] > 0 and "| beam | 2629" in out


@pytest.mark.parametrize(("stop", "code"), STOPS)
def test_extrapolation_keeps_the_loads_it_finished(tmp_path, monkeypatch, capsys, stop, code):
    import nnwarp.evaluate.extrapolation as extrapolation

    real, calls = extrapolation._Study.evaluate, []

    def evaluate(self, f, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003, ANN202
        calls.append(1)
        if len(calls) == 2:
            raise stop
        return real(self, 0.05 * f, *args, **kwargs)  # a small load: a quick ground truth

    monkeypatch.setattr(extrapolation._Study, "evaluate", evaluate)
    js = tmp_path / "ext.json"
    code_ = main(["extrapolation", "--quick", "--json", str(js), "--out", str(tmp_path / "x")])
    _stopped(capsys, code_, code)
    kept = json.loads(js.read_text())
    assert kept["interrupted"] is True and kept["direction"]["rows"] == []
    (row,) = kept["magnitude"]["rows"]
    assert row["fraction"] > 0 and row["err_linear"] > 0


def test_isomorphism_keeps_the_shapes_it_finished(tmp_path, monkeypatch, capsys):
    import nnwarp.evaluate.isomorphism as isomorphism

    _second_call_stops(monkeypatch, isomorphism, "evaluate_shape", KeyboardInterrupt)
    js = tmp_path / "iso.json"
    args = ["isomorphism", "--quick", "--quiet", "--shapes", "T:6x2x2,Y:6x2x2"]
    out = _stopped(capsys, main([*args, "--frames", "2", "--json", str(js)]), 130)
    kept = json.loads(js.read_text())
    assert kept["interrupted"] is True and [s["kind"] for s in kept["shapes"]] == ["T"]
    assert "| T " in out and "| Y " not in out


def test_evaluate_keeps_the_static_cases_it_finished(tmp_path, monkeypatch, capsys):
    import nnwarp.evaluate.accuracy as accuracy

    _second_call_stops(monkeypatch, accuracy, "static_errors", KeyboardInterrupt)
    js = tmp_path / "ev.json"
    out = _stopped(capsys, main(["evaluate", "--quick", "--quiet", "--json", str(js)]), 130)
    kept = json.loads(js.read_text())
    assert kept["interrupted"] is True and "dynamic" not in kept
    assert kept["static"] and {r["case"] for r in kept["static"]} == {kept["static"][0]["case"]}
    (group,) = kept["summary"]
    assert group["cases"] == len(kept["static"]) and f"| {group['name']} |" in out


def test_demo_writes_the_summary_of_the_models_done(tmp_path, monkeypatch, capsys):
    import nnwarp.demo as demo

    (beam,) = demo.demo_scenes(quick=True)
    monkeypatch.setattr(demo, "demo_scenes", lambda quick: [beam, beam])
    row = {
        "model": "beam", "tets": beam.mesh.n_tets, "frames": 4, "reference_frames": 4,
        "error_linear": 0.4, "error_linear_last": 0.5, "error_nnwarp": 0.02,
        "error_nnwarp_last": 0.03, "static_error_linear": 0.4, "static_error_nnwarp": 0.01,
        "nnwarp_ms": 2.0, "full_ms": 100.0, "pictures": [],
    }  # fmt: skip
    calls = []

    def run_scene(scene, out, net):  # noqa: ANN001, ANN202 - the first model's figures
        calls.append(scene)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return row

    monkeypatch.setattr(demo, "run_scene", run_scene)
    out = tmp_path / "demo"
    _stopped(capsys, main(["demo", "--quick", "--out", str(out)]), 130)
    summary = (out / "summary.md").read_text()
    assert "interrupted after 1 of 2 models" in summary
    assert summary.count("| beam |") == 1 and "40.0% / 50.0%" in summary


# A library error midway (an `NNWarpError`, e.g. Newton failing in a later method) keeps
# the finished units like an interrupt, marked with the error, and exits 2 with one line.

NEWTON = ConvergenceError("Newton did not converge in 25 iterations", [1.0, 0.5])


def _failed(capsys, code: int) -> str:
    """The command's stdout, after checking its status and its one error line."""
    out, err = capsys.readouterr()
    assert code == 2, err
    assert err.splitlines()[-1] == f"nnwarp: error: {NEWTON}"
    return out


def test_compare_keeps_the_methods_it_finished_before_an_error(tmp_path, monkeypatch, capsys):
    """full FEM and linear finish, co-rotational FEM fails: --json, the table and --out's
    compare.md and errors.png hold the two, marked with the error."""
    import nnwarp.evaluate.compare as compare

    _second_call_stops(monkeypatch, compare, "simulate", NEWTON, at=3)
    js, out = tmp_path / "cmp.json", tmp_path / "cmp"
    args = ["compare", "tapered", "--resolution", "6,2,2", "--methods", "linear,corotational"]
    args += ["--frames", "2", "--quiet", "--json", str(js), "--out", str(out)]
    said = _failed(capsys, main(args))
    kept = json.loads(js.read_text())
    assert kept["error"] == f"ConvergenceError: {NEWTON}" and "interrupted" not in kept
    assert list(kept["methods"]) == ["linear", "full"]
    assert said.startswith(f"**Stopped by an error** (ConvergenceError: {NEWTON})")
    assert "| linear" in said.lower() and "| co-rotational" not in said.lower()
    report = (out / "compare.md").read_text()
    assert report.startswith("**Stopped by an error**") and "| full FEM |" in report
    assert (out / "errors.png").is_file() and not (out / "frames.png").exists()


def test_bench_keeps_the_models_it_timed_before_an_error(tmp_path, monkeypatch, capsys):
    import nnwarp.evaluate.bench as bench

    _second_call_stops(monkeypatch, bench, "bench_model", NEWTON)
    js = tmp_path / "bench.json"
    code = main(["bench", "--models", "beam,dragon", "--frames", "2", "--quiet", "--json", str(js)])
    out = _failed(capsys, code)
    kept = json.loads(js.read_text())
    assert kept["error"] == f"ConvergenceError: {NEWTON}"
    assert [r["model"] for r in kept["rows"]] == ["beam"] and "| beam | 2629" in out


def test_evaluate_keeps_the_static_cases_it_finished_before_an_error(tmp_path, monkeypatch, capsys):
    import nnwarp.evaluate.accuracy as accuracy

    _second_call_stops(monkeypatch, accuracy, "static_errors", NEWTON)
    js = tmp_path / "ev.json"
    out = _failed(capsys, main(["evaluate", "--quick", "--quiet", "--json", str(js)]))
    kept = json.loads(js.read_text())
    assert kept["error"] == f"ConvergenceError: {NEWTON}" and "dynamic" not in kept
    (group,) = kept["summary"]
    assert group["cases"] == len(kept["static"]) > 0 and f"| {group['name']} |" in out


def test_an_error_before_the_first_unit_leaves_an_earlier_json_file(tmp_path, monkeypatch, capsys):
    import nnwarp.evaluate.compare as compare

    _second_call_stops(monkeypatch, compare, "simulate", NEWTON, at=1)  # full FEM fails
    js = tmp_path / "cmp.json"
    js.write_text('{"earlier": true}')
    args = ["compare", "tapered", "--resolution", "6,2,2", "--methods", "linear"]
    assert _failed(capsys, main([*args, "--frames", "2", "--quiet", "--json", str(js)])) == ""
    assert json.loads(js.read_text()) == {"earlier": True}

"""Every script in benchmarks/ as a user runs it: --help, a bad value, Ctrl-C during its
imports, and extrapolation.py stopped after its first load (subprocesses of this
interpreter; each script starts in about 1.5 s, numpy, scipy and numba included)."""

from __future__ import annotations

import ast
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from nnwarp.errors import ConvergenceError, NNWarpError

ROOT = Path(__file__).resolve().parents[1]
BENCHMARKS = ROOT / "benchmarks"
HELPERS = {"common.py", "interrupt_guard.py"}
SCRIPTS = sorted(p.name for p in BENCHMARKS.glob("*.py") if p.name not in HELPERS)
# one line of --help and usage (argparse wraps at the terminal's width), no colours
ENV = {**os.environ, "COLUMNS": "1000", "NO_COLOR": "1"}


def script(name: str, *args: str, **kwargs: object) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(BENCHMARKS / name), *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=ENV,
        timeout=120,
        **kwargs,
    )


def docstring(name: str) -> str:
    return ast.get_docstring(ast.parse((BENCHMARKS / name).read_text())) or ""


def words(text: str) -> str:
    return " ".join(text.split())


def default_sigint() -> None:
    """In the child before exec: Ctrl-C as a terminal delivers it (a test run in the
    background of a non-interactive shell would pass SIGINT on ignored)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_the_scripts_are_found():
    assert len(SCRIPTS) >= 19 and "generalization.py" in SCRIPTS


@pytest.mark.parametrize("name", SCRIPTS)
def test_each_script_imports_the_interrupt_guard_first(name):
    """`interrupt_guard` is the first import after ``from __future__``, before anything
    that takes time to load."""
    first = next(
        node
        for node in ast.parse((BENCHMARKS / name).read_text()).body
        if isinstance(node, ast.Import | ast.ImportFrom)
        and getattr(node, "module", None) != "__future__"
    )
    assert isinstance(first, ast.Import) and first.names[0].name == "interrupt_guard"


@pytest.mark.parametrize("name", SCRIPTS)
def test_help_is_the_docstring(name):
    """--help exits 0 and its description starts with the docstring's first line."""
    done = script(name, "--help")
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("usage: ")
    assert words(docstring(name).splitlines()[0]) in words(done.stdout)


@pytest.mark.parametrize("name", SCRIPTS)
def test_a_json_path_that_cannot_be_written_is_one_error_line(name, tmp_path):
    """--json under a file is refused before any work: one error line naming it, exit 2,
    nothing on stdout."""
    (tmp_path / "a_file").write_text("")
    bad = tmp_path / "a_file" / "out.json"
    done = script(name, "--json", str(bad))
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr and done.stdout == ""
    [line] = done.stderr.strip().splitlines()
    assert line.startswith(f"{name}: error: --json {bad}")


@pytest.mark.parametrize(
    ("name", "args", "says"),
    [
        ("linear.py", ["--models", "beam,nosuch"], "unknown model 'nosuch'"),
        ("contact.py", ["--resolution", "4,4"], "expected 3 comma-separated values"),
        # the cylinder has no fully anchored node: NNWarp refuses it, so lame offers it not
        ("lame.py", ["--methods", "linear,nnwarp"], "unknown method 'nnwarp'"),
        ("lame.py", ["--methods", "auto"], "unknown method 'auto'"),
    ],
)
def test_a_bad_option_value_is_one_usage_error(name, args, says):
    """Refused by argparse before anything runs: the usage line, one error line, exit 2."""
    done = script(name, *args)
    assert done.returncode == 2 and "Traceback" not in done.stderr
    usage, error = done.stderr.strip().splitlines()
    assert usage.startswith("usage: ") and error.startswith(f"{name}: error: argument")
    assert says in error


def test_ctrl_c_during_the_imports_is_one_line():
    """SIGINT as soon as `interrupt_guard` is imported (``-X importtime`` says when),
    while numpy, scipy and nnwarp load: one line, exit 130, and the script's own
    imports never finished (so its `common.run` was not the one to catch it)."""
    proc = subprocess.Popen(
        [sys.executable, "-X", "importtime", str(BENCHMARKS / "linear.py"), "--models", "beam"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        env=ENV,
        preexec_fn=default_sigint,
    )
    seen = []
    for line in proc.stderr:
        seen.append(line)
        if line.split("|")[-1].strip() == "interrupt_guard":
            proc.send_signal(signal.SIGINT)
            break
    out, err = proc.communicate(timeout=60)
    lines = [s for s in (*seen, *err.splitlines(True)) if not s.startswith("import time:")]
    imported = [s.split("|")[-1].strip() for s in seen + err.splitlines()]
    assert proc.returncode == 130, "".join(lines)
    assert [s.strip() for s in lines] == ["linear.py: interrupted"] and out == ""
    assert "interrupt_guard" in imported and "common" not in imported


def test_an_interrupted_extrapolation_keeps_the_loads_done(tmp_path):
    """SIGTERM once the first load's row is printed: exit 130 and --json holds that row
    (and any after it), marked interrupted."""
    path = tmp_path / "extrapolation.json"
    proc = subprocess.Popen(
        [
            sys.executable,
            str(BENCHMARKS / "extrapolation.py"),
            "--quick",
            "--json",
            str(path),
            "--out",
            str(tmp_path / "plots"),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        env=ENV,
    )
    said = []
    for line in proc.stderr:
        said.append(line)
        if line.startswith("  magnitude "):  # the first load is done
            proc.send_signal(signal.SIGTERM)
            break
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, "".join(said) + err
    assert err.strip().splitlines()[-1] == (
        f"extrapolation.py: interrupted; the figures so far are in {path}"
    )
    kept = json.loads(path.read_text())
    assert kept["interrupted"] is True and kept["benchmark"] == "extrapolation"
    rows = kept["magnitude"]["rows"]
    assert rows and rows[0]["fraction"] == 0.3  # QUICK_FRACTIONS[0]
    assert 0 < rows[0]["err_linear"] < 1 and "err_fallback" in rows[0]
    assert kept["direction"] == {"rows": []} and not (tmp_path / "plots").exists()


@pytest.fixture
def benchmarks(monkeypatch):
    """benchmarks/ importable (as the scripts see it), its modules forgotten after."""
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    yield
    for name in [*(Path(n).stem for n in SCRIPTS), "common", "interrupt_guard"]:
        sys.modules.pop(name, None)


def test_figures_are_written_as_they_stand(benchmarks, tmp_path):
    """`common.Figures`: "benchmark" and "machine" first, then the keys in their order,
    callables called at each write; the partial write of `run` marks "interrupted"."""
    import common

    path = tmp_path / "f.json"
    report = common.Figures("x", str(path), rows=[], total=None, count=lambda: len(report.rows))
    report.rows.append({"a": 1.0})
    report["total"] = float("nan")  # strict JSON: null

    def main() -> None:
        report.rows.append({"a": 2.0})
        raise KeyboardInterrupt

    with pytest.raises(SystemExit) as stop:
        common.run(main)
    assert stop.value.code == 130
    kept = json.loads(path.read_text())
    assert list(kept) == ["benchmark", "machine", "rows", "total", "count", "interrupted"]
    assert kept["rows"] == [{"a": 1.0}, {"a": 2.0}] and kept["count"] == 2
    assert kept["total"] is None and kept["machine"]["cpus"] >= 1
    report.write(count=5)
    assert json.loads(path.read_text())["count"] == 5
    assert "interrupted" not in json.loads(path.read_text())
    with pytest.raises(NNWarpError, match="--json"):
        common.Figures("x", str(tmp_path))  # a folder: refused before the work


def test_a_library_error_midway_keeps_the_rows_done(benchmarks, tmp_path, capsys):
    """An `NNWarpError` (a solver failing) after a row: `run` writes that row with the
    error to --json, then one error line saying where, exit 2."""
    import common

    path = tmp_path / "f.json"
    report = common.Figures("x", str(path), magnitude={"rows": []}, direction={"rows": []})

    def main() -> None:
        report["magnitude"]["rows"].append({"a": 1.0})
        raise ConvergenceError("Newton: no convergence in 20 iterations", [1.0, 0.5])

    with pytest.raises(SystemExit) as stop:
        common.run(main)
    assert stop.value.code == 2
    kept = json.loads(path.read_text())
    assert kept["magnitude"]["rows"] == [{"a": 1.0}] and kept["direction"] == {"rows": []}
    assert kept["error"].startswith("ConvergenceError: Newton: no convergence in 20 iterations")
    assert "interrupted" not in kept
    [line] = capsys.readouterr().err.strip().splitlines()
    assert line.startswith(f"{Path(sys.argv[0]).name}: error: Newton: no convergence")
    assert line.endswith(f"; the figures so far are in {path}")


@pytest.mark.parametrize(("stop", "code"), [(KeyboardInterrupt, 130), (NNWarpError, 2)])
@pytest.mark.parametrize("done", [None, lambda: False])
def test_no_row_done_leaves_an_earlier_json_file_as_it_was(
    benchmarks, tmp_path, capsys, stop, code, done
):
    """Ctrl-C (or an error) before any row is done: the --json file of an earlier run is
    not replaced by an empty one, and the line says so; no file is made where none was.
    A row is done once a list or dict passed empty holds something (``results`` holds
    only an empty dict of rows here), or where the script's own ``done`` says so."""
    import common

    path = tmp_path / "f.json"
    path.write_text('{"rows": [1.0]}')
    report = common.Figures(
        "x", str(path), done=done, settings={"quick": True}, seconds=lambda: 1.0, results={}
    )

    def main() -> None:
        report["results"]["beam"] = {}  # its rows are to come
        raise stop("stopped")

    for existed in (True, False):
        with pytest.raises(SystemExit) as stopped:
            common.run(main)
        assert stopped.value.code == code
        line = capsys.readouterr().err.strip().splitlines()[-1]
        if existed:
            assert path.read_text() == '{"rows": [1.0]}'
            assert line.endswith(f"; no row was done: {path} is left as it was")
            path.unlink()
        else:
            assert not path.exists() and line.endswith(f"; no row was done: {path} is not written")


def test_runtime_names_the_torch_step_as_its_warp(benchmarks):
    """--device runs the warp in torch: the "warp kernel" column says so (it said
    "numpy": a torch simulator has no fused per-node kernel)."""
    import runtime

    assert runtime._warp_kernel(object(), "cpu") == "torch (cpu)"
    assert runtime._warp_kernel(object(), "cuda") == "torch (cuda)"
    assert runtime._warp_kernel(object()) == "numpy"


def test_nonlinear_leaves_uncounted_projections_out(tmp_path):
    """The numpy path does not count the elements it projects (-1 in the JSON): the
    phase table says "-", not an element count of -1."""
    path = tmp_path / "nonlinear.json"
    args = ["--models", "beam", "--kernels", "numpy", "--frames", "1", "--rounds", "1"]
    done = script("nonlinear.py", *args, "--no-static", "--json", str(path))
    assert done.returncode == 0, done.stderr
    phases = done.stdout.split("Phases alone")[1]
    [row] = [line for line in phases.splitlines() if line.startswith("| beam | numpy | ")]
    assert "(-)" in row and "(-1)" not in row
    kept = json.loads(path.read_text())
    assert kept["phases"][0]["projected_elements"] == -1 and kept["rows"][0]["frames"] == 1


def test_meshing_stopped_before_a_surface_leaves_an_earlier_json(benchmarks, monkeypatch, tmp_path):
    """A skipped surface is no row: a run stopped before its first mesh keeps the file
    (it was written over with no rows, the skipped list counting as done)."""
    import common
    import meshing
    from nnwarp.errors import MeshError

    path = tmp_path / "meshing.json"
    path.write_text('{"earlier": true}')
    surface = (tmp_path / "s.obj", "a surface")
    monkeypatch.setattr(
        meshing, "make_surfaces", lambda out: ([("s", *surface)], ["armadillo: absent"])
    )

    def unreadable(path):
        raise MeshError(f"{path}: unreadable")

    monkeypatch.setattr(meshing, "read_surface", unreadable)
    monkeypatch.setattr(sys, "argv", ["meshing.py", "--json", str(path), "--out", str(tmp_path)])
    with pytest.raises(SystemExit) as stop:
        common.run(meshing.main)
    assert stop.value.code == 2
    assert json.loads(path.read_text()) == {"earlier": True}


def test_meshing_makes_an_unreadable_summary_a_failed_row(benchmarks, monkeypatch, tmp_path):
    """The mesher's summary line not as meshing.py reads it (the command's wording
    changed): that surface's row fails and says why; it was an AssertionError that
    ended the run."""
    import meshing

    def mesher(cmd, **kwargs):  # noqa: ANN001, ANN003, ANN202
        return subprocess.CompletedProcess(cmd, 0, "wrote out.vtu\n", "")

    monkeypatch.setattr(meshing.subprocess, "run", mesher)
    row = meshing.mesh_one(tmp_path / "s.obj", tmp_path / "out.vtu", 100)
    assert row["ok"] is False and "no summary line in its output: 'wrote out.vtu'" in row["error"]


@pytest.mark.parametrize(("stop", "code"), [(KeyboardInterrupt, 130), (NNWarpError, 2)])
@pytest.mark.parametrize("json_file", [True, False])
def test_a_run_stopped_after_a_row_prints_its_tables(
    benchmarks, tmp_path, capsys, stop, code, json_file
):
    """A script that prints its tables at the end gives them as ``show``: Ctrl-C or an
    error after a row prints the rows done (with or without --json), and before any
    row prints none."""
    import common

    path = str(tmp_path / "f.json") if json_file else None
    shown: list[list] = []
    report = common.Figures("x", path, rows=[], show=lambda: shown.append(list(report.rows)))

    def main() -> None:
        if len(shown) or report.rows:  # the second run: a row done
            report.rows.append({"a": 1.0})
        raise stop("stopped")

    with pytest.raises(SystemExit) as stopped:
        common.run(main)
    assert stopped.value.code == code and shown == []
    report.rows.append({"a": 0.0})
    with pytest.raises(SystemExit) as stopped:
        common.run(main)
    assert stopped.value.code == code and shown == [[{"a": 0.0}, {"a": 1.0}]]
    assert "stopped early" in capsys.readouterr().out


def test_reduced_prints_a_model_stopped_before_its_last_r(benchmarks, capsys):
    """reduced.py's table of a model stopped midway (full-space done, no r yet: no
    smallest r at the target) prints its full-space row, not a KeyError."""
    import reduced

    nnwarp = {"frame_ms": 6.0, "frame_ms_min": 5.5, "fps": 166.0, "solver": "compiled"}
    nnwarp["parts_ms"] = {"solve": 2.7, "warp": 2.3}
    reduced.print_table(
        [{"model": "dragon", "tets": 51850, "dofs": 40926, "nnwarp": nnwarp, "rows": []}]
    )
    out = capsys.readouterr().out
    assert "| dragon | full (40926 DOFs) | - | 6.00 (5.50) | solve 2.70 |" in out


def test_large_a_failed_method_keeps_and_prints_the_rows_done(
    benchmarks, monkeypatch, tmp_path, capsys
):
    """large.py: a method's process failing after full-space finished is one error line
    (exit 2) after the table of full-space's row, and --json keeps that row; it was a
    SystemExit that printed and wrote nothing of it."""
    import common
    import large

    class Process:
        def __init__(self, cmd: list[str]) -> None:
            method, out = cmd[cmd.index("--worker") + 1], Path(cmd[cmd.index("--out") + 1])
            self.rc = 1
            if method == "full-space":
                self.rc = 0
                ms = {k: 1.0 for k in ("frame", "frame_min", "solve", "warp", "rest")}
                row = {"method": method, "model": "dragon", "levels": 0, "coarse_tets": 8}
                row |= {"tets": 8, "coarse_nodes": 9, "nodes": 9, "anchors": 3, "full_dofs": 18}
                row |= {"refine_s": 0.0, "frames": 2, "ms": ms, "dofs": 18, "setup_s": 1.0}
                row |= {"factor_s": [0.1], "fps": 1e3, "fps_ratio_to_paper_bonsai": 200.0}
                row |= {"solver": "compiled", "peak_rss_mb": 100.0, "rss_after_setup_mb": 90.0}
                row |= {"load_avg_1min": [0.5, 0.6]}
                (out / f"{method}.json").write_text(json.dumps(row))

        def wait(self, timeout: float | None = None) -> int:
            return self.rc

    monkeypatch.setattr(large.subprocess, "Popen", Process)
    path = tmp_path / "large.json"
    argv = ["large.py", "--methods", "full-space,reduced", "--json", str(path)]
    monkeypatch.setattr(sys, "argv", argv)
    with pytest.raises(SystemExit) as stopped:
        common.run(large.main)
    assert stopped.value.code == 2
    out, err = capsys.readouterr()
    assert "| full-space | 18 | 1.0 |" in out
    assert err.strip().splitlines()[-1] == (
        f"large.py: error: the reduced run failed (exit status 1); the figures so far are in {path}"
    )
    kept = json.loads(path.read_text())
    assert [r["method"] for r in kept["rows"]] == ["full-space"] and "error" in kept

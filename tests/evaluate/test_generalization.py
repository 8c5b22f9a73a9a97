"""The generalization suite's quick mode: it runs, its figures are the physics'."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import MESHES  # noqa: E402
from nnwarp.errors import ParameterError
from nnwarp.evaluate.generalization import (
    load_field,
    markdown,
    models,
    run_case,
    run_suite,
    summarize,
    young_for_level,
)
from nnwarp.sim.linear import LinearSimulator


@pytest.fixture(scope="module")
def quick():
    return run_suite(MESHES, quick=True, loads=("gravity", "+z"), levels=(0.1,))


def test_young_for_level_sets_linears_displacement():
    model = models(MESHES, quick=True)[0]
    f = load_field("gravity", model.mesh).nodal_forces(model.mesh.X, model.mesh.node_volumes)
    E = young_for_level(model.mesh, model.anchors, f, 0.1)
    u = LinearSimulator(model.mesh, model.anchors, E, 0.3).static_solve(f)
    diagonal = np.linalg.norm(np.ptp(model.mesh.X, axis=0))
    assert np.linalg.norm(u, axis=1).max() == pytest.approx(0.1 * diagonal, rel=1e-9)


def test_quick_suite_rows_and_summary(quick):
    cases = quick["cases"]
    assert len(cases) == 3 * 2  # T, twisted, table x two loads x one level
    for c in cases:
        assert c["full"]["ok"], c["full"]["reason"]
        m = c["methods"]
        assert set(m) == {"linear", "rotated", "nnwarp", "family", "chosen", "refined"}
        # the chosen row is the smaller error estimate of the two nets' poses
        pick = m["chosen"]["pick"]
        assert m[pick]["estimate"] == min(m["nnwarp"]["estimate"], m["family"]["estimate"])
        assert m["chosen"]["pick_by_potential"] in ("nnwarp", "family")
        # bending under gravity and +z: no buckling, the critical load factor far above 1
        assert not c["full"]["buckles"] and c["full"]["load_factor"] > 1.0
        assert m["chosen"]["error"] == m[pick]["error"]
        # refinement from the lowest-energy start: its residual is never above NNWarp's
        assert m["refined"]["residual"] <= m["nnwarp"]["residual"] * (1 + 1e-9)
        assert all(0.0 <= v <= 1.0 for v in c["coverage"].values())
    # the beam shapes under gravity: NNWarp below linear, refinement to ~ full FEM
    for c in cases[:1]:
        assert c["methods"]["nnwarp"]["error"] < c["methods"]["linear"]["error"]
        assert c["methods"]["refined"]["error"] < 0.01
    s = quick["summary"]
    assert s["cases"] == 6 and s["full_failed"] == 0 and s["buckled"] == 0
    assert s["levels_stable"] == s["levels"]
    assert s["goals"]["all"]["nnwarp"]["cases"] == 6
    assert -1.0 <= s["spearman_residual_error"] <= 1.0
    assert "| 10% | nnwarp | 6 |" in markdown(quick)
    assert len(quick["worst"]) == 5


def test_unknown_loads_and_methods_are_refused():
    with pytest.raises(ParameterError, match="load"):
        run_suite(MESHES, quick=True, loads=("sideways",))
    with pytest.raises(ParameterError, match="method"):
        run_suite(MESHES, quick=True, methods=("magic",))


def test_a_case_where_full_fem_fails_is_reported(monkeypatch):
    from nnwarp.errors import ConvergenceError
    from nnwarp.evaluate import generalization

    def fail(*args, **kwargs):
        raise ConvergenceError("Newton stalled", [])

    monkeypatch.setattr(generalization, "solve_static", fail)
    row = run_case(models(MESHES, quick=True)[0], "gravity", 0.1, methods=("linear",))
    assert not row["full"]["ok"] and "Newton stalled" in row["full"]["reason"]
    assert row["methods"]["linear"]["error"] is None


def test_substructured_row_on_a_shape_with_domains() -> None:
    """The opt-in "substructured" row: NNWarp on the T's own three parts, settled; models
    without domains (the table) have no such row."""
    from nnwarp.evaluate.generalization import models, run_case

    tee, _, table = models(MESHES, quick=True)
    assert tee.domains is not None and table.domains is None
    row = run_case(tee, "gravity", 0.10, ("linear", "nnwarp", "substructured", "chosen"))
    sub = row["methods"]["substructured"]
    # the chosen row picks the smallest error estimate among the warped poses
    m = row["methods"]
    pick = m["chosen"]["pick"]
    assert m[pick]["estimate"] == min(m["nnwarp"]["estimate"], sub["estimate"])
    assert sub["converged"] and sub["domains"] == 3
    # measured 3.6 % against linear's 6.1 % (T 8x2x2, gravity, 10 % level)
    assert sub["error"] < 0.8 * row["methods"]["linear"]["error"] and sub["error"] < 0.05
    assert (
        "substructured"
        not in run_case(table, "gravity", 0.10, ("linear", "substructured"))["methods"]
    )


def test_buckling_is_reported_with_its_reason_and_left_out_of_the_stable_goals():
    """Axial compression of the T's stem (+x pushes toward its anchored face) buckles it
    at the 10 % level; tension (-x) does not. The case stays in the suite, with the
    reason, and the stable statistics leave it out."""
    tee = models(MESHES, quick=True)[0]
    pushed = run_case(tee, "+x", 0.1, methods=("linear", "nnwarp"))
    pulled = run_case(tee, "-x", 0.1, methods=("linear", "nnwarp"))
    assert pushed["full"]["ok"] and pushed["full"]["buckles"]
    assert pushed["full"]["load_factor"] < 0.5 and "buckles" in pushed["full"]["reason"]
    assert not pulled["full"]["buckles"] and pulled["full"]["reason"] == ""
    # full FEM left the linear branch: linear is far off where it buckles, close where not
    assert pushed["methods"]["linear"]["error"] > 0.5 > 5 * pulled["methods"]["linear"]["error"]
    for row in (pushed, pulled):
        row.pop("poses")
    s = summarize([pushed, pulled])
    assert s["buckled"] == 1 and s["buckled_cases"][0].startswith("T +x 10%")
    assert s["goals"]["all"]["cases"] == 2 and s["goals"]["stable"]["cases"] == 1
    assert s["goals"]["stable"]["nnwarp"]["worst_case"] == "T -x 10%"
    text = markdown({"cases": [pushed, pulled], "summary": s})
    assert "buckles (critical load factor" in text and "does not buckle" in text


def test_an_interrupted_suite_writes_the_cases_done(tmp_path, monkeypatch, capsys):
    """benchmarks/generalization.py on Ctrl-C: exit 130, its --json holds the finished
    cases (without poses) and their summary, marked interrupted."""
    import json
    import runpy
    import sys
    from pathlib import Path

    import nnwarp.evaluate.generalization as suite

    plain, calls = suite.run_case, []

    def run_case(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt  # Ctrl-C in the second case
        return plain(*args, **kwargs)

    monkeypatch.setattr(suite, "run_case", run_case)
    root = Path(__file__).resolve().parents[2]
    monkeypatch.syspath_prepend(str(root / "benchmarks"))
    out = tmp_path / "suite.json"
    argv = ["generalization.py", "--quick", "--models", "twisted", "--loads", "gravity,+x"]
    monkeypatch.setattr(sys, "argv", [*argv, "--levels", "0.1", "--json", str(out)])
    with pytest.raises(SystemExit) as stop:
        runpy.run_path(str(root / "benchmarks" / "generalization.py"), run_name="__main__")
    assert stop.value.code == 130
    assert "interrupted; the figures so far are in" in capsys.readouterr().err
    kept = json.loads(out.read_text())
    assert kept["interrupted"] is True and kept["benchmark"] == "generalization"
    assert [(c["model"], c["load"]) for c in kept["cases"]] == [("twisted", "gravity")]
    assert "poses" not in kept["cases"][0] and kept["summary"]["cases"] == 1
    sys.modules.pop("common", None)


def test_a_resumed_suite_runs_only_the_missing_cases(quick, tmp_path, monkeypatch):
    """Rows read back from the suite's JSON (nulls for non-finite numbers) summarize as
    the run's own, and `run_suite(done=...)` keeps them in order and runs only the rest."""
    import copy
    import json

    import nnwarp.evaluate.generalization as suite
    from nnwarp.files import write_json

    path = tmp_path / "suite.json"
    write_json(path, suite.to_json(quick))
    back = suite.resumed_rows(json.loads(path.read_text())["cases"])
    assert json.dumps(summarize(back), sort_keys=True, default=str) == json.dumps(
        summarize(copy.deepcopy(quick["cases"])), sort_keys=True, default=str
    )
    # A residual that was inf comes back from null as NaN, not None.
    broken = copy.deepcopy(quick["cases"][0])
    broken["methods"]["nnwarp"]["residual"] = float("inf")
    write_json(path, {"cases": [broken]})
    again = suite.resumed_rows(json.loads(path.read_text())["cases"])
    assert np.isnan(again[0]["methods"]["nnwarp"]["residual"])
    summarize(again)  # no TypeError from np.isfinite(None)

    cases = {(c["model"], c["load"]): c for c in quick["cases"]}
    ran = []

    def run_case(model, load, level, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003, ANN202
        ran.append((model.name, load))
        return {**copy.deepcopy(cases[model.name, load]), "poses": {}}

    monkeypatch.setattr(suite, "run_case", run_case)
    kept = back[::2]  # every other case was done before the interruption
    seen = []
    result = run_suite(
        MESHES, quick=True, loads=("gravity", "+z"), levels=(0.1,), done=kept,
        on_case=seen.append,
    )  # fmt: skip
    order = [(c["model"], c["load"]) for c in quick["cases"]]
    assert ran == [k for i, k in enumerate(order) if i % 2 == 1]
    assert [(c["model"], c["load"]) for c in result["cases"]] == order
    assert [(c["model"], c["load"]) for c in seen] == order
    assert result["summary"]["cases"] == len(order)
    assert all(i % 2 == 1 for i, _ in result["worst"])  # only rows with poses are pictured
    with pytest.raises(ParameterError, match="not cases of this run"):
        run_suite(MESHES, quick=True, loads=("gravity",), levels=(0.1,), done=back)


def test_the_script_resumes_an_interrupted_run(tmp_path, monkeypatch, capsys):
    """benchmarks/generalization.py --resume: an interrupted run's second invocation runs
    only the case not done (the first is kept, in order), and refuses other settings."""
    import json
    import runpy
    import sys
    from pathlib import Path

    import nnwarp.evaluate.generalization as suite

    plain, calls = suite.run_case, []
    stop_at = {2}

    def run_case(model, load, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003, ANN202
        calls.append(load)
        if len(calls) in stop_at:
            raise KeyboardInterrupt
        return plain(model, load, *args, **kwargs)

    monkeypatch.setattr(suite, "run_case", run_case)
    root = Path(__file__).resolve().parents[2]
    monkeypatch.syspath_prepend(str(root / "benchmarks"))
    out = tmp_path / "suite.json"
    script = str(root / "benchmarks" / "generalization.py")
    argv = ["generalization.py", "--quick", "--models", "twisted", "--loads", "gravity,+x"]

    def script_exit(*extra: str) -> int:
        monkeypatch.setattr(sys, "argv", [*argv, "--json", str(out), *extra])
        try:
            runpy.run_path(script, run_name="__main__")
        except SystemExit as stop:
            return stop.code
        return 0

    assert script_exit("--levels", "0.1") == 130
    first = json.loads(out.read_text())
    assert first["interrupted"] and [c["load"] for c in first["cases"]] == ["gravity"]
    # Interrupted again before its first case: the file keeps the earlier run's case.
    listed = suite.models
    listings = []

    def models_then_stop(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        listings.append(1)
        if len(listings) == 2:  # the suite's own listing, after the script's
            raise KeyboardInterrupt
        return listed(*args, **kwargs)

    monkeypatch.setattr(suite, "models", models_then_stop)
    assert script_exit("--levels", "0.1", "--resume") == 130
    assert json.loads(out.read_text())["cases"] == first["cases"]
    monkeypatch.setattr(suite, "models", listed)
    calls.clear()
    stop_at.clear()
    assert script_exit("--levels", "0.1", "--resume") == 0
    assert calls == ["+x"]  # the gravity case is not run again
    whole = json.loads(out.read_text())
    assert "interrupted" not in whole
    assert [c["load"] for c in whole["cases"]] == ["gravity", "+x"]
    assert whole["cases"][0] == first["cases"][0] and whole["summary"]["cases"] == 2
    assert "(1 of them from the earlier run)" in capsys.readouterr().out
    calls.clear()
    assert script_exit("--levels", "0.25", "--resume") == 2
    assert calls == []
    assert "levels: [0.1] then, [0.25] now" in capsys.readouterr().err
    sys.modules.pop("common", None)


def test_the_family_nets_training_bodies_are_marked_and_held_out_goals_leave_them_out(quick):
    """The full suite's table and L are members of the family net's training set (the
    same meshes and anchors); their cases were scored as bodies no net was trained on.
    They are marked, and the goals are also given over the cases held out for every
    net."""
    from nnwarp.evaluate.generalization import Model, _shape, _table, family_bodies

    assert family_bodies(Model("table", *_table(), "several anchored regions")).trained_on == (
        "family",
    )
    assert family_bodies(_shape("L", (24, 4, 4))).trained_on == ("family",)
    assert family_bodies(_shape("T", (24, 4, 4))).trained_on == ()
    mesh, anchors = _table()
    other = Model("table", mesh, anchors[1:], "several anchored regions")  # another layout
    assert family_bodies(other).trained_on == ()
    # the quick table is the training table at twice its size (features do not see a
    # scale): a training body too (it was counted as held out); the quick shapes are new
    for c in quick["cases"]:
        assert c["trained_on"] == (["family"] if c["model"] == "table" else []), c["model"]
    assert quick["summary"]["goals"]["held_out"]["cases"] == 4
    cases = [{**c, "trained_on": []} for c in quick["cases"]]
    assert "held_out" not in summarize(cases)["goals"]
    cases[0]["trained_on"] = ["family"]
    s = summarize(cases)
    assert s["goals"]["held_out"]["cases"] == s["goals"]["all"]["cases"] - 1
    assert s["trained_on_cases"] == [f"{cases[0]['model']} {cases[0]['load']} 10% (family)"]
    assert "no row's net was trained on" in markdown({"cases": cases, "summary": s})


def test_a_buckled_case_of_unknown_load_factor_is_summarized_and_tabled(quick, tmp_path):
    """An inexact stability verdict (`Stability(0, exact=False)`: load factor None) was a
    TypeError in the summary and the table, at the end of a whole run; a resumed case of
    unknown factor read "ok (critical load factor nan)" where the run's read "ok"."""
    import copy
    import json

    import nnwarp.evaluate.generalization as suite
    from nnwarp.files import write_json

    buckled = copy.deepcopy(quick["cases"][0])
    buckled["full"].update(buckles=True, load_factor=None)
    tension = copy.deepcopy(quick["cases"][1])
    tension["full"]["load_factor"] = float("inf")  # pure tension: no buckling load
    cases = [buckled, tension]
    result = {**quick, "cases": cases, "summary": summarize(cases)}
    assert result["summary"]["buckled_cases"][0].endswith("(load factor unknown)")
    text = markdown(result)
    assert "buckles (critical load factor unknown)" in text and "factor nan" not in text
    path = tmp_path / "suite.json"
    write_json(path, suite.to_json(result))
    back = suite.resumed_rows(json.loads(path.read_text())["cases"])
    assert [row["full"]["load_factor"] for row in back] == [None, None]
    assert markdown({**result, "cases": back, "summary": summarize(back)}) == text

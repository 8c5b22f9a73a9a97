"""`nnwarp evaluate --generalization` stopped in its suite (Ctrl-C, SIGTERM or a library
error) keeps what it finished."""

from __future__ import annotations

import json

import pytest

import nnwarp.evaluate.generalization as suite
from nnwarp.cli import main
from nnwarp.errors import ConvergenceError, Terminated

NEWTON = ConvergenceError("Newton did not converge", [1.0])
STOPPED = {130: "interrupted", 143: "terminated (SIGTERM)"}


@pytest.mark.parametrize(
    ("stop", "code", "mark"),
    [
        (KeyboardInterrupt, 130, {"interrupted": True}),
        (Terminated, 143, {"interrupted": True}),
        (NEWTON, 2, {"error": f"ConvergenceError: {NEWTON}"}),
    ],
)
def test_an_interrupted_generalization_suite_writes_the_evaluation_and_cases_done(
    tmp_path, monkeypatch, capsys, stop, code, mark
):
    plain, calls = suite.run_case, []

    def run_case(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        calls.append(1)
        if len(calls) == 2:
            raise stop  # Ctrl-C, SIGTERM or an error in the suite's second case
        return plain(*args, **kwargs)

    monkeypatch.setattr(suite, "run_case", run_case)
    out = tmp_path / "evaluate.json"
    args = ["evaluate", "--quick", "--quiet", "--generalization", "--json", str(out)]
    assert main(args) == code
    last = capsys.readouterr().err.splitlines()[-1]
    assert last == (
        f"nnwarp: error: {NEWTON}"
        if code == 2
        else f"nnwarp: {STOPPED[code]}; finished work is kept"
    )
    kept = json.loads(out.read_text())
    assert kept["summary"], "the accuracy evaluation done before the suite is kept"
    cases = kept["generalization"]["cases"]
    assert kept["generalization"].items() >= mark.items() and kept.items() >= mark.items()
    assert len(cases) == 1
    assert kept["generalization"]["summary"]["cases"] == 1 and "poses" not in cases[0]
    assert cases[0]["methods"]["nnwarp"]["error"] > 0

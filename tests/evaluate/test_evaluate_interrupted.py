"""`nnwarp evaluate --generalization` stopped in its suite keeps what it finished."""

from __future__ import annotations

import json

import pytest

import nnwarp.evaluate.generalization as suite
from nnwarp.cli import main
from nnwarp.errors import Terminated


@pytest.mark.parametrize(("stop", "code"), [(KeyboardInterrupt, 130), (Terminated, 143)])
def test_an_interrupted_generalization_suite_writes_the_evaluation_and_cases_done(
    tmp_path, monkeypatch, capsys, stop, code
):
    plain, calls = suite.run_case, []

    def run_case(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        calls.append(1)
        if len(calls) == 2:
            raise stop  # Ctrl-C (or SIGTERM) in the suite's second case
        return plain(*args, **kwargs)

    monkeypatch.setattr(suite, "run_case", run_case)
    out = tmp_path / "evaluate.json"
    args = ["evaluate", "--quick", "--quiet", "--generalization", "--json", str(out)]
    assert main(args) == code
    assert "finished work is kept" in capsys.readouterr().err
    kept = json.loads(out.read_text())
    assert kept["summary"], "the accuracy evaluation done before the suite is kept"
    cases = kept["generalization"]["cases"]
    assert kept["generalization"]["interrupted"] is True and len(cases) == 1
    assert kept["generalization"]["summary"]["cases"] == 1 and "poses" not in cases[0]
    assert cases[0]["methods"]["nnwarp"]["error"] > 0

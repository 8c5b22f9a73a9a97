"""Packaging: ``python -m nnwarp``, ``--version``, ``py.typed``, a missing optional
dependency named with its pip extra, and the Makefile's choice of Python."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest

import nnwarp
from nnwarp.cli import install_hint

ROOT = Path(__file__).resolve().parents[1]

# Runs the CLI with every import of torch refused, as on a machine without it.
NO_TORCH = """
import sys, importlib.abc
class Refuse(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] == "torch":
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
sys.meta_path.insert(0, Refuse())
from nnwarp.cli import main
sys.exit(main(sys.argv[1:]))
"""


def test_python_dash_m_prints_the_version() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "nnwarp", "--version"], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"nnwarp {nnwarp.__version__}"
    assert nnwarp.__version__ == version("nnwarp")


def test_py_typed_marker_ships() -> None:
    assert (Path(nnwarp.__file__).parent / "py.typed").is_file()
    assert '"py.typed"' in (ROOT / "pyproject.toml").read_text()


def test_train_without_torch_gives_an_install_hint(tmp_path) -> None:
    done = subprocess.run(
        [sys.executable, "-c", NO_TORCH, "train", str(tmp_path / "data"), "--out", "n.npz"],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert done.returncode == 2
    assert "Traceback" not in done.stderr
    assert "needs torch" in done.stderr and "pip install 'nnwarp[train]'" in done.stderr


def test_install_hint_only_for_optional_modules() -> None:
    assert "nnwarp[render]" in install_hint(ModuleNotFoundError("x", name="pyvista.plotting"))
    assert install_hint(ModuleNotFoundError("x", name="nnwarp.nope")) is None


@pytest.mark.skipif(shutil.which("make") is None, reason="needs make")
def test_makefile_takes_the_first_python_at_least_3_11(tmp_path) -> None:
    bin_ = tmp_path / "bin"
    bin_.mkdir()
    old = bin_ / "python3.13"  # a stand-in that reports a version below 3.11
    old.write_text("#!/bin/sh\nexit 1\n")
    old.chmod(0o755)
    (bin_ / "python3.12").symlink_to(sys.executable)
    env = dict(os.environ, PATH=f"{bin_}:/usr/bin:/bin")
    env.pop("PYTHON", None)
    show = "show-python: ; @echo $(PYTHON)"
    done = subprocess.run(
        ["make", "-s", "-f", str(ROOT / "Makefile"), "--eval", show, "show-python"],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "python3.12"


NO_SKSPARSE = """
import sys, importlib.abc
class Refuse(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] == "sksparse":
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
sys.meta_path.insert(0, Refuse())
import numpy as np, scipy.sparse as sp
from nnwarp.solvers.cholesky import Cholesky, default_backend
n = 50
A = sp.diags([-np.ones(n - 1), 2.0 * np.ones(n), -np.ones(n - 1)], [-1, 0, 1], format="csc")
x = np.linspace(0.0, 1.0, n)
chol = Cholesky(A)
print(default_backend(), chol.backend, float(np.abs(chol.solve(A @ x) - x).max()))
"""


def test_without_scikit_sparse_the_cholesky_runs_on_cholespy() -> None:
    pytest.importorskip("cholespy")
    done = subprocess.run(
        [sys.executable, "-c", NO_SKSPARSE], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr
    first, second, err = done.stdout.split()
    assert first == second == "cholespy" and float(err) < 1e-10


def test_the_readme_snippet_runs_as_written(monkeypatch) -> None:
    """The README's ten lines, with two steps instead of 100 (NNWARP_MESHES unset)."""
    import re

    monkeypatch.delenv("NNWARP_MESHES", raising=False)
    text = (ROOT / "README.md").read_text()
    code = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    assert ".forces(), 100)" in code and "shared" not in code
    scope: dict = {}
    exec(compile(code.replace(".forces(), 100)", ".forces(), 2)"), "README.md", "exec"), scope)
    assert scope["mesh"].n_tets == 2629 and len(scope["anchors"]) == 49
    u = scope["result"].state.u
    assert u.shape == (967, 3) and abs(u).max() > 0 and scope["result"].frames == 2
    assert scope["converged"] and abs(scope["u_static"]).max() > abs(u).max()

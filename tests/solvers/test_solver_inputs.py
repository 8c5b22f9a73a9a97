"""What the solvers take and refuse (found by a defect hunt): duplicate entries summed,
non-finite matrices refused in every mode, options that are finite counts and
tolerances, a foreign factor named; full FEM's static solve with its own options; the
buckling check and the static pipeline with prescribed displacements."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

from nnwarp.errors import FactorizationError, ParameterError
from nnwarp.solvers.cholesky import Cholesky, available_backends
from nnwarp.solvers.newton import NewtonOptions, newton_minimize

MODES = {"cholmod": ("simplicial", "supernodal")}
BACKENDS = [(b, m) for b in available_backends() for m in MODES.get(b, ("auto",))]


def _tridiagonal(n: int = 50) -> sp.csc_matrix:
    return sp.diags([-np.ones(n - 1), 4 * np.ones(n), -np.ones(n - 1)], [-1, 0, 1]).tocsc()


@pytest.mark.parametrize("backend, mode", BACKENDS)
def test_a_matrix_with_unsummed_duplicates_is_the_matrix_it_means(backend, mode):
    """CHOLMOD took each duplicate as another entry (98 % off); the caller's matrix was
    rewritten in place."""
    A = _tridiagonal()
    n = A.shape[0]
    rows, cols = A.nonzero()
    vals = np.asarray(A[rows, cols]).ravel()
    diag = rows == cols  # every diagonal entry stored twice, 1 + (a - 1)
    r = np.r_[rows, rows[diag]]
    c = np.r_[cols, cols[diag]]
    v = np.r_[np.where(diag, 1.0, vals), vals[diag] - 1.0]
    order = np.lexsort((r, c))
    counts = np.bincount(c, minlength=n)
    raw = sp.csc_matrix((v[order], r[order], np.r_[0, np.cumsum(counts)]), shape=(n, n))
    assert not raw.has_canonical_format and abs(raw - A).max() == 0
    before = raw.data.copy()
    b = np.arange(n, dtype=float)
    x = Cholesky(raw, backend, mode).solve(b)
    np.testing.assert_allclose(x, np.linalg.solve(A.toarray(), b), rtol=1e-12)
    np.testing.assert_array_equal(raw.data, before)  # the caller's matrix as it was


@pytest.mark.parametrize("backend, mode", BACKENDS)
def test_a_matrix_that_is_not_finite_is_refused_in_every_mode(backend, mode):
    """CHOLMOD's supernodal mode factorized a NaN and solved to NaN."""
    A = _tridiagonal().tolil()
    A[3, 3] = np.nan
    with pytest.raises(FactorizationError, match="not finite"):
        Cholesky(A.tocsc(), backend, mode)


@pytest.mark.parametrize(
    "kwargs", [dict(rtol=np.inf), dict(atol=np.inf), dict(max_iter=True), dict(lagged=True)]
)
def test_newton_options_are_finite_tolerances_and_integer_counts(kwargs):
    with pytest.raises(ParameterError, match="NewtonOptions"):
        NewtonOptions(**kwargs)
    assert NewtonOptions(max_iter=np.int64(5)).max_iter == 5


class _Quadratic:
    """E = 1/2 x^T A x - b^T x on a tridiagonal A."""

    def __init__(self) -> None:
        self.A = _tridiagonal(20)
        self.b = np.ones(20)

    def energy(self, x):
        return 0.5 * float(x @ (self.A @ x)) - float(self.b @ x)

    def gradient(self, x):
        return self.A @ x - self.b

    def energy_gradient(self, x):
        return self.energy(x), self.gradient(x)

    def hessian(self, x):
        return self.A


def test_newton_names_a_factor_of_another_pattern():
    """It took the pattern's mismatch for indefiniteness: 15 shifted refactorizations,
    then "Hessian not positive definite"."""
    objective = _Quadratic()
    foreign = Cholesky(sp.identity(20, format="csc"))
    with pytest.raises(ParameterError, match="analysed for another sparsity pattern"):
        newton_minimize(objective, np.zeros(20), 1.0, NewtonOptions(), factor=foreign)
    result = newton_minimize(objective, np.zeros(20), 1.0, NewtonOptions())
    assert result.converged


def test_full_fems_static_solve_takes_the_simulators_newton_options(monkeypatch):
    """They were ignored: rtol 1e-6 and 50 iterations whatever was asked."""
    from nnwarp.fem.materials import NeoHookean
    from nnwarp.mesh.anchors import anchors_where
    from nnwarp.mesh.generate import box_beam
    from nnwarp.sim import full

    mesh = box_beam((3.0, 1.0, 1.0), (6, 2, 2))
    material = NeoHookean.from_young_poisson(1e3, 0.3)
    asked = NewtonOptions(rtol=1e-9, max_iter=80, lagged=5)
    sim = full.FullSimulator(mesh, anchors_where(mesh, "x > 1.49"), material, newton=asked)
    seen = []
    real = full.solve_static
    monkeypatch.setattr(full, "solve_static", lambda *a, **k: seen.append(k) or real(*a, **k))
    sim.static_solve(np.tile([0.0, -0.01, 0.0], (mesh.n_nodes, 1)))
    options = seen[0]["options"]
    assert (options.rtol, options.max_iter, options.lagged) == (1e-9, 80, 0)
    with pytest.raises(ParameterError, match="load_steps must be an integer >= 1"):
        full.solve_static(sim.body, np.zeros((mesh.n_nodes, 3)), load_steps=0)


COLUMN = """
[mesh]
generator = "beam"
resolution = [24, 2, 2]
anchors = "x < -2.999"
[material]
young = 1e5
[[forces]]
type = "gravity"
g = [0.0, 0.0, -0.01]
[[constraints]]
where = "x > 2.999"
components = "x"
displacement = [-0.3, 0.0, 0.0]
"""


def test_a_column_pushed_past_buckling_by_its_prescribed_end_is_said_to_buckle(tmp_path):
    """From the forces alone (a weak gravity) the check read "stable, factor 7.6e4"; with
    the 5 % push (Euler's strain 2.3 %) the linear branch's factor is 0.60."""
    from nnwarp.scene import Scene
    from nnwarp.solve import solve_scene

    path = Path(tmp_path / "column.toml")
    path.write_text(COLUMN)
    with pytest.warns(UserWarning, match="buckles"):
        result = solve_scene(Scene.from_toml(path), "linear", tmp_path / "out")
    assert result.stability["buckles"] and 0.5 < result.stability["load_factor"] < 0.7


def test_the_static_pipeline_refuses_what_it_cannot_hold_with_a_prescribed_twist(tmp_path):
    """solve --method auto --refine zeroed the turned end face and said converged; the
    error estimate read 2.97 at full FEM's exact pose of the twisted beam."""
    from nnwarp.scene import Scene
    from nnwarp.solve import solve_scene

    scene = Scene.from_toml(Path(__file__).parents[2] / "examples/scenes/twisted_beam.toml")
    scene = scene.with_overrides(resolution=[12, 2, 2])
    with pytest.raises(ParameterError, match="--method auto chooses by an error estimate"):
        solve_scene(scene, "auto", tmp_path / "a")
    plain = solve_scene(scene, "nnwarp", tmp_path / "b")
    assert plain.estimate is None
    from nnwarp.sim.registry import build
    from nnwarp.sim.simulator import BuildOptions
    from nnwarp.solve import scene_setup

    setup = scene_setup(scene)
    sim = build("nnwarp", setup, BuildOptions(static=True))
    with pytest.raises(ParameterError, match="refine does not support prescribed"):
        sim.refine_static({"pose": plain.u}, setup.forces(), 3)

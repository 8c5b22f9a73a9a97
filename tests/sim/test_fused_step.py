"""The compiled implicit Euler bookkeeping (`nnwarp.sim.fused_step`) against numpy's."""

from __future__ import annotations

import numpy as np
import pytest

from nnwarp.errors import ParameterError
from nnwarp.fem.loads import Gravity
from nnwarp.mesh.anchors import anchors_where
from nnwarp.mesh.generate import box_beam
from nnwarp.sim import fused_step
from nnwarp.sim.integrators import ImplicitEuler, Newmark
from nnwarp.sim.linear import LinearSimulator

pytestmark = pytest.mark.skipif(not fused_step.available(), reason="numba is not installed")


@pytest.fixture(scope="module")
def beam():
    mesh = box_beam(size=(6.0, 1.0, 1.0), resolution=(12, 2, 2))
    return mesh, anchors_where(mesh, "x > 2.9")


def compiled_against_numpy(mesh, anchors, tol: float, **kw):  # noqa: ANN001, ANN201
    """Six steps of a varying gravity load by the compiled kernels and by the numpy path
    of the same `LinearSimulator`, the states compared after each to ``tol`` x their
    size; returns (the compiled simulator, its last state)."""
    kw = dict(young=1e3, integrator=ImplicitEuler(0.02), rayleigh=(0.3, 0.02), **kw)
    fast = LinearSimulator(mesh, anchors, **kw)
    slow = LinearSimulator(mesh, anchors, **kw)
    slow._kernels = None
    assert fast._kernels is not None
    f = Gravity(density=5.0).nodal_forces(mesh.X, fast.body.node_volume)
    a, b = fast.init_state(), slow.init_state()
    for k in range(6):
        g = f * (1.0 + 0.3 * np.sin(k))
        a, b = fast.step(a, g), slow.step(b, g)
        for x, y in ((a.u, b.u), (a.v, b.v), (a.acc, b.acc)):
            np.testing.assert_allclose(x, y, rtol=0, atol=tol * np.abs(y).max())
        assert a.time == b.time
    Ku_fast, Ku_slow = fast._stiffness_cache[1], slow._stiffness_cache[1]
    np.testing.assert_allclose(Ku_fast, Ku_slow, rtol=0, atol=100 * tol * np.abs(Ku_slow).max())
    return fast, a


def test_steps_equal_the_numpy_path(beam) -> None:  # noqa: ANN001
    mesh, anchors = beam
    _, a = compiled_against_numpy(mesh, anchors, 1e-14)
    assert np.abs(a.u[anchors]).max() == 0.0 and not a.u.flags.writeable


def test_only_where_the_kernels_apply(beam, monkeypatch) -> None:  # noqa: ANN001
    mesh, anchors = beam
    assert LinearSimulator(mesh, anchors, integrator=Newmark(0.01))._kernels is None
    assert LinearSimulator(mesh, anchors, lumped_mass=False)._kernels is None
    assert LinearSimulator(mesh, anchors, rayleigh=(0.1, 0.0))._kernels is None
    monkeypatch.setattr(fused_step, "available", lambda: False)
    assert LinearSimulator(mesh, anchors)._kernels is None


def test_shape_errors() -> None:
    k = fused_step.ImplicitEulerKernels(np.arange(3), np.ones(3), 0.01, (0.1, 0.01), 1)
    with pytest.raises(ParameterError, match=r"shape \(1, 3\)"):
        k.rhs(np.zeros(6), np.zeros(3), np.zeros(3), np.zeros(3))
    with pytest.raises(ParameterError, match="lumped mass"):
        fused_step.ImplicitEulerKernels(np.arange(3), np.ones(2), 0.01, (0.1, 0.01), 1)


def test_mass_norms_equal_numpy_and_the_dynamics_fix_is_unchanged(beam, monkeypatch) -> None:  # noqa: ANN001
    rng = np.random.default_rng(3)
    n = 50
    m = rng.uniform(0.5, 2.0, 3 * n)
    m[:6] = 0.0  # fixed DOFs weigh nothing
    a1, a0, u1, u0, v0, v1 = (rng.standard_normal((n, 3)) for _ in range(6))
    norm = lambda x: float(np.dot(m * x.reshape(-1), x.reshape(-1)))  # noqa: E731
    want = (norm(a1 - a0), norm(u1 - u0), norm(v0), norm(v1))
    got = fused_step.mass_norms(m, a1, a0, u1, u0, v0, v1)
    np.testing.assert_allclose(got, want, rtol=1e-13)
    with pytest.raises(ParameterError, match="mass_norms"):
        fused_step.mass_norms(m, a1[:-1], a0, u1, u0, v0, v1)
    # the warp-energy fix settles a step the same with the fused norms as with numpy's
    from nnwarp.sim import dynamics_fix
    from nnwarp.sim.state import State

    mesh, anchors = beam
    lin = LinearSimulator(mesh, anchors, young=1e3, rayleigh=(0.3, 0.02))
    f = Gravity().nodal_forces(mesh.X, mesh.node_volumes)
    before = lin.step(lin.init_state(), f)
    after = lin.step(before, f)
    fix = dynamics_fix.DynamicsFix("warp-energy")
    warped = State(1.1 * before.u, 1.1 * before.v, before.acc, before.time, {})
    fused, kept = fix.rescale(lin, warped, before, after, 1.2 * after.u)
    lin._fix_step_norms = None  # built again, now on numpy's products
    monkeypatch.setattr(fused_step, "available", lambda: False)
    plain, kept_plain = fix.rescale(lin, warped, before, after, 1.2 * after.u)
    np.testing.assert_allclose(fused.v, plain.v, rtol=1e-12, atol=1e-15)
    assert float(kept["fix_T"]) == pytest.approx(float(kept_plain["fix_T"]), rel=1e-12)
    assert not np.allclose(fused.v, after.v)  # the fix did scale the velocity


def test_low_rank_added_mass_steps_equal_the_numpy_path(beam) -> None:  # noqa: ANN001
    import scipy.sparse as sp

    from conftest import random_low_rank_mass

    mesh, anchors = beam
    tip = np.flatnonzero(mesh.X[:, 0] < mesh.X[:, 0].min() + 1e-9)
    low = random_low_rank_mass(mesh.n_nodes, tip, 2)
    fast, a = compiled_against_numpy(mesh, anchors, 1e-12, added_mass=low)
    assert fast._kernels.low_rank is not None
    assert LinearSimulator(mesh, anchors, added_mass=low.matrix())._kernels is None
    _, plain = compiled_against_numpy(mesh, anchors, 1e-14)
    assert np.abs(a.u - plain.u).max() > 1e-3 * np.abs(plain.u).max()  # the mass matters
    with pytest.raises(ParameterError, match="added mass"):
        fused_step.ImplicitEulerKernels(
            np.arange(3), np.ones(3), 0.01, (0.1, 0.01), 1, (sp.eye(4), np.eye(4))
        )


def test_same_values_is_array_equal() -> None:
    """`same_values` answers as `np.array_equal` does: a difference in any block, NaN,
    another shape; -0.0 equals 0.0."""
    from nnwarp.sim.fused_step import same_values

    rng = np.random.default_rng(0)
    x = rng.normal(size=(700, 3))
    assert same_values(x, x.copy())
    for where in (0, 255, 256, 1000, 2099):  # first, block edges, last
        y = x.copy()
        y.reshape(-1)[where] += 1e-300 if x.reshape(-1)[where] == 0 else x.reshape(-1)[where]
        assert not same_values(x, y) and not np.array_equal(x, y)
    z = x.copy()
    z[3, 1] = np.nan
    assert not same_values(z, z.copy())
    assert not same_values(x, x[:-1])
    assert same_values(np.zeros(5), -np.zeros(5))


def test_free_mass_norm_is_the_restricted_product() -> None:
    """The kinetic energy's compiled product equals v_f^T M v_f of the free DOFs."""
    from nnwarp.sim.fused_step import free_mass_norm

    rng = np.random.default_rng(2)
    v = rng.normal(size=(50, 3))
    free = np.sort(rng.choice(150, size=120, replace=False))
    m = rng.random(120)
    want = float(v.reshape(-1)[free] @ (m * v.reshape(-1)[free]))
    assert free_mass_norm(free, m, v) == pytest.approx(want, rel=1e-13)
    with pytest.raises(ParameterError, match="free DOFs"):
        free_mass_norm(free, m[:-1], v)


def test_sum_of_squares_is_the_dot_product_and_keeps_nan_and_inf() -> None:
    """`sum_of_squares` (the forces' check, off BLAS's threads) equals x . x of any shape
    and is NaN or inf where x holds one, or overflows."""
    from nnwarp.sim.fused_step import sum_of_squares

    x = np.random.default_rng(3).normal(size=(1000, 3))
    assert sum_of_squares(x) == pytest.approx(float(x.ravel() @ x.ravel()), rel=1e-13)
    assert sum_of_squares(np.zeros((0, 3))) == 0.0
    for bad, want in ((np.nan, np.isnan), (np.inf, np.isinf), (1e200, np.isinf)):
        y = x.copy()
        y[500, 2] = bad
        with np.errstate(over="ignore"):
            assert want(sum_of_squares(y))

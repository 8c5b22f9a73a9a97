"""The NNWarp training-coverage guard: counters, and the warn / clamp / fallback policies.

The coverage box is taken from the features of one moderate gravity pose, so the same
load stays inside it and a load a hundred times larger leaves it.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.linalg import expm

from conftest import AUTHORS  # noqa: E402
from nnwarp.errors import ParameterError
from nnwarp.fem.loads import Gravity
from nnwarp.mesh.anchors import anchors_where
from nnwarp.mesh.generate import box_beam
from nnwarp.nn.mlp import MLP
from nnwarp.nn.rotation import skew
from nnwarp.sim.guard import CoverageGuard
from nnwarp.sim.integrators import ImplicitEuler
from nnwarp.sim.nnwarp import NNWarpSimulator

KW = dict(young=1e3, poisson=0.3, integrator=ImplicitEuler(0.02), rayleigh=(0.1, 0.01))


def net(metadata: dict | None = None) -> MLP:
    rng = np.random.default_rng(3)
    sizes = (7, 8, 3)
    pairs = list(zip(sizes[:-1], sizes[1:], strict=True))
    return MLP(
        weights=tuple(rng.normal(scale=0.5, size=(o, i)) for i, o in pairs),
        biases=tuple(rng.normal(scale=0.1, size=o) for _, o in pairs),
        x_mean=np.zeros(7),
        x_std=np.ones(7),
        y_mean=np.zeros(3),
        y_std=np.full(3, 0.05),
        metadata=metadata or {},
    )


@pytest.fixture(scope="module")
def setup():
    """Mesh, anchors, a small gravity load and the coverage box of its static pose."""
    mesh = box_beam(size=(6.0, 1.0, 1.0), resolution=(12, 2, 2))
    anchors = anchors_where(mesh, "x > 2.9")
    probe = NNWarpSimulator(mesh, anchors, net(), **KW)
    f = Gravity(density=0.5).nodal_forces(mesh.X, probe.linear.body.node_volume)
    state = probe.init_state()
    xs = []
    for _ in range(6):
        state = probe.step(state, f)
        xs.append(probe.frame.inputs(state.aux["u_linear"], probe.static)[0])
    x = np.concatenate(xs)
    pad = 1e-9 * (np.abs(x).max(axis=0) + 1.0)
    coverage = {
        "feature_min": (x.min(axis=0) - pad).tolist(),
        "feature_max": (x.max(axis=0) + pad).tolist(),
    }
    return mesh, anchors, f, coverage


def run(sim: NNWarpSimulator, f: np.ndarray, steps: int):
    state = sim.init_state()
    for _ in range(steps):
        state = sim.step(state, f)
    return state


def test_load_inside_coverage_counts_nothing(setup) -> None:
    mesh, anchors, f, coverage = setup
    for policy in ("warn", "clamp", "fallback"):
        sim = NNWarpSimulator(mesh, anchors, net(coverage), on_extrapolation=policy, **KW)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            run(sim, f, 6)
        stats = sim.guard_stats
        assert stats["frames"] == 6 and stats["frames_outside"] == 0
        assert stats["nodes_total"] == 0 and sim.extrapolated == 0


def test_far_load_triggers_the_counters(setup) -> None:
    mesh, anchors, f, coverage = setup
    sim = NNWarpSimulator(mesh, anchors, net(coverage), **KW)
    assert sim.on_extrapolation == "clamp"
    run(sim, 100.0 * f, 3)
    stats = sim.guard_stats
    assert stats["policy"] == "clamp"
    assert stats["frames"] == 3 and stats["frames_outside"] == 3
    assert len(stats["per_frame"]) == 3 and min(stats["per_frame"]) > 0
    assert stats["nodes_total"] == sum(stats["per_frame"])
    assert stats["nodes_last"] == sim.extrapolated == stats["per_frame"][-1]
    assert stats["nodes_max"] <= mesh.n_nodes
    assert "disp_norm" in stats["features_last"]
    # A new run starts the counters again.
    sim.init_state()
    assert sim.guard_stats["frames"] == 0 and sim.guard_stats["nodes_total"] == 0


def test_clamp_evaluates_the_net_on_clamped_inputs(setup) -> None:
    mesh, anchors, f, coverage = setup
    sim = NNWarpSimulator(mesh, anchors, net(coverage), on_extrapolation="clamp", **KW)
    state = run(sim, 100.0 * f, 2)
    a = state.aux["u_linear"]
    x, Q = sim.frame.inputs(a, sim.static)
    lo, hi = np.asarray(coverage["feature_min"]), np.asarray(coverage["feature_max"])
    y = sim.frame.correction(sim.net, x, (lo, hi))
    outside = ((x < lo) | (x > hi)).any(axis=1)
    outside[anchors] = False  # anchors are never counted: their displacement is zero
    expected = sim.frame.warp(Q, a, y)
    expected[anchors] = 0.0
    np.testing.assert_allclose(state.u, expected, rtol=0, atol=1e-13)
    assert outside.sum() == sim.extrapolated > 0


def modal_warp_reference(w: np.ndarray, a: np.ndarray) -> np.ndarray:
    """W_i a_i with W_i = int_0^1 expm(t [w_i]_x) dt by 24-point Gauss-Legendre."""
    t, wt = np.polynomial.legendre.leggauss(24)
    t, wt = 0.5 * (t + 1.0), 0.5 * wt
    out = np.empty_like(a)
    for i, (wi, ai) in enumerate(zip(w, a, strict=True)):
        K = skew(wi[None])[0]
        W = sum(c * expm(s * K) for s, c in zip(t, wt, strict=True))
        out[i] = W @ ai
    return out


@pytest.mark.slow  # over 8 s on 2 cores; `make test-all` runs it
def test_fallback_uses_modal_warping_outside_coverage(setup) -> None:
    mesh, anchors, f, _ = setup
    load = 1000.0 * f
    # A box that the free half of the beam leaves (by |a| only) under this load.
    probe = NNWarpSimulator(mesh, anchors, net(), **KW)
    a = run(probe, load, 3).aux["u_linear"]
    x, _ = probe.frame.inputs(a, probe.static)
    lo, hi = np.full(7, -1e9), np.full(7, 1e9)
    hi[0] = np.median(x[:, 0])
    coverage = {"feature_min": lo.tolist(), "feature_max": hi.tolist()}
    clamp = NNWarpSimulator(mesh, anchors, net(coverage), on_extrapolation="clamp", **KW)
    fallback = NNWarpSimulator(mesh, anchors, net(coverage), on_extrapolation="fallback", **KW)
    sc, sf = run(clamp, load, 3), run(fallback, load, 3)
    np.testing.assert_array_equal(sf.aux["u_linear"], a)  # the warp does not feed back
    outside = x[:, 0] > hi[0]
    inside = ~outside
    inside[anchors] = False
    assert outside.sum() > 10 and inside.sum() > 10
    assert fallback.extrapolated == clamp.extrapolated == outside.sum()
    w = fallback.frame.curl(a)
    assert np.linalg.norm(w[outside], axis=1).max() > 0.1  # rotations far from tiny
    ref = modal_warp_reference(w[outside], a[outside])
    np.testing.assert_allclose(sf.u[outside], ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    np.testing.assert_array_equal(sf.u[inside], sc.u[inside])
    assert not np.allclose(sf.u[outside], sc.u[outside])
    np.testing.assert_array_equal(sf.u[anchors], 0.0)
    assert fallback.guard_stats["per_frame"] == clamp.guard_stats["per_frame"]


def test_warn_evaluates_unclamped_and_warns_once_per_run(setup) -> None:
    mesh, anchors, f, coverage = setup
    sim = NNWarpSimulator(mesh, anchors, net(coverage), on_extrapolation="warn", **KW)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        state = run(sim, 100.0 * f, 3)
    messages = [str(w.message) for w in caught if issubclass(w.category, UserWarning)]
    assert len(messages) == 1, messages
    assert "outside the net's training coverage at frame 0" in messages[0]
    assert f"of {mesh.n_nodes} nodes" in messages[0] and "disp_norm" in messages[0]
    assert sim.guard_stats["frames_outside"] == 3 and sim.extrapolated > 0
    a = state.aux["u_linear"]
    x, Q = sim.frame.inputs(a, sim.static)
    y = sim.frame.correction(sim.net, x, None)
    expected = sim.frame.warp(Q, a, y)
    expected[anchors] = 0.0
    np.testing.assert_allclose(state.u, expected, rtol=0, atol=1e-13)
    with pytest.warns(UserWarning, match="at frame 0"):  # re-armed by init_state
        run(sim, 100.0 * f, 1)


def test_net_without_coverage_counts_nothing(setup) -> None:
    mesh, anchors, f, _ = setup
    sim = NNWarpSimulator(mesh, anchors, net(), on_extrapolation="fallback", **KW)
    run(sim, 100.0 * f, 2)
    assert sim.coverage is None and sim.guard_stats["nodes_total"] == 0


def test_bad_policy_and_coverage() -> None:
    with pytest.raises(ParameterError, match="on_extrapolation must be one of"):
        CoverageGuard(None, "extrapolate")
    with pytest.raises(ParameterError, match="lo <= hi"):
        CoverageGuard((np.ones(7), np.zeros(7)))
    with pytest.raises(ParameterError, match=r"two \(7,\) arrays"):
        CoverageGuard((np.zeros(3), np.ones(3)))


def test_small_load_on_the_training_beam_is_inside_coverage() -> None:
    """Anchors (|a| = |w| = 0, below any training minimum) are not false alarms."""
    from nnwarp.fem.loads import Gravity
    from nnwarp.mesh.io import anchor_nodes_from_dofs, read_anchor_dofs, read_mesh
    from nnwarp.nn.nets import load_shipped_net

    mesh = read_mesh(AUTHORS / "dummybar.1")
    anchors = anchor_nodes_from_dofs(
        read_anchor_dofs(AUTHORS / "dummybar.1.constraint.txt"), mesh.n_nodes
    )
    sim = NNWarpSimulator(mesh, anchors, load_shipped_net("neo-hookean"), young=1e4)
    u, _, _ = sim.quasi_static(Gravity().nodal_forces(mesh.X, mesh.node_volumes))
    assert np.abs(u).max() > 0.1
    assert sim.extrapolated == 0

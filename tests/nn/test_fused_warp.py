"""The fused per-node kernels (`nnwarp.nn.fused`) against the numpy path they replace."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.spatial import Delaunay

from conftest import random_net
from nnwarp.errors import ParameterError
from nnwarp.nn import fused
from nnwarp.nn.mlp import MLP
from nnwarp.nn.nets import load_shipped_net
from nnwarp.nn.rotation import rotate_by_curl
from nnwarp.nn.warp import WarpFrame
from nnwarp.sim.guard import EXTRAPOLATION_POLICIES
from nnwarp.sim.nnwarp import NNWarpSimulator

pytestmark = pytest.mark.skipif(not fused.available(), reason="numba is not installed")


def random_mesh(seed: int = 3, n: int = 300):  # noqa: ANN201 - (TetMesh, anchors)
    """Delaunay tets of random points in a 4 x 1 x 1 box, anchored at x < 0.4."""
    from nnwarp.mesh.tetmesh import TetMesh

    rng = np.random.default_rng(seed)
    X = rng.random((n, 3)) * [4.0, 1.0, 1.0]
    t = Delaunay(X).simplices
    e = X[t[:, 1:]] - X[t[:, :1]]
    flip = np.einsum("ij,ij->i", np.cross(e[:, 0], e[:, 1]), e[:, 2]) < 0
    t[flip] = t[flip][:, [0, 1, 3, 2]]
    mesh = TetMesh(X, t)
    return mesh, np.flatnonzero(X[:, 0] < 0.4)


@pytest.fixture(scope="module", params=["authors_beam", "random"])
def body(request):  # noqa: ANN001, ANN201 - (mesh, anchors)
    if request.param == "random":
        return random_mesh()
    return request.getfixturevalue("authors_beam")


def displacement(mesh, seed: int, size: float) -> np.ndarray:  # noqa: ANN001
    """(n,3) a smooth bend and twist plus noise, about ``size`` times the mesh's length."""
    rng = np.random.default_rng(seed)
    X = mesh.X - mesh.X.mean(axis=0)
    L = float(np.ptp(mesh.X[:, 0]))
    s = X[:, 0] / L
    a = np.column_stack([0.2 * s**2, -(s**2) + 0.3 * s * X[:, 2], 0.5 * s * X[:, 1]]) * L
    return size * (a + 0.02 * L * rng.normal(size=a.shape))


def relative(got: np.ndarray, want: np.ndarray) -> float:
    return float(np.linalg.norm(got - want) / np.linalg.norm(want))


def test_curl_equals_the_sparse_operator(body) -> None:  # noqa: ANN001
    mesh, anchors = body
    frame = WarpFrame(mesh, anchors)
    stencil = fused.CurlStencil(frame.gradient.W)
    a = displacement(mesh, 0, 0.3)
    assert relative(fused.curl(stencil, a), frame.curl(a)) < 1e-13


def test_curl_refuses_a_matrix_with_non_skew_blocks() -> None:
    import scipy.sparse as sp

    with pytest.raises(ParameterError, match="not skew"):
        fused.CurlStencil(sp.eye(6, format="csr"))
    with pytest.raises(ParameterError, match=r"\(3n, 3n\)"):
        fused.CurlStencil(sp.eye(4, format="csr"))


@pytest.mark.parametrize("transpose", [False, True])
def test_rotation_equals_numpy_rodrigues(transpose: bool) -> None:
    rng = np.random.default_rng(1)
    # large, small (the Taylor branch) and zero rotations
    w = rng.normal(size=(60, 3)) * np.repeat([1.0, 3e-5, 0.0], 20)[:, None]
    f = rng.normal(size=(60, 3))
    got = fused.rotate_by_curl(w, f, transpose=transpose)
    np.testing.assert_allclose(got, rotate_by_curl(w, f, transpose), rtol=0, atol=1e-15)
    threaded = fused.rotate_by_curl(w, f, transpose=transpose, parallel=True)
    np.testing.assert_array_equal(threaded, got)  # each node computed the same way


def pair(mesh, anchors, net, policy: str, dtype: type):  # noqa: ANN001, ANN201
    kw = dict(on_extrapolation=policy, net_dtype=dtype, young=1e3, poisson=0.3)
    return (
        NNWarpSimulator(mesh, anchors, net, fused=True, **kw),
        NNWarpSimulator(mesh, anchors, net, fused=False, **kw),
    )


@pytest.mark.parametrize("policy", EXTRAPOLATION_POLICIES)
def test_warp_equals_the_numpy_path_in_float64(body, policy: str) -> None:  # noqa: ANN001
    mesh, anchors = body
    fast, slow = pair(mesh, anchors, load_shipped_net("neo-hookean"), policy, np.float64)
    assert fast.per_node is not None and slow.per_node is None
    for size in (0.05, 0.4, 1.5):  # inside coverage, then far outside it
        a = displacement(mesh, 2, size)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "warn" warns once per run, both alike
            u_fast, u_slow = fast.warp(a), slow.warp(a)
        assert relative(u_fast - a, u_slow - a) < 1e-12
        assert fast.extrapolated == slow.extrapolated
        np.testing.assert_array_equal(fast._curl_cache[1], fast.per_node.curl(a))
    assert slow.extrapolated > 0  # the last pose left the coverage
    assert fast.guard_stats == slow.guard_stats


@pytest.mark.parametrize("policy", EXTRAPOLATION_POLICIES)
def test_warp_in_float32_is_as_close_as_numpy_float32(body, policy: str) -> None:  # noqa: ANN001
    mesh, anchors = body
    net = load_shipped_net("neo-hookean")
    fast, slow = pair(mesh, anchors, net, policy, np.float32)
    exact = pair(mesh, anchors, net, policy, np.float64)[1]
    a = displacement(mesh, 4, 0.4)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        u_fast, u_slow, u_exact = fast.warp(a), slow.warp(a), exact.warp(a)
    assert relative(u_fast, u_slow) < 1e-6
    # the correction alone: fused float32 about as far from float64 as numpy's float32
    err_fast, err_slow = relative(u_fast - a, u_exact - a), relative(u_slow - a, u_exact - a)
    assert err_fast < max(3 * err_slow, 1e-6)
    assert fast.guard_stats == slow.guard_stats


def test_steps_equal_the_numpy_path(authors_beam) -> None:  # noqa: ANN001
    mesh, anchors = authors_beam
    fast, slow = pair(mesh, anchors, load_shipped_net("neo-hookean"), "clamp", np.float64)
    f = np.zeros((mesh.n_nodes, 3))
    f[:, 1] = -0.05
    s_fast, s_slow = fast.init_state(), slow.init_state()
    for _ in range(5):
        s_fast, s_slow = fast.step(s_fast, f), slow.step(s_slow, f)
    assert relative(s_fast.u, s_slow.u) < 1e-12
    assert relative(s_fast.aux["u_linear"], s_slow.aux["u_linear"]) < 1e-12


@pytest.mark.parametrize("direction", [(1.0, 2.0, 3.0), (0.0, -1.0, 0.0), (0.1, -1.0, 0.05)])
def test_degenerate_alignments_equal_numpy(authors_beam, direction) -> None:  # noqa: ANN001
    """A rigid translation has w = 0: every node takes the minimal rotation onto +y (its
    axis-angle branch near -y), and the anchors at a = 0 the identity."""
    mesh, anchors = authors_beam
    fast, slow = pair(mesh, anchors, load_shipped_net("neo-hookean"), "clamp", np.float64)
    a = np.tile(np.asarray(direction) * 0.1, (mesh.n_nodes, 1))
    a[anchors] = 0.0
    assert relative(fast.warp(a) - a, slow.warp(a) - a) < 1e-12


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_relu_net_without_relative_outputs(dtype: type) -> None:
    mesh, anchors = random_mesh(5, 120)
    tanh = random_net(7)
    relu = MLP(
        weights=tanh.weights,
        biases=tanh.biases,
        x_mean=tanh.x_mean,
        x_std=tanh.x_std,
        y_mean=tanh.y_mean,
        y_std=tanh.y_std,
        activation="relu",
    )
    for net in (tanh, relu):
        fast, slow = pair(mesh, anchors, net, "clamp", dtype)
        a = displacement(mesh, 8, 0.3)
        assert relative(fast.warp(a) - a, slow.warp(a) - a) < (
            1e-12 if dtype == np.float64 else 1e-5
        )


def test_shapes_and_bad_inputs(authors_beam) -> None:  # noqa: ANN001
    mesh, anchors = authors_beam
    frame = WarpFrame(mesh, anchors)
    net = load_shipped_net("neo-hookean")
    warp = fused.FusedWarp(frame, net, np.float32)
    static = frame.static(_gravity(), 0.3).array
    u, w, flags = warp(np.zeros((mesh.n_nodes, 3)), static, None)
    assert u.shape == w.shape == (mesh.n_nodes, 3) and flags.shape == (mesh.n_nodes,)
    assert flags.dtype == np.uint8 and not flags.any()
    np.testing.assert_array_equal(u, 0.0)  # zero displacement, zero correction
    with pytest.raises(ParameterError, match="displacement a"):
        warp(np.zeros((3, 3)), static, None)
    with pytest.raises(ParameterError, match="static features"):
        warp(np.zeros((mesh.n_nodes, 3)), static[:, :2], None)
    with pytest.raises(ParameterError, match="float32 or float64"):
        fused.FusedWarp(frame, net, np.float16)
    with pytest.raises(ParameterError, match="7 -> 3"):
        fused.FusedWarp(frame, _net_with_inputs(6), np.float64)


def _gravity():  # noqa: ANN202
    from nnwarp.fem.loads import Gravity

    return Gravity()


def _net_with_inputs(n: int) -> MLP:
    rng = np.random.default_rng(0)
    return MLP(
        weights=(rng.normal(size=(4, n)), rng.normal(size=(3, 4))),
        biases=(np.zeros(4), np.zeros(3)),
        x_mean=np.zeros(n),
        x_std=np.ones(n),
        y_mean=np.zeros(3),
        y_std=np.ones(3),
    )


def test_tanh_approximations() -> None:
    x = np.linspace(-25.0, 25.0, 200_001)
    sample = x[::50]
    approx64 = np.array([fused._tanh_exp(v) for v in sample])
    assert np.abs(approx64 - np.tanh(sample)).max() < 1e-14
    # the float32 rational tanh through a net whose output is tanh(x_0)
    ident = MLP(
        weights=(np.eye(7)[:1], np.ones((3, 1))),
        biases=(np.zeros(1), np.zeros(3)),
        x_mean=np.zeros(7),
        x_std=np.ones(7),
        y_mean=np.zeros(3),
        y_std=np.ones(3),
    )
    weights, biases = ident.folded(np.float32)
    layers = (
        np.concatenate([w.ravel() for w in weights]),
        np.array([0, weights[0].size], dtype=np.int64),
        np.concatenate(biases),
        np.array([0, biases[0].size], dtype=np.int64),
        np.array(ident.layer_sizes, dtype=np.int64),
        fused._TANH_RATIONAL,
        np.array([*fused.TANH_P, *fused.TANH_Q, fused.TANH_CLAMP], dtype=np.float32),
    )
    X = np.zeros((7, fused.BLOCK), dtype=np.float32)
    H, G = (np.empty((7, fused.BLOCK), np.float32) for _ in range(2))
    Y = np.empty((3, fused.BLOCK), np.float32)
    worst = 0.0
    for chunk in np.array_split(x.astype(np.float32), len(x) // fused.BLOCK + 1):
        m = len(chunk)
        X[0, :m] = chunk
        fused._mlp_block(X, m, *layers, H, G, Y)
        worst = max(worst, float(np.abs(Y[0, :m] - np.tanh(chunk.astype(np.float64))).max()))
    assert worst < 5e-7


def test_numpy_fallback_when_numba_is_missing(authors_beam, monkeypatch) -> None:  # noqa: ANN001
    mesh, anchors = authors_beam
    net = load_shipped_net("neo-hookean")
    monkeypatch.setattr(fused, "available", lambda: False)
    sim = NNWarpSimulator(mesh, anchors, net, young=1e3)
    assert sim.per_node is None
    a = displacement(mesh, 1, 0.2)
    assert np.isfinite(sim.warp(a)).all()
    with pytest.raises(ParameterError, match="numba"):
        NNWarpSimulator(mesh, anchors, net, young=1e3, fused=True)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_parallel_kernel_equals_the_serial_one_bit_for_bit(
    authors_beam, dtype, monkeypatch
) -> None:  # noqa: ANN001
    mesh, anchors = authors_beam
    frame = WarpFrame(mesh, anchors)
    net = load_shipped_net("neo-hookean")
    static = frame.static(_gravity(), 0.3).array
    a = displacement(mesh, 4, 0.3)
    coverage = (np.full(7, -1.0), np.full(7, 1.0))  # flags and clamps some inputs
    serial = fused.FusedWarp(frame, net, dtype, parallel=False)(a, static, coverage)
    for mode in (True, "auto"):
        warp = fused.FusedWarp(frame, net, dtype, parallel=mode)
        for _ in range(12):  # "auto" runs both kernels in its first probe
            got = warp(a, static, coverage)
            for x, y in zip(got, serial, strict=True):
                np.testing.assert_array_equal(x, y)
    assert serial[2].any()
    # the force rotation follows the warp onto its threads, with the same numbers
    f = np.random.default_rng(0).normal(size=a.shape)
    w = serial[1]
    calls = []
    plain = fused.rotate_by_curl

    def spy(*args, **kw):  # noqa: ANN002, ANN003, ANN202
        calls.append(kw["parallel"])
        return plain(*args, **kw)

    monkeypatch.setattr(fused, "rotate_by_curl", spy)
    for mode in (False, True):
        rotated = fused.FusedWarp(frame, net, dtype, parallel=mode).rotate(w, f, True)
        np.testing.assert_array_equal(rotated, plain(w, f, True))
    assert calls == [False, fused.numba.get_num_threads() > 1]
    with pytest.raises(ParameterError, match="parallel must be"):
        fused.FusedWarp(frame, net, dtype, parallel="yes")


def test_kernel_choice_keeps_the_faster_and_probes_again() -> None:
    choice = fused.KernelChoice(trials=3, every=10, warmup=2)
    cost = {0: 2.0, 1: 1.0}  # kernel 1 is faster
    warm = []
    for _ in range(4):  # warm-up: both kernels, unrecorded, even when they are slow
        k = choice.next()
        warm.append(k)
        choice.record(k, 100.0 if k else 0.0)
    assert sorted(warm) == [0, 0, 1, 1] and choice.probes == 0
    ran = []
    for _ in range(6):  # the first probe: both, in turn
        k = choice.next()
        ran.append(k)
        choice.record(k, cost[k])
    assert sorted(ran) == [0, 0, 0, 1, 1, 1] and choice.probes == 1 and choice.chosen == 1
    assert [choice.next() for _ in range(1)] == [1]
    for _ in range(10):  # kept between probes
        k = choice.next()
        assert k == 1
        choice.record(k, cost[k])
    cost = {0: 0.5, 1: 1.0}  # the load changed: kernel 0 is now faster
    for _ in range(6):
        k = choice.next()
        choice.record(k, cost[k])
    assert choice.probes == 2 and choice.chosen == 0
    with pytest.raises(ParameterError, match=">= 1"):
        fused.KernelChoice(trials=0)
    with pytest.raises(ParameterError, match="warmup >= 0"):
        fused.KernelChoice(warmup=-1)
    with pytest.raises(ParameterError, match="kernels >= 2"):
        fused.KernelChoice(kernels=1)


def test_kernel_choice_of_three_keeps_the_fastest() -> None:
    choice = fused.KernelChoice(trials=2, every=5, warmup=1, kernels=3)
    cost = {0: 3.0, 1: 2.0, 2: 1.0}
    ran = []
    for _ in range(3 + 6):  # warm-up of each, then the probe: each kernel twice
        k = choice.next()
        ran.append(k)
        choice.record(k, cost[k])
    assert sorted(ran) == [0, 0, 0, 1, 1, 1, 2, 2, 2] and choice.probes == 1
    assert choice.chosen == 2 and choice.next() == 2


@pytest.mark.parametrize("parallel", [False, True])
def test_warp_with_forces_rotates_them_in_the_same_pass(authors_beam, parallel) -> None:  # noqa: ANN001
    """The warp's pass rotates a load back by the pose's curl: the same numbers as the
    separate rotation, and the warp itself unchanged by it."""
    mesh, anchors = authors_beam
    frame = WarpFrame(mesh, anchors)
    static = frame.static(_gravity(), 0.3).array
    a = displacement(mesh, 5, 0.4)
    f = np.random.default_rng(1).normal(size=a.shape)
    coverage = (np.full(7, -1.0), np.full(7, 1.0))
    warp = fused.FusedWarp(frame, load_shipped_net("neo-hookean"), np.float64, parallel=parallel)
    plain = warp(a, static, coverage)
    u, w, flags, rotated = warp(a, static, coverage, True, f)
    for x, y in zip((u, w, flags), plain, strict=True):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(rotated, fused.rotate_by_curl(w, f, transpose=True))
    np.testing.assert_allclose(rotated, rotate_by_curl(w, f, transpose=True), atol=1e-12)
    assert np.abs(rotated - f).max() > 1e-3  # the poses' curls turn the load
    with pytest.raises(ParameterError, match="forces must have shape"):
        warp(a, static, coverage, True, f[:-1])


def test_a_step_reuses_the_rotation_its_warp_made(authors_beam, monkeypatch) -> None:  # noqa: ANN001
    """Under constant forces, neither the dynamics fix's load turn nor the next step
    rotates the load again: the fused warp did, beside the curl."""
    mesh, anchors = authors_beam
    from nnwarp.sim.dynamics_fix import DynamicsFix

    fast, slow = pair(mesh, anchors, load_shipped_net("neo-hookean"), "clamp", np.float64)
    fast.dynamics_fix = slow.dynamics_fix = DynamicsFix("warp-energy-turn")  # the load turn
    f = np.zeros((mesh.n_nodes, 3))
    f[:, 1] = -0.05
    s_fast, s_slow = fast.step(fast.init_state(), f), slow.step(slow.init_state(), f)
    calls = []
    rotate = fast.per_node.rotate
    monkeypatch.setattr(fast.per_node, "rotate", lambda *a, **k: calls.append(1) or rotate(*a, **k))
    for _ in range(4):
        s_fast, s_slow = fast.step(s_fast, f), slow.step(s_slow, f)
    assert calls == []
    assert relative(s_fast.u, s_slow.u) < 1e-12
    g = f.copy()
    g[:, 0] = 0.01  # other forces: rotated anew, and still the numpy path's step
    s_fast, s_slow = fast.step(s_fast, g), slow.step(s_slow, g)
    assert len(calls) == 1
    assert relative(s_fast.u, s_slow.u) < 1e-12


def test_the_warp_rotates_the_load_only_where_it_will_be_asked_for(authors_beam) -> None:  # noqa: ANN001
    """Without the load turn, the warp rotates a load that stayed the same (the next step
    then reuses it) but not one that changes every step (substructuring's inner step)."""
    mesh, anchors = authors_beam
    fast, slow = pair(mesh, anchors, load_shipped_net("neo-hookean"), "clamp", np.float64)
    assert fast.dynamics_fix is None
    f = np.zeros((mesh.n_nodes, 3))
    f[:, 1] = -0.05
    s_fast, s_slow = fast.init_state(), slow.init_state()
    for k in range(6):
        g = f * (1.0 + 0.1 * k) if k >= 3 else f  # steady, then changing every step
        s_fast, s_slow = fast.step(s_fast, g), slow.step(s_slow, g)
        made_by_warp = fast._rotated_cache[0] is s_fast.aux["u_linear"]
        assert made_by_warp == (k in (1, 2))  # steady once seen in two rotations
        assert relative(s_fast.u, s_slow.u) < 1e-12


@pytest.mark.parametrize("fused_path", [True, False])
def test_rest_is_exactly_rest_in_float32_on_both_paths(authors_beam, fused_path) -> None:  # noqa: ANN001
    """On the numpy path the (2n,7) batch's rows i and n + i (x and its rest inputs x0)
    need not round alike in float32: warp(0) was 7.3e-10 and a body at rest under no
    load moved (|v| 7.3e-8). A node at its rest inputs gets exactly no correction."""
    mesh, anchors = authors_beam
    net = load_shipped_net("neo-hookean")
    sim = NNWarpSimulator(mesh, anchors, net, net_dtype=np.float32, fused=fused_path)
    zero = np.zeros((mesh.n_nodes, 3))
    assert np.array_equal(sim.warp(zero), zero)
    state = sim.step(sim.init_state(), zero)
    assert np.array_equal(state.u, zero) and np.array_equal(state.v, zero)

"""NNWarp's per-node results do not depend on how its inputs were made: caches key on
read-only arrays only, equivalent paths agree, and what a path cannot honour is refused
(found by a defect hunt of the per-node numerics)."""

from __future__ import annotations

import numpy as np
import pytest

from nnwarp.errors import NetFileError, ParameterError
from nnwarp.fem.loads import Gravity
from nnwarp.mesh.anchors import anchors_where
from nnwarp.mesh.generate import box_beam
from nnwarp.nn.features import alignment_rotations
from nnwarp.nn.mlp import MLP
from nnwarp.nn.netfile import load_net, save_net
from nnwarp.nn.nets import load_shipped_net
from nnwarp.nn.warp import WarpFrame
from nnwarp.sim.nnwarp import NNWarpSimulator
from nnwarp.sim.state import State


@pytest.fixture(scope="module")
def bent():
    """A soft beam, its net, its load and a bent linear pose 15 steps on."""
    mesh = box_beam(size=(6.0, 1.0, 1.0), resolution=(12, 2, 2))
    anchors = anchors_where(mesh, "x > 2.9")
    f = 3 * Gravity().nodal_forces(mesh.X, mesh.node_volumes)
    net = load_shipped_net("neo-hookean")
    sim = NNWarpSimulator(mesh, anchors, net, young=300.0)
    s = sim.init_state()
    for _ in range(15):
        s = sim.step(s, f)
    return mesh, anchors, net, f, np.array(s.aux["u_linear"])


def _start(a0: np.ndarray) -> State:
    z = np.zeros_like(a0)
    return State(z, z, z, 0.0, {"u_linear": a0.copy(), "v_linear": z.copy(), "acc_linear": z})


def test_a_start_filled_in_place_after_a_trial_step_is_stepped_from_its_values(bent):
    """`init_state`'s aux may be filled for a start elsewhere; after a trial step from it
    the cached rotation of the old values was reused (the step's velocity 5.3 % off)."""
    mesh, anchors, net, f, a0 = bent
    sim = NNWarpSimulator(mesh, anchors, net, young=300.0)
    s0 = sim.init_state()
    sim.step(s0, f)  # a trial step from rest
    s0.aux["u_linear"][:] = a0
    got = sim.step(s0, f)
    want = NNWarpSimulator(mesh, anchors, net, young=300.0).step(_start(a0), f)
    np.testing.assert_allclose(got.aux["v_linear"], want.aux["v_linear"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(got.u, want.u, rtol=0, atol=1e-12)


def test_the_torch_path_steps_a_start_filled_in_place(bent):
    """It kept device zeros for the `init_state` it returned: the step was 99 % off."""
    pytest.importorskip("torch")
    pytest.importorskip("cholespy")
    from nnwarp.sim.nnwarp_torch import TorchNNWarpSimulator

    mesh, anchors, net, f, a0 = bent
    torch_sim = TorchNNWarpSimulator.create(mesh, anchors, net, "cpu", young=300.0)
    s0 = torch_sim.init_state()
    s0.aux["u_linear"][:] = a0
    got = torch_sim.step(s0, f)
    want = TorchNNWarpSimulator.create(mesh, anchors, net, "cpu", young=300.0).step(_start(a0), f)
    np.testing.assert_allclose(got.u, want.u, rtol=0, atol=1e-9 * np.abs(want.u).max())


def test_the_torch_path_refuses_what_it_would_drop(bent):
    pytest.importorskip("torch")
    pytest.importorskip("cholespy")
    from nnwarp.mesh.anchors import constraint_nodes
    from nnwarp.sim.nnwarp_torch import TorchNNWarpSimulator
    from nnwarp.sim.prescribed import Motion, Prescribed
    from nnwarp.sim.registry import build
    from nnwarp.sim.setup import Body, Setup
    from nnwarp.sim.simulator import BuildOptions

    mesh, anchors, net, _, _ = bent
    end = constraint_nodes(mesh, "x < -2.999")
    twist = Motion(axis=(1, 0, 0), angle=np.radians(30.0), center=(-3, 0, 0), ramp=0.1)
    body = Body(mesh, anchors, young=5e3, prescribed=(Prescribed(end, twist),))
    moving = build("nnwarp", Setup(body), BuildOptions(dynamics_fix="none"))
    with pytest.raises(ParameterError, match="does not move prescribed displacements"):
        TorchNNWarpSimulator(moving, "cpu")
    refined = build(
        "nnwarp", Setup(Body(mesh, anchors)), BuildOptions(refine=3, dynamics_fix="none")
    )
    with pytest.raises(ParameterError, match="the torch step is not refined"):
        TorchNNWarpSimulator(refined, "cpu")


def test_a_boolean_anchor_mask_is_the_nodes_it_marks(bent):
    """WarpFrame cast a mask to int64: its anchors were nodes 0 and 1."""
    mesh, anchors, _, _, _ = bent
    mask = np.zeros(mesh.n_nodes, dtype=bool)
    mask[anchors] = True
    by_mask, by_nodes = WarpFrame(mesh, mask), WarpFrame(mesh, anchors)
    np.testing.assert_array_equal(by_mask.anchors, np.sort(anchors))
    np.testing.assert_array_equal(by_mask.cache.geodesic, by_nodes.cache.geodesic)


@pytest.mark.parametrize("perp", [1e-9, 1e-11, 3e-12])
def test_the_alignment_is_a_rotation_when_the_curl_is_nearly_along_the_pose(perp):
    """w_perp = w - (w.d) d cancelled: Q was off orthonormal by up to 1.5e-4."""
    rng = np.random.default_rng(1)
    a = rng.normal(size=(500, 3))
    a *= 0.2 / np.linalg.norm(a, axis=1)[:, None]
    p = rng.normal(size=(500, 3))
    p -= np.einsum("ni,ni->n", p, a)[:, None] * a / 0.04
    p /= np.linalg.norm(p, axis=1)[:, None]
    w = 2.5 * a + perp * 0.5 * p
    Q = alignment_rotations(a, w)
    assert np.abs(np.einsum("nji,njk->nik", Q, Q) - np.eye(3)).max() < 1e-13
    assert np.abs(np.linalg.det(Q) - 1.0).max() < 1e-13


@pytest.mark.parametrize(
    "bad", [["a"] * 7, {"x": 1}, [[0, 1], [2]] + [0] * 5, [0.0] * 6, [1.0] * 7]
)
def test_a_net_whose_coverage_is_malformed_is_refused_by_name(bent, tmp_path, bad):
    _, _, net, _, _ = bent
    meta = {**net.metadata, "feature_min": bad}
    m = MLP(
        weights=net.weights, biases=net.biases, x_mean=net.x_mean, x_std=net.x_std,
        y_mean=net.y_mean, y_std=net.y_std, activation=net.activation, metadata=meta,
    )  # fmt: skip
    path = tmp_path / "bad.npz"
    save_net(path, m)
    with pytest.raises(NetFileError, match=r"bad\.npz: the net's metadata feature_min"):
        load_net(path)
    mesh, anchors, _, _, _ = bent
    with pytest.raises(ParameterError, match="feature_min / feature_max"):
        NNWarpSimulator(mesh, anchors, m, young=300.0)

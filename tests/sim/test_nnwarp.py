"""NNWarp runtime: zero net is the linear step, equivariance, a trained net beats linear."""

from __future__ import annotations

import gc
import weakref

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import random_net
from nnwarp.errors import ParameterError
from nnwarp.fem.loads import Gravity
from nnwarp.mesh.anchors import anchors_where
from nnwarp.mesh.generate import box_beam
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.sim.integrators import ImplicitEuler
from nnwarp.sim.linear import LinearSimulator
from nnwarp.sim.nnwarp import NNWarpSimulator


@pytest.fixture(scope="module")
def beam():
    mesh = box_beam(size=(6.0, 1.0, 1.0), resolution=(12, 2, 2))
    return mesh, anchors_where(mesh, "x > 2.9")


def run(sim, forces, steps=5):
    state = sim.init_state()
    for _ in range(steps):
        state = sim.step(state, forces)
    return state


def test_zero_net_gives_the_force_rotated_linear_step(beam):
    mesh, anchors = beam
    kw = dict(young=1e3, poisson=0.3, integrator=ImplicitEuler(0.02), rayleigh=(0.1, 0.01))
    nn = NNWarpSimulator(mesh, anchors, random_net(0, zero_output=True), **kw)
    lin = LinearSimulator(mesh, anchors, force_rotation=nn._rotate_forces, **kw)
    f = Gravity(density=5.0).nodal_forces(mesh.X, lin.body.node_volume)
    a, b = run(nn, f), run(lin, f)
    np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-12 * np.abs(b.u).max())
    assert np.abs(b.u).max() > 1e-3


def test_a_dropped_simulator_is_freed_at_once_and_its_linear_model_says_so(beam):
    """No reference cycle through the linear model's force rotation: with the cyclic
    garbage collector off, dropping the last reference frees the simulator (its factor
    and caches); its orphaned linear model then names the problem when it steps."""
    mesh, anchors = beam
    kw = dict(young=1e3, poisson=0.3, integrator=ImplicitEuler(0.02))
    gc.collect()
    gc.disable()
    try:
        nn = NNWarpSimulator(mesh, anchors, random_net(0), **kw)
        f = Gravity().nodal_forces(mesh.X, mesh.node_volumes)
        run(nn, f, steps=2)
        linear, alive = nn.linear, weakref.ref(nn)
        del nn
        assert alive() is None
    finally:
        gc.enable()
    with pytest.raises(ParameterError, match="NNWarp simulator that owns this linear model"):
        linear.step(linear.init_state(), f)


def test_rotating_the_whole_problem_rotates_the_result(beam):
    mesh, anchors = beam
    R = Rotation.from_rotvec([0.3, -0.7, 0.4]).as_matrix()
    turned = TetMesh(mesh.X @ R.T + np.array([1.0, 2.0, -0.5]), mesh.tets)
    net = random_net(1)
    kw = dict(young=1e3, poisson=0.35, integrator=ImplicitEuler(0.02))
    g = np.array([0.0, -9.81, 0.0])
    a = NNWarpSimulator(mesh, anchors, net, field=Gravity(tuple(g)), **kw)
    b = NNWarpSimulator(turned, anchors, net, field=Gravity(tuple(R @ g)), **kw)
    fa = Gravity(tuple(g)).nodal_forces(mesh.X, a.linear.body.node_volume)
    fb = Gravity(tuple(R @ g)).nodal_forces(turned.X, b.linear.body.node_volume)
    ua, ub = run(a, fa).u, run(b, fb).u
    correction_a = ua - a.linear_state(run(a, fa)).u
    assert np.abs(correction_a).max() > 1e-4  # the net really corrects
    # nodes where a ~ 0 (anchors) have an arbitrary aligned frame but a zero displacement
    np.testing.assert_allclose(ub, ua @ R.T, atol=1e-8 * np.abs(ua).max())


@pytest.mark.slow  # over 8 s on 2 cores; `make test-all` runs it
def test_trained_net_beats_linear_on_its_validation_fields(tmp_path):
    torch = pytest.importorskip("torch")
    torch.set_num_threads(1)
    from nnwarp.data.dataset import Dataset, GenerationConfig
    from nnwarp.data.fields import FieldSpec
    from nnwarp.data.poses import PoseConfig, field_poses
    from nnwarp.data.runner import generate_dataset, load_training_mesh
    from nnwarp.data.training import train_dataset
    from nnwarp.nn.train import TrainConfig
    from nnwarp.nn.warp import WarpFrame

    config = GenerationConfig(
        poses=60,
        pose=PoseConfig(steps=6),
        fields_per_shard=5,
        val_fraction=0.2,
        test_fraction=0.1,
        seed=1,
    )
    generate_dataset(config, tmp_path / "ds", progress=False)
    mlp, history = train_dataset(
        tmp_path / "ds",
        tmp_path / "net.npz",
        TrainConfig(epochs=15, batch_size=256, lr=3e-3, seed=0),
        progress=False,
    )
    assert (tmp_path / "net.png").stat().st_size > 0
    assert history["train_mse"][-1] < 0.5 * history["train_mse"][0]
    data = Dataset(tmp_path / "ds")
    mesh, anchors = load_training_mesh(config)
    frame = WarpFrame(mesh, anchors)
    lin_err, nn_err = [], []
    for fid in data.manifest["splits"]["val"]:
        spec = FieldSpec(**data.manifest["fields"][fid])
        fp = field_poses(mesh, anchors, spec, config.pose, frame, keep_poses=True)
        static = frame.static(spec.field(1.0), spec.poisson)
        for a, u in zip(fp.linear, fp.nonlinear, strict=True):
            x, Q = frame.inputs(a, static)
            y = frame.correction(mlp, x)
            warped = frame.warp(Q, a, y)
            warped[anchors] = 0.0
            lin_err.append(np.linalg.norm(a - u) / np.linalg.norm(u))
            nn_err.append(np.linalg.norm(warped - u) / np.linalg.norm(u))
    # measured: 0.29 against 0.56 (10 fields of 6 poses, 15 epochs)
    assert np.mean(nn_err) < 0.7 * np.mean(lin_err), (np.mean(nn_err), np.mean(lin_err))
    assert np.median(nn_err) < 0.5 * np.median(lin_err)

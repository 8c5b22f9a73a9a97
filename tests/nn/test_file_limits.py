"""Net files and checkpoints that are tampered with (found by a defect hunt): counts and
sizes checked before anything is built or unpacked, folded weights that overflow, a
material's alias, checkpoints of the wrong shape; export writers' inputs."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from test_netfile import arrays_of, make_mlp, write_variant

from nnwarp.errors import NetFileError, ParameterError
from nnwarp.nn import netfile
from nnwarp.nn.netfile import load_net, save_net


@pytest.fixture
def saved(tmp_path: Path) -> Path:
    return save_net(tmp_path / "net.npz", make_mlp())


def test_a_huge_layer_count_is_refused_at_once(saved, tmp_path) -> None:
    """n_layers = 1e7 listed 2e7 missing names: 78 s and 3.2 GiB."""
    arrays = arrays_of(saved)
    arrays["n_layers"] = np.array(10**12)
    t0 = time.perf_counter()
    with pytest.raises(NetFileError, match=r"missing arrays \['W3', 'W4', 'b3', 'b4'\], \.\.\."):
        load_net(write_variant(tmp_path, "layers.npz", arrays))
    assert time.perf_counter() - t0 < 1.0


def test_names_and_size_are_checked_before_unpacking(saved, tmp_path, monkeypatch) -> None:
    """A 1.5 MiB file unpacked 1.6 GiB before its extra array's name was read."""
    arrays = arrays_of(saved)
    arrays["evil"] = np.zeros(10)
    with pytest.raises(NetFileError, match=r"unexpected arrays \['evil'\]; not an nnwarp"):
        load_net(write_variant(tmp_path, "named.npz", arrays))
    monkeypatch.setattr(netfile, "MAX_ARCHIVE_BYTES", 1000)
    with pytest.raises(NetFileError, match="MiB unpacked, more than"):
        load_net(saved)


def test_a_net_whose_folded_weights_overflow_is_refused(saved, tmp_path) -> None:
    """x_std = 1e-320 folded to inf: the net loaded and output NaN."""
    arrays = arrays_of(saved)
    arrays["x_std"] = arrays["x_std"].copy()
    arrays["x_std"][0] = 1e-320
    with pytest.raises(NetFileError, match="folded into the layers overflows"):
        load_net(write_variant(tmp_path, "tiny.npz", arrays))


def test_a_materials_alias_is_its_name(saved) -> None:
    """'corot' for a corotational net read 'network is for material corotational, not
    corot'."""
    assert load_net(saved, expect_material="NeoHookean").metadata["material"] == "neo-hookean"
    with pytest.raises(NetFileError, match="not 'stvk'"):
        load_net(saved, expect_material="stvk")


def test_a_checkpoint_of_the_wrong_shapes_is_refused(tmp_path) -> None:
    """A (1,7) W0 was broadcast to every row and resumed; a NaN read as a divergence."""
    pytest.importorskip("torch")
    from nnwarp.nn.train import TrainConfig, train_mlp

    rng = np.random.default_rng(0)
    x, xv = rng.random((200, 7)), rng.random((50, 7))
    y, yv = np.sin(x[:, :3]), np.sin(xv[:, :3])
    checkpoint = tmp_path / "r.checkpoint.npz"
    config = TrainConfig(hidden=(4,), epochs=1, batch_size=64)
    train_mlp(x, y, xv, yv, config, progress=False, checkpoint=checkpoint)
    good = dict(np.load(checkpoint))
    longer = TrainConfig(hidden=(4,), epochs=2, batch_size=64)
    for key, value, said in (
        ("param0", good["param0"][:1], r"'param0' has shape \(1, 7\), not \(4, 7\)"),
        ("param0", np.full_like(good["param0"], np.nan), "'param0' has values not finite"),
        ("adam0_exp_avg", np.array(0.0), r"'adam0_exp_avg' has shape \(\), not \(4, 7\)"),
        ("epoch", np.array(-1), "epoch -1 is negative"),
    ):
        np.savez(checkpoint, **{**good, key: value})
        with pytest.raises(ParameterError, match=said):
            train_mlp(x, y, xv, yv, longer, progress=False, checkpoint=checkpoint)


def test_export_writers_refuse_what_they_cannot_write(tmp_path) -> None:
    """An OBJ got 'v nan' lines; a .glb's JSON a NaN and a triangle of a vertex not
    there."""
    from nnwarp.mesh.generate import box_beam
    from nnwarp.render.export import write_gltf_animation
    from nnwarp.sim.recording import write_surface_obj

    mesh = box_beam(resolution=(2, 1, 1))
    bad = np.full((mesh.n_nodes, 3), np.nan)
    with pytest.raises(ParameterError, match="displacement must be finite"):
        write_surface_obj(tmp_path / "a.obj", mesh, bad)
    frames = [np.zeros((mesh.n_nodes, 3))]
    plane = ("plane", np.eye(3), np.array([[0, 1, 7]]))
    with pytest.raises(ParameterError, match="triangles of its 3 vertices"):
        write_gltf_animation(tmp_path / "a.glb", mesh, frames, [0.0], statics=[plane])
    nan_plane = ("plane", np.full((3, 3), np.nan), np.array([[0, 1, 2]]))
    with pytest.raises(ParameterError, match="finite"):
        write_gltf_animation(tmp_path / "a.glb", mesh, frames, [0.0], statics=[nan_plane])


def test_an_unknown_output_scaling_is_refused(tmp_path) -> None:
    """'Relative' was taken as absolute: outputs off by the scale factor."""
    mlp = make_mlp({"material": "neo-hookean", "output_scaling": "Relative"})
    path = save_net(tmp_path / "scaled.npz", mlp)
    with pytest.raises(NetFileError, match="output_scaling is 'Relative'"):
        load_net(path)

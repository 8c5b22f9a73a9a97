"""Results out: the surface as an OBJ sequence and as an animated binary glTF."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest

from nnwarp.cli import main
from nnwarp.errors import ParameterError
from nnwarp.mesh.generate import box_beam
from nnwarp.render.export import (
    export_series,
    parse_formats,
    surface_arrays,
    write_gltf_animation,
    write_obj_sequence,
)
from nnwarp.sim.recording import FrameWriter


def read_glb(path: Path) -> tuple[dict, bytes]:
    """(JSON document, binary chunk) of a .glb, checking the container."""
    data = path.read_bytes()
    magic, version, total = struct.unpack("<4sII", data[:12])
    assert (magic, version, total) == (b"glTF", 2, len(data))
    n_json, kind = struct.unpack("<I4s", data[12:20])
    assert kind == b"JSON" and n_json % 4 == 0
    doc = json.loads(data[20 : 20 + n_json])
    n_bin, kind = struct.unpack("<I4s", data[20 + n_json : 28 + n_json])
    assert kind == b"BIN\0" and n_bin == doc["buffers"][0]["byteLength"]
    return doc, data[28 + n_json : 28 + n_json + n_bin]


def accessor(doc: dict, blob: bytes, index: int) -> np.ndarray:
    """An accessor's values, a sparse one's (glTF 2.0, 3.6.2.3) laid over its zeros."""
    acc = doc["accessors"][index]
    dtypes = {5126: np.float32, 5125: np.uint32}
    dtype = dtypes[acc["componentType"]]
    width = {"SCALAR": 1, "VEC3": 3}[acc["type"]]

    def read(view_index: int, kind, count: int) -> np.ndarray:
        return np.frombuffer(blob, kind, count, doc["bufferViews"][view_index]["byteOffset"])

    if "bufferView" in acc:
        raw = read(acc["bufferView"], dtype, acc["count"] * width).copy()
    else:
        raw = np.zeros(acc["count"] * width, dtype)
    sparse = acc.get("sparse")
    if sparse is not None:
        where = read(
            sparse["indices"]["bufferView"],
            dtypes[sparse["indices"]["componentType"]],
            sparse["count"],
        )
        assert np.all(np.diff(where.astype(np.int64)) > 0)  # strictly increasing
        raw.reshape(acc["count"], width)[where] = read(
            sparse["values"]["bufferView"], dtype, sparse["count"] * width
        ).reshape(-1, width)
    return raw.reshape(acc["count"], width) if width > 1 else raw


@pytest.fixture(scope="module")
def beam_frames():
    """A 2 x 1 x 1 beam and 4 frames of the field u_k = (0, 0, 0.05 k x^2)."""
    mesh = box_beam(size=(2.0, 1.0, 1.0), resolution=(4, 2, 2), name="beam")
    frames = [np.c_[np.zeros((mesh.n_nodes, 2)), 0.05 * k * mesh.X[:, 0] ** 2] for k in range(4)]
    return mesh, frames, [0.0, 0.01, 0.02, 0.03]


def test_gltf_holds_one_morph_target_and_keyframe_per_frame(beam_frames, tmp_path) -> None:
    mesh, frames, times = beam_frames
    path = write_gltf_animation(tmp_path / "beam.glb", mesh, frames, times)
    doc, blob = read_glb(path)
    used, faces = surface_arrays(mesh)
    assert (len(used), len(faces)) == (42, 80)  # 45 nodes less 3 inside; 40 quads
    prim = doc["meshes"][0]["primitives"][0]
    rest = accessor(doc, blob, prim["attributes"]["POSITION"])
    assert np.allclose(rest, mesh.X[used], atol=1e-6)
    tris = accessor(doc, blob, prim["indices"]).reshape(-1, 3)
    assert np.array_equal(tris, faces)
    assert len(prim["targets"]) == 4
    for k, target in enumerate(prim["targets"]):
        assert np.allclose(accessor(doc, blob, target["POSITION"]), frames[k][used], atol=1e-6)
    (anim,) = doc["animations"]
    assert anim["channels"][0]["target"] == {"node": 0, "path": "weights"}
    sampler = anim["samplers"][0]
    assert np.allclose(accessor(doc, blob, sampler["input"]), times)
    weights = accessor(doc, blob, sampler["output"]).reshape(4, 4)
    assert np.array_equal(weights, np.eye(4))  # frame k shows exactly target k at t_k
    # stored sparse: k values, not k^2 (36 MB of a 52 MB file at 3,000 frames)
    stored = doc["accessors"][sampler["output"]]
    assert "bufferView" not in stored and stored["sparse"]["count"] == 4
    assert doc["accessors"][sampler["input"]]["max"] == [pytest.approx(0.03)]


def test_obj_sequence_has_the_deformed_surface_of_each_frame(beam_frames, tmp_path) -> None:
    mesh, frames, _ = beam_frames
    paths = write_obj_sequence(tmp_path, "beam", mesh, frames)
    assert [p.name for p in paths] == [f"beam_{k:05d}.obj" for k in range(4)]
    used, faces = surface_arrays(mesh)
    for k, p in enumerate(paths):
        lines = p.read_text().splitlines()
        v = np.array([ln.split()[1:] for ln in lines if ln.startswith("v ")], dtype=float)
        f = np.array([ln.split()[1:] for ln in lines if ln.startswith("f ")], dtype=int) - 1
        assert np.allclose(v, (mesh.X + frames[k])[used], atol=1e-8)
        assert np.array_equal(f, faces)


def test_export_series_reads_the_written_frames(beam_frames, tmp_path) -> None:
    mesh, frames, times = beam_frames
    writer = FrameWriter(mesh, tmp_path, name="run")
    for t, u in zip(times, frames, strict=True):
        writer.write(t, u)
    written = export_series(writer.pvd_path, ["obj,gltf"])
    assert [p.name for p in written] == [*(f"run_{k:05d}.obj" for k in range(4)), "run.glb"]
    doc, _ = read_glb(tmp_path / "run.glb")
    assert len(doc["meshes"][0]["primitives"][0]["targets"]) == 4


def test_bad_export_requests(beam_frames, tmp_path) -> None:
    mesh, frames, _ = beam_frames
    with pytest.raises(ParameterError, match="'fbx': expected one of obj, gltf"):
        parse_formats("obj,fbx")
    with pytest.raises(ParameterError, match="strictly increasing"):
        write_gltf_animation(tmp_path / "a.glb", mesh, frames[:2], [0.0, 0.0])
    with pytest.raises(ParameterError, match=r"frame 1 has shape \(3, 3\)"):
        write_gltf_animation(tmp_path / "a.glb", mesh, [frames[0], np.zeros((3, 3))], [0, 1])


def test_cli_simulate_exports_obj_and_gltf(tmp_path, capsys) -> None:
    out = tmp_path / "run"
    args = ["simulate", "--frames", "3", "--out", str(out), "--quiet", "--export", "obj,gltf"]
    assert main(args) == 0
    said = capsys.readouterr().out
    assert "frame_*.obj (3 frames)" in said and "frame.glb" in said
    assert len(list(out.glob("frame_*.obj"))) == len(list(out.glob("frame_*.vtu"))) == 3
    doc, _ = read_glb(out / "frame.glb")
    assert len(doc["meshes"][0]["primitives"][0]["targets"]) == 3
    with pytest.raises(SystemExit):
        main(["simulate", "--frames", "1", "--out", str(out), "--export", "fbx"])


def test_simulate_exports_the_scene_colliders_once(tmp_path, capsys):
    scene = tmp_path / "scene.toml"
    scene.write_text(
        "[mesh]\ngenerator = 'beam'\nresolution = [6, 1, 1]\n"
        "[[colliders]]\ntype = 'plane'\npoint = [0.0, -1.3, 0.0]\nnormal = [0.0, 1.0, 0.0]\n"
        "[[colliders]]\ntype = 'sphere'\ncenter = [-2.0, -2.0, 0.0]\nradius = 1.0\n"
    )
    out = tmp_path / "run"
    args = [str(scene), "--frames", "2", "--out", str(out), "--quiet", "--export", "obj,gltf"]
    assert main(["simulate", *args]) == 0
    said = capsys.readouterr().out
    assert "frame_*.obj (2 frames)" in said and "frame_colliders.obj" in said
    text = (out / "frame_colliders.obj").read_text()
    assert text.count("o collider_") == 2
    n_v = sum(line.startswith("v ") for line in text.splitlines())
    assert n_v == 4 + (2 + 15 * 32)  # the quad, and the 16-ring sphere
    doc, blob = read_glb(out / "frame.glb")
    assert [m["name"] for m in doc["meshes"][1:]] == ["collider_1", "collider_2"]
    assert doc["scenes"][0]["nodes"] == [0, 1, 2]
    quad = accessor(doc, blob, doc["meshes"][1]["primitives"][0]["attributes"]["POSITION"])
    np.testing.assert_allclose(quad[:, 1], -1.3, rtol=1e-6)
    assert "targets" not in doc["meshes"][2]["primitives"][0]  # unanimated


def test_a_rerun_without_colliders_removes_the_old_colliders_obj(tmp_path, capsys):
    scene = tmp_path / "scene.toml"
    scene.write_text(
        "[mesh]\ngenerator = 'beam'\nresolution = [6, 1, 1]\n"
        "[[colliders]]\ntype = 'plane'\npoint = [0.0, -1.3, 0.0]\nnormal = [0.0, 1.0, 0.0]\n"
    )
    out = tmp_path / "run"
    args = ["--frames", "1", "--out", str(out), "--quiet", "--export", "obj"]
    assert main(["simulate", str(scene), *args]) == 0
    assert (out / "frame_colliders.obj").is_file()
    (out / "notes_colliders.obj").write_text("mine")
    assert main(["simulate", *args]) == 0  # the same series, now without a collider
    assert sorted(p.name for p in out.iterdir()) == [
        "frame.pvd",
        "frame_00000.obj",
        "frame_00000.vtu",
        "notes_colliders.obj",
    ]


def test_gltf_times_are_checked_as_stored_and_its_frame_count_bounded(tmp_path, monkeypatch):
    """Times 1000 and 1000.00001 passed the float64 check and were stored as one float32
    time, and a negative first time was written (glTF needs times >= 0, strictly
    increasing); 65,537 frames wrapped the k x k weights' uint32 sparse indices."""
    import nnwarp.render.export as export

    mesh = box_beam(resolution=(1, 1, 1))
    frames = [np.zeros((mesh.n_nodes, 3))] * 2
    for times in ([1000.0, 1000.00001], [-1.0, 0.0]):
        with pytest.raises(ParameterError, match="strictly increasing in float32"):
            write_gltf_animation(tmp_path / "t.glb", mesh, frames, times)
    monkeypatch.setattr(export, "MAX_GLTF_FRAMES", 1)
    with pytest.raises(ParameterError, match="more than one glTF animation holds"):
        write_gltf_animation(tmp_path / "t.glb", mesh, frames, [0.0, 1.0])

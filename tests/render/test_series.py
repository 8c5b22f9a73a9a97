"""Reading written frames back (PVD / VTU) for `nnwarp render`."""

from __future__ import annotations

import numpy as np
import pytest

from nnwarp.errors import MeshFileError, ParameterError
from nnwarp.mesh.generate import box_beam
from nnwarp.render.series import pvd_entries, read_series, render_series
from nnwarp.sim.recording import FrameWriter


@pytest.fixture()
def written(tmp_path):
    mesh = box_beam(resolution=(4, 1, 1))
    writer = FrameWriter(mesh, tmp_path / "run", name="beam")
    us = [np.full((mesh.n_nodes, 3), 0.01 * k) for k in range(3)]
    for k, u in enumerate(us):
        writer.write(0.1 * k, u)
    return mesh, us, writer.pvd_path


def test_read_series_recovers_rest_mesh_and_frames(written):
    mesh, us, pvd = written
    rest, frames, times = read_series(pvd)
    assert np.allclose(rest.X, mesh.X)
    assert np.array_equal(rest.tets, mesh.tets)
    assert len(frames) == 3 and np.allclose(frames[-1], us[-1])
    assert times == pytest.approx([0.0, 0.1, 0.2])
    one, frames1, _ = read_series(pvd.parent / "beam_00002.vtu")
    assert np.allclose(one.X, mesh.X) and np.allclose(frames1[0], us[2])


def test_errors_name_the_file(written, tmp_path):
    _, _, pvd = written
    with pytest.raises(MeshFileError, match="no point field 'nope'"):
        read_series(pvd, field="nope")
    bad = tmp_path / "bad.pvd"
    bad.write_text("<VTKFile><Collection></Collection></VTKFile>")
    with pytest.raises(MeshFileError, match="bad.pvd: the PVD index lists no DataSet"):
        pvd_entries(bad)
    with pytest.raises(ParameterError, match=r"\.png, \.gif or \.mp4"):
        render_series(pvd, tmp_path / "x.jpg")


def test_another_displacement_field_is_drawn_at_its_own_pose(tmp_path):
    """A frame's points are its "displacement" pose: the rest mesh is the points less
    that field, whichever field is drawn (NNWarp's "linear_displacement" showed the
    warped pose, 0.023 off on the beam); a series of two bodies' frames is refused."""
    mesh = box_beam(resolution=(4, 1, 1))
    writer = FrameWriter(mesh, tmp_path / "run", name="beam")
    rng = np.random.default_rng(3)
    warped = [0.05 * rng.standard_normal((mesh.n_nodes, 3)) for _ in range(3)]
    linear = [0.5 * u for u in warped]
    for k, (u, a) in enumerate(zip(warped, linear, strict=True)):
        writer.write(0.1 * k, u, linear_displacement=a)
    rest, frames, _ = read_series(writer.pvd_path, field="linear_displacement")
    np.testing.assert_allclose(rest.X, mesh.X, atol=1e-12)
    for a, shown in zip(linear, frames, strict=True):
        np.testing.assert_allclose(shown, a, atol=1e-12)
    one, (shown,), _ = read_series(writer.pvd_path.parent / "beam_00001.vtu", "linear_displacement")
    np.testing.assert_allclose(one.X + shown, mesh.X + linear[1], atol=1e-12)
    other = FrameWriter(box_beam(size=(2.0, 1.0, 1.0), resolution=(4, 1, 1)), tmp_path / "run")
    other.write(0.0, warped[0])
    pvd = writer.pvd_path.read_text().replace("beam_00002.vtu", "frame_00000.vtu")
    (tmp_path / "run" / "mixed.pvd").write_text(pvd)
    with pytest.raises(MeshFileError, match="rest positions .* differ from the first frame"):
        read_series(tmp_path / "run" / "mixed.pvd")


def test_a_long_series_is_thinned_for_a_movie_ending_with_its_last_frame(tmp_path, monkeypatch):
    """render held every frame of a series in memory (3,000 frames: 3.6 GB); a GIF or MP4
    now draws at most MOVIE_FRAMES, every k-th and the last, at the real speed (fps from
    the frames drawn)."""
    import nnwarp.render.offscreen as offscreen
    from nnwarp.render.series import MOVIE_FRAMES

    mesh = box_beam(resolution=(4, 1, 1))
    writer = FrameWriter(mesh, tmp_path / "run", name="beam")
    n = 2 * MOVIE_FRAMES + 50
    for k in range(n):
        writer.write(0.02 * (k + 1), np.full((mesh.n_nodes, 3), 1e-3 * k))
    _, frames, times = read_series(writer.pvd_path, every=3)
    assert times[-1] == pytest.approx(0.02 * n) and len(frames) == int(np.ceil(n / 3))
    assert np.diff(times) == pytest.approx(0.06)
    drawn = {}

    def render_gif(mesh, us, out, fps, title):
        drawn.update(frames=len(us), fps=fps)
        return out

    monkeypatch.setattr(offscreen, "render_gif", render_gif)
    render_series(writer.pvd_path, tmp_path / "a.gif")
    assert drawn["frames"] <= MOVIE_FRAMES and drawn["fps"] == pytest.approx(50 / 3)


def test_a_float32_series_of_a_small_body_far_from_the_origin_is_one_series(tmp_path):
    """float32 rounds at about 1e-7 of the coordinates: a unit tet at x = 100 stored in
    float32 (as ParaView writes VTU) was refused as "not one body's series" (3e-6 of its
    size); the tolerance takes the coordinates' scale too."""
    import meshio

    from nnwarp.mesh.tetmesh import TetMesh

    X = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]) + [100.0, 0, 0]
    writer = FrameWriter(TetMesh(X, np.array([[0, 1, 2, 3]]), name="b"), tmp_path, name="b")
    rng = np.random.default_rng(0)
    for k in range(3):
        writer.write(0.1 * (k + 1), 0.3 * rng.standard_normal((4, 3)))
    for k in range(3):
        path = tmp_path / f"b_{k:05d}.vtu"
        m = meshio.read(path)
        m.points = m.points.astype(np.float32)
        m.point_data = {n: v.astype(np.float32) for n, v in m.point_data.items()}
        meshio.write(path, m)
    _, frames, times = read_series(writer.pvd_path)
    assert len(frames) == 3 and times == pytest.approx([0.1, 0.2, 0.3])

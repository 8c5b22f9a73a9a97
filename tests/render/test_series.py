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

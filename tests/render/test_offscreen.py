"""Offscreen pyvista renders: non-empty, pose-dependent, shared camera, GIF frames."""

from __future__ import annotations

import sys

import numpy as np
import pytest

pytest.importorskip("pyvista")
iio = pytest.importorskip("imageio.v3")

from nnwarp.errors import ParameterError, RenderError  # noqa: E402
from nnwarp.mesh.generate import box_beam  # noqa: E402
from nnwarp.render.offscreen import (  # noqa: E402
    color_range,
    fixed_camera,
    render_gif,
    render_png,
    render_side_by_side,
)

SIZE = (160, 120)


@pytest.fixture(scope="module")
def beam():
    mesh = box_beam(resolution=(8, 2, 2))
    u = np.zeros((mesh.n_nodes, 3))
    u[:, 1] = -0.08 * (mesh.X[:, 0] - 3.0) ** 2  # a sag, zero at the x = 3 end
    return mesh, u


def test_png_is_nonempty_and_depends_on_the_pose(beam, tmp_path):
    mesh, u = beam
    rest = render_png(mesh, np.zeros_like(u), tmp_path / "rest.png", window_size=SIZE)
    bent = render_png(mesh, u, tmp_path / "bent.png", window_size=SIZE)
    a, b = iio.imread(rest), iio.imread(bent)
    assert a.shape[:2] == (SIZE[1], SIZE[0]) == b.shape[:2]
    assert a.std() > 1.0  # not a blank frame
    assert np.abs(a.astype(int) - b.astype(int)).mean() > 1.0
    assert not list(tmp_path.glob(".*"))  # atomic: no temporary file left


def test_camera_comes_from_the_rest_mesh(beam, tmp_path):
    mesh, u = beam
    cam = fixed_camera(mesh)
    assert np.allclose(cam[1], mesh.bounding_sphere[0])
    # Given the same camera and colour range, one pose renders identically twice.
    kw = dict(window_size=SIZE, clim=(0.0, 2.0), camera=cam)
    p1 = render_png(mesh, u, tmp_path / "a.png", **kw)
    p2 = render_png(mesh, u, tmp_path / "b.png", **kw)
    assert np.array_equal(iio.imread(p1), iio.imread(p2))


def test_color_range():
    assert color_range([np.array([0.5, 2.0]), np.array([1.0, 3.0])]) == (0.0, 3.0)
    assert color_range([np.zeros(4)]) == (0.0, 1.0)
    assert color_range([np.array([-1.0, 1.0])]) == (-1.0, 1.0)


def test_gif_has_every_frame(beam, tmp_path):
    mesh, u = beam
    frames = [u * k / 3 for k in range(4)]
    path = render_gif(mesh, frames, tmp_path / "a.gif", fps=10, window_size=SIZE)
    images = iio.imread(path, index=None)
    assert images.shape[0] == 4 > 1
    assert np.abs(images[0].astype(int) - images[-1].astype(int)).mean() > 0.5


def test_mp4_animation(beam, tmp_path):
    pytest.importorskip("imageio_ffmpeg")
    mesh, u = beam
    frames = [u * k / 3 for k in range(4)]
    path = render_gif(mesh, frames, tmp_path / "a.mp4", fps=10, window_size=SIZE)
    assert path.suffix == ".mp4" and path.stat().st_size > 1000
    assert sum(1 for _ in iio.imiter(path)) >= 4


def test_an_mp4_without_its_writer_names_the_extra(beam, tmp_path, monkeypatch):
    """imageio's "Could not find a backend" traceback came after the frames were drawn."""
    import importlib.util

    from nnwarp.errors import RenderError

    mesh, u = beam
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda n, *a: None if n == "imageio_ffmpeg" else real(n, *a)
    )
    with pytest.raises(RenderError, match="an .mp4 needs imageio-ffmpeg"):
        render_gif(mesh, [u], tmp_path / "a.mp4", fps=10, window_size=SIZE)
    assert not (tmp_path / "a.mp4").exists()


def test_side_by_side_with_reference(beam, tmp_path):
    mesh, u = beam
    path = render_side_by_side(
        mesh,
        {"full FEM": u, "NNWarp": 0.9 * u, "linear": 0.5 * u},
        tmp_path / "sbs.png",
        reference="full FEM",
        window_size=SIZE,
    )
    img = iio.imread(path)
    assert img.shape[:2] == (SIZE[1], 3 * SIZE[0])
    with pytest.raises(ParameterError, match="reference 'nope'"):
        render_side_by_side(mesh, {"a": u}, tmp_path / "x.png", reference="nope")


def test_bad_input_names_the_argument(beam, tmp_path):
    mesh, u = beam
    with pytest.raises(ParameterError, match=r"u must have shape"):
        render_png(mesh, u[:-1], tmp_path / "x.png")
    with pytest.raises(ParameterError, match="scalars"):
        render_png(mesh, u, tmp_path / "x.png", scalars=np.ones(3))


def test_missing_pyvista_names_the_extra(beam, tmp_path, monkeypatch):
    mesh, u = beam
    monkeypatch.setitem(sys.modules, "pyvista", None)
    with pytest.raises(RenderError, match=r"nnwarp\[render\]"):
        render_png(mesh, u, tmp_path / "x.png")


def test_obstacles_are_drawn_beside_the_body(beam, tmp_path):
    """A collider's surface (here a floor quad under the beam) shows in the picture."""
    mesh, u = beam
    V = np.array([[-4.0, -1.0, -2.0], [4.0, -1.0, -2.0], [4.0, -1.0, 2.0], [-4.0, -1.0, 2.0]])
    F = np.array([[0, 2, 1], [0, 3, 2]])
    kw = dict(window_size=SIZE, clim=(0.0, 2.0), camera=fixed_camera(mesh))
    bare = iio.imread(render_png(mesh, u, tmp_path / "a.png", **kw))
    floor = iio.imread(render_png(mesh, u, tmp_path / "b.png", obstacles=[(V, F)], **kw))
    assert np.abs(bare.astype(int) - floor.astype(int)).mean() > 0.5
    with pytest.raises(ParameterError, match="obstacle 0"):
        render_png(mesh, u, tmp_path / "c.png", obstacles=[(V[:, :2], F)], **kw)


def test_a_headless_render_prints_no_x_server_warning(tmp_path):
    """Without a display VTK tried X first and printed "WARN| bad X server connection.
    DISPLAY=" into every headless render (`nnwarp demo` included) before falling back to
    EGL; where libEGL loads it now opens its EGL window directly."""
    import ctypes
    import os
    import subprocess

    try:
        ctypes.CDLL("libEGL.so.1")
    except OSError:
        pytest.skip("no libEGL here: VTK keeps its own order of windows")
    code = (
        "import numpy as np\n"
        "from nnwarp.mesh.generate import box_beam\n"
        "from nnwarp.render.offscreen import render_png\n"
        "m = box_beam(resolution=(2, 1, 1))\n"
        f"render_png(m, np.zeros((m.n_nodes, 3)), {str(tmp_path / 'a.png')!r})\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env.pop("VTK_DEFAULT_OPENGL_WINDOW", None)
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "a.png").stat().st_size > 0
    assert "bad X server connection" not in done.stderr

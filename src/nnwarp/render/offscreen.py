"""Offscreen 3D renders of deformed meshes with pyvista: PNG, GIF, side by side.

Every picture draws the deformed boundary surface (the mesh's boundary faces at X + u),
coloured by a per-node scalar (|u| by default) with a scalar bar. The camera is fixed by
the *rest* mesh's bounding sphere, never by the deformed pose, so frames of one motion,
and the panels of a comparison, share one view and one colour range (`View`); that is
what makes a rest and a deformed picture, or two methods, comparable pixel for pixel.

pyvista (and imageio for GIFs) are imported inside the functions: they belong to the
optional ``render`` extra, ``pip install 'nnwarp[render]'``.
"""

from __future__ import annotations

import ctypes
import importlib.util
import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nnwarp.errors import ParameterError, RenderError
from nnwarp.files import atomic_write_with
from nnwarp.mesh.tetmesh import TetMesh

CameraPosition = tuple[
    tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]
]
"""(position, focal point, view up), pyvista's ``camera_position`` format."""

GIF_MIN_FPS = 1.0 / 655.35
"""The slowest rate a GIF holds: a frame's delay is a 16-bit count of centiseconds."""

VIEW_DIRECTION = (0.35, 0.45, 1.0)
"""Direction from the focal point to the camera: in front (+z), a little right and above."""

VIEW_ANGLE_DEG = 30.0
"""pyvista's default vertical view angle."""


def _pyvista() -> Any:
    try:
        import pyvista
    except ImportError as exc:
        raise RenderError(
            f"3D rendering needs pyvista ({exc}); install the render extra:"
            " pip install 'nnwarp[render]'"
        ) from None
    _headless_window()
    return pyvista


def _headless_window() -> None:
    """Without a display, have VTK open its EGL window directly where libEGL loads: it
    tried X first and printed "WARN| bad X server connection. DISPLAY=" (in colour codes)
    into every headless render, `nnwarp demo` included, before falling back to EGL. A
    ``VTK_DEFAULT_OPENGL_WINDOW`` the user set is kept; without EGL, VTK's own order."""
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return
    try:
        ctypes.CDLL("libEGL.so.1")
    except OSError:
        return
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")


def _gif_writer() -> Any:
    """pyvista, once it and imageio (its GIF writer) are both importable."""
    pv = _pyvista()
    try:
        import imageio  # noqa: F401 - pyvista's GIF writer needs it
    except ImportError:
        raise RenderError(
            "GIF output needs imageio; install the render extra: pip install 'nnwarp[render]'"
        ) from None
    return pv


def check_gif_writer(key: str) -> None:
    """Raise `RenderError`, naming ``key`` (what asked for the GIF, e.g. a scene's
    ``[output] gif``), when pyvista or imageio is missing: a run checks it before its
    first frame, not once the frames are done."""
    try:
        _gif_writer()
    except RenderError as exc:
        raise RenderError(f"{key}: {exc}") from None


def fixed_camera(mesh: TetMesh, margin: float = 1.25) -> CameraPosition:
    """A camera that frames the rest mesh's bounding sphere with room to deform.

    Parameters
    ----------
    mesh : rest mesh.
    margin : the sphere radius is scaled by this factor before framing it, so a pose that
        moves by up to ``(margin - 1) * radius`` stays in view.

    Returns
    -------
    (position (3,), focal point (3,), view up (3,)) as tuples.
    """
    c, r = mesh.bounding_sphere
    d = np.asarray(VIEW_DIRECTION, dtype=np.float64)
    d /= np.linalg.norm(d)
    distance = margin * max(r, 1e-12) / np.tan(np.radians(VIEW_ANGLE_DEG) / 2)
    pos = c + distance * d
    return (
        tuple(float(v) for v in pos),
        tuple(float(v) for v in c),
        (0.0, 1.0, 0.0),
    )


def color_range(scalars: Sequence[np.ndarray]) -> tuple[float, float]:
    """(lo, hi) over several per-node arrays; lo is 0 for non-negative data, and an
    all-constant input gets a unit-wide range so the colour bar stays valid."""
    finite = [np.asarray(s, dtype=np.float64) for s in scalars]
    finite = [s[np.isfinite(s)] for s in finite]
    finite = [s for s in finite if s.size]
    if not finite:
        return 0.0, 1.0
    lo = min(float(s.min()) for s in finite)
    hi = max(float(s.max()) for s in finite)
    lo = 0.0 if lo >= 0 else lo
    if hi - lo <= 1e-300:
        hi = lo + 1.0
    return lo, hi


@dataclass(frozen=True)
class View:
    """What every picture of one scene shares: camera, colour range, label, size.

    Parameters
    ----------
    camera : (position, focal point, view up).
    clim : (lo, hi) colour range.
    label : scalar bar title.
    window_size : (width, height) in pixels.
    """

    camera: CameraPosition
    clim: tuple[float, float]
    label: str
    window_size: tuple[int, int]

    @staticmethod
    def for_scene(
        mesh: TetMesh,
        scalars: Sequence[np.ndarray],
        label: str,
        clim: tuple[float, float] | None = None,
        camera: CameraPosition | None = None,
        window_size: tuple[int, int] = (800, 500),
    ) -> View:
        """The view of a scene: given camera/clim, else `fixed_camera` / `color_range`."""
        w, h = (int(v) for v in window_size)
        if w < 16 or h < 16:
            raise ParameterError(f"window_size must be at least 16 x 16 pixels, got {window_size}")
        if clim is not None:
            lo, hi = (float(v) for v in clim)
            if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
                raise ParameterError(f"clim must be two finite numbers lo < hi, got {clim}")
            clim = (lo, hi)
        return View(
            camera=camera if camera is not None else fixed_camera(mesh),
            clim=clim if clim is not None else color_range(scalars),
            label=label,
            window_size=(w, h),
        )


def _displacement(mesh: TetMesh, u: np.ndarray, what: str) -> np.ndarray:
    a = np.asarray(u, dtype=np.float64)
    if a.shape != (mesh.n_nodes, 3):
        raise ParameterError(f"{what} must have shape ({mesh.n_nodes}, 3), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ParameterError(f"{what} has non-finite values")
    return a


def _node_scalars(mesh: TetMesh, s: np.ndarray, what: str) -> np.ndarray:
    a = np.asarray(s, dtype=np.float64)
    if a.shape != (mesh.n_nodes,):
        raise ParameterError(f"{what} must have shape ({mesh.n_nodes},), got {a.shape}")
    return a


def _surface(pv: Any, mesh: TetMesh, u: np.ndarray, scalars: np.ndarray, label: str) -> Any:
    """The boundary surface at X + u as pyvista PolyData with `scalars` named `label`.

    Interior nodes stay in the point list (unreferenced) so node indices need no remap.
    """
    faces = np.asarray(mesh.boundary_faces, dtype=np.int64)
    cells = np.hstack([np.full((len(faces), 1), 3, dtype=np.int64), faces]).ravel()
    surf = pv.PolyData(np.asarray(mesh.X + u, dtype=np.float64), cells)
    surf.point_data[label] = scalars
    return surf


Obstacle = tuple[np.ndarray, np.ndarray]
"""A static triangle surface drawn beside the body: V (p,3) vertices, F (q,3) triangles
(e.g. a collider, `nnwarp.render.export.collider_meshes`)."""


def _draw_obstacles(pv: Any, p: Any, obstacles: Sequence[Obstacle]) -> None:
    """Add static surfaces in light grey, half transparent, to the current subplot."""
    for k, (V, F) in enumerate(obstacles):
        V, F = np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64)
        if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3:
            raise ParameterError(
                f"obstacle {k}: need V (p,3) and F (q,3), got {V.shape} and {F.shape}"
            )
        cells = np.hstack([np.full((len(F), 1), 3, dtype=np.int64), F]).ravel()
        p.add_mesh(pv.PolyData(V, cells), color="lightgray", opacity=0.5)


def _plotter(pv: Any, view: View, shape: tuple[int, int] = (1, 1)) -> Any:
    window = (view.window_size[0] * shape[1], view.window_size[1] * shape[0])
    p = pv.Plotter(off_screen=True, window_size=window, shape=shape, border=False)
    p.set_background("white")
    return p


def _draw(p: Any, surf: Any, view: View, title: str | None) -> None:
    """Add one surface to the plotter's current subplot with the shared view."""
    p.add_mesh(
        surf,
        scalars=view.label,
        clim=view.clim,
        cmap="viridis",
        smooth_shading=True,
        scalar_bar_args={"title": view.label, "color": "black", "vertical": False},
    )
    if title:
        p.add_text(title, font_size=11, color="black", position="upper_edge")
    p.camera_position = [tuple(v) for v in view.camera]


def render_png(
    mesh: TetMesh,
    u: np.ndarray,
    path: str | Path,
    scalars: np.ndarray | None = None,
    clim: tuple[float, float] | None = None,
    title: str | None = None,
    camera: CameraPosition | None = None,
    window_size: tuple[int, int] = (800, 500),
    label: str | None = None,
    obstacles: Sequence[Obstacle] = (),
) -> Path:
    """Render the deformed boundary surface to a PNG, atomically.

    Parameters
    ----------
    mesh : rest mesh.
    u : (n,3) displacement; the surface is drawn at X + u.
    path : image file (.png; .jpg also works).
    scalars : (n,) per-node colour values (e.g. an error against a reference); default |u|.
    clim : (lo, hi) colour range; default (0, max of the scalars).
    title : text at the top.
    camera : (position, focal point, view up); default `fixed_camera(mesh)`.
    window_size : (width, height) in pixels.
    label : scalar bar title; default "displacement" (|u|) or "value" for given scalars.
    obstacles : static surfaces (V, F) drawn beside the body, e.g. the colliders.

    Returns
    -------
    The path written.
    """
    pv = _pyvista()
    u = _displacement(mesh, u, "u")
    s = np.linalg.norm(u, axis=1) if scalars is None else _node_scalars(mesh, scalars, "scalars")
    label = label or ("displacement" if scalars is None else "value")
    view = View.for_scene(mesh, [s], label, clim, camera, window_size)
    p = _plotter(pv, view)
    try:
        _draw(p, _surface(pv, mesh, u, s, label), view, title)
        _draw_obstacles(pv, p, obstacles)
        path = Path(path)
        atomic_write_with(path, lambda tmp: p.screenshot(tmp))
    finally:
        p.close()
    return path


def render_gif(
    mesh: TetMesh,
    frames: Sequence[np.ndarray],
    path: str | Path,
    scalars: Sequence[np.ndarray] | None = None,
    fps: float = 20.0,
    clim: tuple[float, float] | None = None,
    title: str | None = None,
    camera: CameraPosition | None = None,
    window_size: tuple[int, int] = (640, 400),
    label: str | None = None,
    obstacles: Sequence[Obstacle] = (),
) -> Path:
    """Render an animation of displacements to a GIF (or an MP4, by the suffix), atomically.

    Parameters
    ----------
    mesh : rest mesh.
    frames : list of (n,3) displacements, one per GIF frame.
    path : .gif file, or .mp4 (needs imageio-ffmpeg, part of the render extra).
    scalars : list of (n,) per-node colour values, one per frame; default |u| per frame.
    fps : frames per second.
    clim : (lo, hi) colour range; default over all frames.
    title, camera, window_size, label, obstacles : see `render_png`.

    Returns
    -------
    The path written.
    """
    pv = _gif_writer()
    us = [_displacement(mesh, u, f"frame {k}") for k, u in enumerate(frames)]
    if not us:
        raise ParameterError("render_gif needs at least one frame")
    if scalars is None:
        ss = [np.linalg.norm(u, axis=1) for u in us]
    else:
        ss = [_node_scalars(mesh, s, f"scalars of frame {k}") for k, s in enumerate(scalars)]
        if len(ss) != len(us):
            raise ParameterError(f"{len(ss)} scalar arrays for {len(us)} frames")
    if not (np.isfinite(fps) and fps > 0):
        raise ParameterError(f"fps must be positive, got {fps}")
    if Path(path).suffix.lower() == ".gif" and fps < GIF_MIN_FPS:  # (PIL's OverflowError)
        warnings.warn(
            f"{path}: a GIF frame lasts at most 655.35 s; drawn at {GIF_MIN_FPS:.4g} fps, not"
            f" {fps:.4g} (faster than the run's time; an .mp4 keeps any rate)",
            stacklevel=2,
        )
        fps = GIF_MIN_FPS
    if Path(path).suffix.lower() == ".mp4" and importlib.util.find_spec("imageio_ffmpeg") is None:
        # (imageio's "Could not find a backend" traceback, after the frames were drawn)
        raise RenderError(
            f"{path}: an .mp4 needs imageio-ffmpeg, which is not installed; install it with"
            " pip install 'nnwarp[render]', or write a .gif"
        )
    label = label or ("displacement" if scalars is None else "value")
    view = View.for_scene(mesh, ss, label, clim, camera, window_size)
    p = _plotter(pv, view)
    try:
        surf = _surface(pv, mesh, us[0], ss[0], label)
        _draw(p, surf, view, title)
        _draw_obstacles(pv, p, obstacles)

        def write(tmp: str) -> None:
            if Path(path).suffix.lower() == ".mp4":
                # (a rate rounded to an integer >= 1 ran 3.3 x fast at 0.3 fps)
                p.open_movie(tmp, framerate=float(fps))
            else:
                p.open_gif(tmp, fps=fps)
            for u, s in zip(us, ss, strict=True):
                surf.points = mesh.X + u
                surf.point_data[label] = s
                p.write_frame()
            p.mwriter.close()

        atomic_write_with(Path(path), write)
    finally:
        p.close()
    return Path(path)


def render_side_by_side(
    mesh: TetMesh,
    displacements: dict[str, np.ndarray],
    path: str | Path,
    reference: str | None = None,
    title: str | None = None,
    camera: CameraPosition | None = None,
    window_size: tuple[int, int] = (480, 400),
) -> Path:
    """One panel per displacement, same camera and colour range, in one PNG.

    Parameters
    ----------
    mesh : rest mesh.
    displacements : panel title -> (n,3) displacement, e.g. {"full FEM": u, "NNWarp": v}.
    path : image file (.png).
    reference : a key of `displacements`; when given, every panel is coloured by its
        per-node error |u - u_ref| (the reference panel is zero everywhere) and each title
        gets its largest error; otherwise by |u|.
    title : text above the first panel.
    camera : (position, focal point, view up); default `fixed_camera(mesh)`.
    window_size : (width, height) of one panel in pixels.

    Returns
    -------
    The path written.
    """
    pv = _pyvista()
    if not displacements:
        raise ParameterError("render_side_by_side needs at least one displacement")
    us = {k: _displacement(mesh, u, f"displacement {k!r}") for k, u in displacements.items()}
    if reference is not None and reference not in us:
        raise ParameterError(f"reference {reference!r} is not one of {list(us)}")
    if reference is None:
        label = "displacement"
        scalars = {k: np.linalg.norm(u, axis=1) for k, u in us.items()}
        names = {k: k for k in us}
    else:
        label = f"error vs {reference}"
        scalars = {k: np.linalg.norm(u - us[reference], axis=1) for k, u in us.items()}
        names = {k: k if k == reference else f"{k} (max {scalars[k].max():.3g})" for k in us}
    view = View.for_scene(mesh, list(scalars.values()), label, None, camera, window_size)
    p = _plotter(pv, view, shape=(1, len(us)))
    try:
        for j, (k, u) in enumerate(us.items()):
            p.subplot(0, j)
            text = names[k] if j or not title else f"{title}\n{names[k]}"
            _draw(p, _surface(pv, mesh, u, scalars[k], label), view, text)
        path = Path(path)
        atomic_write_with(path, lambda tmp: p.screenshot(tmp))
    finally:
        p.close()
    return path

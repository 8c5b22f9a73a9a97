"""Reading written frames back (a PVD index or one VTU) and rendering them
(``nnwarp render``).

A frame written by `nnwarp.sim.recording.FrameWriter` stores the *deformed* positions
X + u as points and u as the point field "displacement", so the rest positions are
points - displacement; every frame must give the same rest mesh.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from nnwarp.errors import MeshFileError, ParameterError
from nnwarp.mesh.io import read_with_meshio
from nnwarp.mesh.tetmesh import TetMesh


def pvd_entries(path: str | Path) -> list[tuple[float, Path]]:
    """(time, VTU path) of every ``<DataSet>`` of a PVD index, in time order.

    Raises
    ------
    MeshFileError
        If the file is not PVD XML or lists no data set.
    """
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except FileNotFoundError:
        raise MeshFileError(path, "file not found") from None
    except ET.ParseError as exc:
        raise MeshFileError(path, f"not a PVD (XML) file: {exc}") from None
    entries = []
    for k, ds in enumerate(root.iter("DataSet")):
        name = ds.get("file")
        if not name:
            raise MeshFileError(path, f"DataSet #{k + 1} has no file attribute")
        try:
            t = float(ds.get("timestep", k))
        except ValueError:
            raise MeshFileError(path, f"DataSet #{k + 1} has a bad timestep") from None
        entries.append((t, path.parent / name))
    if not entries:
        raise MeshFileError(path, "the PVD index lists no DataSet")
    entries.sort(key=lambda e: e[0])
    return entries


def _reach(X: np.ndarray, u: np.ndarray) -> float:
    """The scale of a frame's float32 rounding: the larger of the body's size and its
    largest coordinate, rest (n,3) or displaced."""
    return max(_size(X), float(np.abs(X).max(initial=0.0)), float(np.abs(X + u).max(initial=0.0)))


REST_TOLERANCE = 1e-6
"""How far a frame's rest positions may be from the first frame's, relative to the body's
size or its largest coordinate, whichever is larger: the float32 a VTU may store
(``points - displacement`` rounds at about 1e-7 of the coordinates, so a small body far
from the origin was refused as "not one body's series" at 3e-6 of its size)."""


def _size(X: np.ndarray) -> float:
    """The largest extent of positions (n,3), 1 for a single point."""
    return max(float(np.ptp(X, axis=0).max()), 1e-300) if len(X) > 1 else 1.0


def read_frame(path: str | Path, field: str = "displacement") -> tuple[TetMesh, np.ndarray]:
    """Rest mesh and displacement (n,3) of one VTU frame.

    The rest positions are the points less their own displacement, the point field
    "displacement" (`nnwarp.sim.recording.FrameWriter` writes the deformed pose), or less
    ``field`` in a file without one: drawn from them, another displacement field (such as
    NNWarp's "linear_displacement") shows its own pose, not the written one's.

    Parameters
    ----------
    path : a .vtu (or any meshio tet file) with a (n,3) point field `field`.
    field : name of the displacement point field.
    """

    path = Path(path)
    m = read_with_meshio(path)
    blocks = [c.data[:, :4] for c in m.cells if c.type == "tetra" and len(c.data)]
    if not blocks:
        raise MeshFileError(path, "no tetrahedra in the file")
    if field not in m.point_data:
        have = ", ".join(sorted(m.point_data)) or "none"
        raise MeshFileError(path, f"no point field {field!r} (fields: {have})")
    u = np.asarray(m.point_data[field], dtype=np.float64)
    points = np.asarray(m.points, dtype=np.float64)
    if u.shape != points.shape:
        raise MeshFileError(path, f"field {field!r} has shape {u.shape}, expected {points.shape}")
    placed = np.asarray(m.point_data.get("displacement", u), dtype=np.float64)
    if placed.shape != points.shape:
        raise MeshFileError(
            path, f"field 'displacement' has shape {placed.shape}, expected {points.shape}"
        )
    mesh = TetMesh(points - placed, np.concatenate(blocks), name=path.stem)
    return mesh, u


MOVIE_FRAMES = 100
"""Most frames `render_series` puts in a GIF or MP4 (every k-th of a longer series, and
the last), as `simulate --gif` does: every frame is held in memory while it is drawn (a
3,000-frame series took 3.6 GB and 6 minutes)."""


def read_series(
    path: str | Path, field: str = "displacement", every: int = 1
) -> tuple[TetMesh, list[np.ndarray], list[float]]:
    """The frames of a PVD index (every ``every``-th, ending with the last), or the one
    frame of a VTU.

    Returns
    -------
    mesh : rest mesh (of the first frame).
    frames : list of (n,3) displacements.
    times : list of frame times (0 for a single VTU).
    """
    path = Path(path)
    entries = pvd_entries(path) if path.suffix.lower() == ".pvd" else [(0.0, path)]
    if every > 1:
        entries = entries[len(entries) - 1 :: -every][::-1]  # ends with the last frame
    mesh, frames, times = None, [], []
    for t, vtu in entries:
        m, u = read_frame(vtu, field)
        if mesh is None:
            mesh = m
        elif m.tets.shape != mesh.tets.shape or not np.array_equal(m.tets, mesh.tets):
            raise MeshFileError(vtu, f"its mesh differs from the first frame's ({entries[0][1]})")
        elif not np.allclose(m.X, mesh.X, rtol=0, atol=REST_TOLERANCE * _reach(mesh.X, u)):
            moved = float(np.abs(m.X - mesh.X).max())
            raise MeshFileError(
                vtu,
                f"its rest positions (points less 'displacement') differ from the first"
                f" frame's ({entries[0][1]}) by up to {moved:.3g}: not one body's series",
            )
        frames.append(u)
        times.append(t)
    assert mesh is not None
    return mesh, frames, times


def _last_frame(path: str | Path, field: str) -> tuple[TetMesh, list[np.ndarray], list[float]]:
    """`read_series` of the last frame only (a PNG draws no other)."""
    path = Path(path)
    if path.suffix.lower() != ".pvd":
        return read_series(path, field)
    t, vtu = pvd_entries(path)[-1]
    mesh, u = read_frame(vtu, field)
    return mesh, [u], [t]


def render_series(
    path: str | Path, out: str | Path, field: str = "displacement", fps: float | None = None
) -> Path:
    """Render written frames: a PNG of the last frame, or a GIF of at most `MOVIE_FRAMES`.

    Parameters
    ----------
    path : a PVD index or a VTU file.
    out : .png (last frame), .gif or .mp4 (the frames, at most `MOVIE_FRAMES` of them:
        every k-th of a longer series; one colour range and camera).
    field : displacement point field of the frames.
    fps : frames per second of the GIF or MP4; default from the times of the frames
        drawn (at most 30), so a thinned series keeps its real speed.
    """
    from nnwarp.render.offscreen import render_gif, render_png

    out = Path(out)
    kind = out.suffix.lower()
    if kind not in (".png", ".gif", ".mp4"):
        raise ParameterError(f"{out}: output must end in .png, .gif or .mp4")
    every = 1
    if kind != ".png" and Path(path).suffix.lower() == ".pvd":
        every = max(1, int(np.ceil(len(pvd_entries(Path(path))) / MOVIE_FRAMES)))
    mesh, frames, times = (
        read_series(path, field, every) if kind != ".png" else _last_frame(path, field)
    )
    name = Path(path).stem
    if kind == ".png":  # a lone VTU has no time (it was titled t = 0 s, whatever it was)
        timed = Path(path).suffix.lower() == ".pvd"
        title = f"{name}, t = {times[-1]:.3g} s" if timed else name
        return render_png(mesh, frames[-1], out, title=title)
    if fps is None:
        dt = np.diff(times)
        fps = float(np.clip(1.0 / np.median(dt), 1.0, 30.0)) if len(dt) and dt.min() > 0 else 20.0
    return render_gif(mesh, frames, out, fps=fps, title=name)

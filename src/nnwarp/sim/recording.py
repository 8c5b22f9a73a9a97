"""Writing simulated frames: a VTU series with a PVD index (ParaView) and surface OBJs.

Every file is written to a temporary name in its folder and renamed into place, so an
interrupted run leaves only complete frames, and the PVD index always lists frames that
exist. `prepare_output_folder` and `prepare_output_file` check an output place before
any work is done, so a bad ``--out`` is an error up front, not after the work.
"""

from __future__ import annotations

import re
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from functools import partial
from pathlib import Path
from types import SimpleNamespace
from xml.sax.saxutils import quoteattr

import meshio
import meshio.vtu._vtu as _meshio_vtu
import numpy as np

from nnwarp.errors import ParameterError
from nnwarp.files import atomic_write_bytes, atomic_write_with, stale_temporaries
from nnwarp.mesh.tetmesh import TetMesh

VTU_ZLIB_LEVEL = 1
"""zlib level of the VTU frames' compression. meshio compresses at zlib's default (6),
which on the dragon (51,850 tets) took 205 ms a frame, five times its NNWarp step, most of
it on the connectivity; level 1 takes a seventh of the time for files 7 % larger (the
connectivity 0.54 MB against 0.51 MB). Any zlib reader reads either."""


@contextmanager
def _fast_vtu_compression() -> Iterator[None]:
    """meshio's VTU writer compressing at `VTU_ZLIB_LEVEL` for the duration.

    meshio has no level option: its writer calls ``zlib.compress`` through its module's
    ``zlib`` name, which is swapped for one at this level and put back afterwards. With
    another meshio layout nothing is swapped and its default level is used."""
    if getattr(_meshio_vtu, "zlib", None) is not zlib:
        yield
        return
    fast = partial(zlib.compress, level=VTU_ZLIB_LEVEL)
    _meshio_vtu.zlib = SimpleNamespace(compress=fast, decompress=zlib.decompress)
    try:
        yield
    finally:
        _meshio_vtu.zlib = zlib


def write_vtu(path: Path, points: np.ndarray, tets: np.ndarray, point_data: dict) -> None:
    """Write a tet mesh with per-node arrays as a zlib-compressed VTU, atomically.

    Parameters
    ----------
    path : the .vtu file.
    points : (n,3) node positions.
    tets : (m,4) node indices.
    point_data : name -> (n,) or (n,k) arrays.
    """
    m = meshio.Mesh(points, [("tetra", tets)], point_data=point_data)
    with _fast_vtu_compression():
        atomic_write_with(path, lambda tmp: meshio.write(tmp, m, file_format="vtu"))


def series_pattern(name: str) -> re.Pattern:
    """The file names of a `FrameWriter` series called ``name`` and of what is made from
    it: ``<name>_NNNNN.vtu`` / ``.obj`` (five digits or more: frame 100,000 has six),
    ``<name>.pvd``, ``.gif``, ``.glb`` and ``<name>_colliders.obj``."""
    return re.compile(rf"^{re.escape(name)}(_\d{{5,}}\.(vtu|obj)|_colliders\.obj|\.(pvd|gif|glb))$")


class FrameWriter:
    """Writes one VTU per frame and keeps `<name>.pvd` up to date.

    Parameters
    ----------
    mesh : rest mesh.
    folder : output folder (created).
    name : file stem; frames are `<name>_00000.vtu`, the index `<name>.pvd`.
    obj : also write each frame's deformed boundary surface as `<name>_00000.obj`.

    An earlier series of the same name in the folder (its `<name>_NNNNN.vtu` / `.obj`
    frames, `<name>.pvd` and the `<name>.gif` / `<name>.glb` / `<name>_colliders.obj` made
    from them) is removed first: a shorter rerun would otherwise leave the old run's later
    frames beside the new ones, and a rerun without a GIF, glTF or colliders the old
    run's; so are the temporaries of such files that a killed run (SIGKILL) left. Other
    files are left alone.
    """

    def __init__(self, mesh: TetMesh, folder: Path, name: str = "frame", obj: bool = False):
        self.mesh = mesh
        self.folder = Path(folder)
        self.name = name
        self.obj = obj
        self.entries: list[tuple[float, str]] = []
        self._lines: list[bytes] = []  # the index's DataSet line of each entry
        self.folder.mkdir(parents=True, exist_ok=True)
        series = series_pattern(name)
        old = [p for p in self.folder.iterdir() if series.match(p.name) and p.is_file()]
        # the index and what is made from the frames first: an interrupt while the frames
        # go left an index (and a GIF, a glTF) of frames partly deleted
        made = {f"{name}{end}" for end in (".pvd", ".gif", ".glb", "_colliders.obj")}
        for path in sorted(old, key=lambda p: p.name not in made):
            path.unlink()
        for stale in stale_temporaries(self.folder, series):  # a killed run's half-frames
            stale.unlink(missing_ok=True)

    @property
    def pvd_path(self) -> Path:
        return self.folder / f"{self.name}.pvd"

    def write(self, time: float, u: np.ndarray, **point_data: np.ndarray) -> Path:
        """Write one frame with displacement u (n,3) and extra per-node arrays."""
        index = len(self.entries)
        vtu = self.folder / f"{self.name}_{index:05d}.vtu"
        data = {"displacement": np.asarray(u, dtype=np.float64)}
        data["displacement_magnitude"] = np.linalg.norm(data["displacement"], axis=1)
        data.update({k: np.asarray(v) for k, v in point_data.items()})
        write_vtu(vtu, self.mesh.X + u, self.mesh.tets, data)
        if self.obj:
            write_surface_obj(self.folder / f"{self.name}_{index:05d}.obj", self.mesh, u)
        self.entries.append((float(time), vtu.name))
        self._write_pvd()
        return vtu

    def _write_pvd(self) -> None:
        """Rewrite the index from `entries` (atomically). Each entry's line is formatted
        once: formatting them all again for every frame made a long run's writes
        quadratic (9 ms a frame at 3,000 frames; the write itself of the 218 kB index
        0.7 ms)."""
        for t, fname in self.entries[len(self._lines) :]:
            line = f'    <DataSet timestep="{t:.9g}" group="" part="0" file={quoteattr(fname)}/>'
            self._lines.append(line.encode())
        head = (
            b'<?xml version="1.0"?>\n'
            b'<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
            b"  <Collection>\n"
        )
        body = b"\n".join(self._lines[: len(self.entries)])
        tail = b"  </Collection>\n</VTKFile>\n"
        atomic_write_bytes(self.pvd_path, head + body + (b"\n" if body else b"") + tail)


def write_surface_obj(path: Path, mesh: TetMesh, u: np.ndarray | None = None) -> None:
    """Write the (deformed) boundary surface as a Wavefront OBJ, atomically; u (n,3)
    finite, else a `ParameterError` (``v nan ...`` lines were written, or an IndexError)."""
    if u is not None:
        u = np.asarray(u, dtype=np.float64)
        if u.shape != mesh.X.shape or not np.isfinite(u).all():
            raise ParameterError(
                f"{path}: the displacement must be finite, of shape {mesh.X.shape}; got"
                f" {u.shape}{'' if u.shape != mesh.X.shape else ' with non-finite values'}"
            )
    faces = mesh.boundary_faces
    used = np.unique(faces)
    remap = np.full(mesh.n_nodes, -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    x = mesh.X[used] + (0.0 if u is None else np.asarray(u)[used])
    lines = [f"v {a:.9g} {b:.9g} {c:.9g}" for a, b, c in x]
    lines += [f"f {a} {b} {c}" for a, b, c in remap[faces] + 1]
    atomic_write_bytes(Path(path), ("\n".join(lines) + "\n").encode())

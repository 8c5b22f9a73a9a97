"""Results out for engines and Blender: a written series as surface OBJs or an animated glTF.

`export_series` reads a series written by `nnwarp.sim.recording.FrameWriter` (a PVD index
and its VTU frames: `nnwarp.render.series.read_series`) and writes, beside it,

- ``obj``: one Wavefront OBJ of the deformed boundary surface per frame,
  ``<name>_00000.obj`` ... (`nnwarp.sim.recording.write_surface_obj`), the same
  vertices and triangles in every file;
- ``gltf``: one binary glTF 2.0 file ``<name>.glb`` holding the rest boundary surface
  (float32 positions, uint32 triangles) with one morph target per frame (that frame's
  displacement of the surface vertices) and an animation of the morph weights: at frame
  time t_k the weights are the unit vector e_k, linearly interpolated in between, so a
  player shows frame k at t_k and blends two neighbouring frames in between; the k x k
  weights are a sparse accessor (their k ones), so the file grows linearly in the frames.
  Blender imports it as shape keys with their animation.

Only the surface is exported (the interior nodes do not show). Static colliders
(`nnwarp.contact.colliders`), when given, are written once beside it: in
``<name>_colliders.obj`` (one ``o collider_<k>`` group each) and as further, unanimated
meshes of the glTF scene (`nnwarp.render.colliders.collider_surface`: a plane as a quad
of half-size the body's rest bounding-box diagonal around the body). Every file is
written atomically (`nnwarp.files`).
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from nnwarp.contact.colliders import Collider
from nnwarp.errors import ParameterError
from nnwarp.files import atomic_write_bytes
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.render.colliders import collider_surface
from nnwarp.render.series import read_series
from nnwarp.sim.recording import write_surface_obj

__all__ = [
    "EXPORT_FORMATS",
    "export_series",
    "collider_meshes",
    "parse_formats",
    "surface_arrays",
    "write_collider_obj",
    "write_gltf_animation",
    "write_obj_sequence",
]

EXPORT_FORMATS = ("obj", "gltf")

MAX_GLTF_FRAMES = 65_535
"""Most frames of one glTF morph animation: its k x k weights are a sparse accessor whose
k indices j (k + 1) must fit glTF's largest index type, UNSIGNED_INT."""

_FLOAT, _UINT = 5126, 5125  # glTF componentType codes
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963


def parse_formats(text: str | Iterable[str]) -> list[str]:
    """Formats from ``"obj,gltf"`` (or a list of such strings), in order, without repeats.

    Raises
    ------
    ParameterError
        On a name not in `EXPORT_FORMATS`.
    """
    parts = [text] if isinstance(text, str) else list(text)
    out: list[str] = []
    for part in parts:
        for name in part.split(","):
            name = name.strip().lower()
            if not name:
                continue
            if name not in EXPORT_FORMATS:
                raise ParameterError(
                    f"--export {name!r}: expected one of {', '.join(EXPORT_FORMATS)}"
                )
            if name not in out:
                out.append(name)
    return out


def surface_arrays(mesh: TetMesh) -> tuple[np.ndarray, np.ndarray]:
    """The boundary surface as its own small vertex set.

    Parameters
    ----------
    mesh : tet mesh with n nodes.

    Returns
    -------
    used : (s,) int64 mesh node of each surface vertex, sorted.
    faces : (f,3) int64 outward triangles indexing ``used``.
    """
    faces = np.asarray(mesh.boundary_faces, dtype=np.int64)
    used = np.unique(faces)
    remap = np.full(mesh.n_nodes, -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return used, remap[faces]


def write_obj_sequence(
    folder: str | Path, name: str, mesh: TetMesh, frames: Sequence[np.ndarray]
) -> list[Path]:
    """Write ``<name>_00000.obj`` ... in ``folder``: the deformed surface of each frame.

    Parameters
    ----------
    folder : output folder.
    name : file stem.
    mesh : rest mesh (n nodes).
    frames : k displacements, each (n,3).

    Returns
    -------
    The k paths written, in frame order.
    """
    folder = Path(folder)
    paths = []
    for k, u in enumerate(frames):
        path = folder / f"{name}_{k:05d}.obj"
        write_surface_obj(path, mesh, u)
        paths.append(path)
    return paths


def collider_meshes(
    mesh: TetMesh, colliders: Sequence[Collider]
) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """The colliders as (name, V (p,3), F (q,3)) triangle meshes, ``collider_1`` ...; a
    plane is a quad around the body, half-size its rest bounding-box diagonal."""
    lo, hi = mesh.X.min(axis=0), mesh.X.max(axis=0)
    size = float(np.linalg.norm(hi - lo))
    return [
        (f"collider_{k + 1}", *collider_surface(c, 0.5 * (lo + hi), size))
        for k, c in enumerate(colliders)
    ]


def write_collider_obj(
    path: str | Path, shapes: Sequence[tuple[str, np.ndarray, np.ndarray]]
) -> Path:
    """Write static triangle meshes (name, V (p,3), F (q,3)) into one OBJ, an ``o``
    group each."""
    lines = ["# static colliders written by nnwarp"]
    base = 1
    for name, V, F in shapes:
        lines.append(f"o {name}")
        lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in V]
        lines += [f"f {a + base} {b + base} {c + base}" for a, b, c in F]
        base += len(V)
    path = Path(path)
    atomic_write_bytes(path, ("\n".join(lines) + "\n").encode())
    return path


def _pad(data: bytes, fill: bytes) -> bytes:
    return data + fill * (-len(data) % 4)


def write_gltf_animation(
    path: str | Path,
    mesh: TetMesh,
    frames: Sequence[np.ndarray],
    times: Sequence[float],
    statics: Sequence[tuple[str, np.ndarray, np.ndarray]] = (),
) -> Path:
    """Write the surface animation as one binary glTF 2.0 file (see the module).

    Parameters
    ----------
    path : output ``.glb`` file.
    mesh : rest mesh (n nodes).
    frames : k >= 1 displacements, each (n,3), in the mesh's length unit (glTF's metre).
    times : (k,) strictly increasing frame times in seconds.
    statics : unanimated meshes (name, V (p,3), F (q,3)) written beside it, e.g.
        `collider_meshes`.

    Returns
    -------
    The path.

    Raises
    ------
    ParameterError
        If there is no frame, a frame has the wrong shape or is not finite, or the
        times are not k strictly increasing finite numbers.
    """
    path = Path(path)
    if path.suffix.lower() != ".glb":
        raise ParameterError(f"{path}: a binary glTF file must end in .glb")
    k = len(frames)
    t = np.asarray(times, dtype=np.float64)
    if k == 0:
        raise ParameterError(f"{path}: no frame to export")
    stored = t.astype(np.float32)  # (checked as written: 1000 and 1000.00001 are one time)
    increasing = k == 1 or np.diff(stored).min() > 0
    if t.shape != (k,) or not np.isfinite(t).all() or not increasing or stored[0] < 0:
        raise ParameterError(
            f"{path}: need {k} frame times >= 0, strictly increasing in float32, got {t}"
        )
    if k > MAX_GLTF_FRAMES:  # (the k x k weights' sparse indices wrapped in uint32)
        raise ParameterError(
            f"{path}: {k} frames are more than one glTF animation holds ({MAX_GLTF_FRAMES});"
            " export every n-th frame"
        )
    used, faces = surface_arrays(mesh)
    rest = mesh.X[used].astype(np.float32)
    targets = []
    for j, u in enumerate(frames):
        u = np.asarray(u, dtype=np.float64)
        if u.shape != mesh.X.shape or not np.isfinite(u).all():
            raise ParameterError(
                f"{path}: frame {j} has shape {u.shape} or non-finite values; expected"
                f" finite {mesh.X.shape}"
            )
        targets.append(u[used].astype(np.float32))
    first = np.zeros(k)
    first[0] = 1.0  # at t_j only target j: the weights are the identity, stored sparse
    for name, V, F in statics:  # (a NaN reached the JSON, a triangle a vertex not there)
        V, F = np.asarray(V, dtype=np.float64), np.asarray(F)
        if V.ndim != 2 or V.shape[1] != 3 or not np.isfinite(V).all():
            raise ParameterError(f"{path}: static mesh {name!r} needs finite (p,3) vertices")
        if F.ndim != 2 or F.shape[1] != 3 or F.size and (F.min() < 0 or F.max() >= len(V)):
            raise ParameterError(
                f"{path}: static mesh {name!r} needs (q,3) triangles of its {len(V)} vertices"
            )

    blob = bytearray()
    views: list[dict] = []
    accessors: list[dict] = []

    def add_view(array: np.ndarray, target: int | None = None) -> int:
        """Append ``array`` to the buffer as a view; return its index."""
        data = np.ascontiguousarray(array).tobytes()
        view = {"buffer": 0, "byteOffset": len(blob), "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        blob.extend(_pad(data, b"\0"))
        views.append(view)
        return len(views) - 1

    def add(array: np.ndarray, kind: str, component: int, target: int | None, bounds: bool) -> int:
        """Append ``array`` to the buffer as a view and an accessor; return its index."""
        acc = {
            "bufferView": add_view(array, target),
            "componentType": component,
            "count": int(array.shape[0]),
            "type": kind,
        }
        if bounds:
            flat = array.reshape(array.shape[0], -1)
            acc["min"] = flat.min(axis=0).astype(float).tolist()
            acc["max"] = flat.max(axis=0).astype(float).tolist()
        accessors.append(acc)
        return len(accessors) - 1

    position = add(rest, "VEC3", _FLOAT, _ARRAY_BUFFER, True)
    indices = add(faces.astype(np.uint32).ravel(), "SCALAR", _UINT, _ELEMENT_ARRAY_BUFFER, False)
    morphs = [{"POSITION": add(d, "VEC3", _FLOAT, _ARRAY_BUFFER, True)} for d in targets]
    t_in = add(t.astype(np.float32), "SCALAR", _FLOAT, None, True)
    # The k x k identity as a sparse accessor (zeros but its diagonal): dense, it made the
    # file grow with the square of the frames (36 MB of a 52 MB file at 3,000 frames).
    diagonal = np.arange(k, dtype=np.uint32) * np.uint32(k + 1)
    accessors.append(
        {
            "componentType": _FLOAT,
            "count": k * k,
            "type": "SCALAR",
            "sparse": {
                "count": k,
                "indices": {"bufferView": add_view(diagonal), "componentType": _UINT},
                "values": {"bufferView": add_view(np.ones(k, dtype=np.float32))},
            },
        }
    )
    w_out = len(accessors) - 1
    static_meshes = []
    for name, V, F in statics:
        pos = add(np.asarray(V, dtype=np.float32), "VEC3", _FLOAT, _ARRAY_BUFFER, True)
        tri = np.asarray(F, dtype=np.uint32).ravel()
        idx = add(tri, "SCALAR", _UINT, _ELEMENT_ARRAY_BUFFER, False)
        static_meshes.append(
            {"name": name, "primitives": [{"attributes": {"POSITION": pos}, "indices": idx}]}
        )
    n_static = len(static_meshes)
    doc = {
        "asset": {"version": "2.0", "generator": "nnwarp"},
        "scene": 0,
        "scenes": [{"nodes": list(range(1 + n_static))}],
        "nodes": [{"mesh": 0, "name": mesh.name}]
        + [{"mesh": 1 + j, "name": m["name"]} for j, m in enumerate(static_meshes)],
        "meshes": [
            {
                "name": mesh.name,
                "primitives": [
                    {"attributes": {"POSITION": position}, "indices": indices, "targets": morphs}
                ],
                "weights": first.tolist(),
                "extras": {"targetNames": [f"frame_{j:05d}" for j in range(k)]},
            },
            *static_meshes,
        ],
        "animations": [
            {
                "name": "simulation",
                "samplers": [{"input": t_in, "output": w_out, "interpolation": "LINEAR"}],
                "channels": [{"sampler": 0, "target": {"node": 0, "path": "weights"}}],
            }
        ],
        "buffers": [{"byteLength": len(blob)}],
        "bufferViews": views,
        "accessors": accessors,
    }
    text = _pad(json.dumps(doc, separators=(",", ":"), allow_nan=False).encode(), b" ")
    binary = bytes(blob)
    total = 12 + 8 + len(text) + 8 + len(binary)
    out = struct.pack("<4sII", b"glTF", 2, total)
    out += struct.pack("<I4s", len(text), b"JSON") + text
    out += struct.pack("<I4s", len(binary), b"BIN\0") + binary
    atomic_write_bytes(path, out)
    return path


def export_series(
    pvd: str | Path, formats: Iterable[str], colliders: Sequence[Collider] = ()
) -> list[Path]:
    """Export a written series (PVD index and VTU frames) to the given formats beside it.

    Parameters
    ----------
    pvd : the ``<name>.pvd`` index written by a simulation.
    formats : names from `EXPORT_FORMATS` (``"obj"``: ``<name>_00000.obj`` ...;
        ``"gltf"``: ``<name>.glb``).
    colliders : the scene's static colliders, written once (``obj``:
        ``<name>_colliders.obj``; ``gltf``: unanimated meshes in the same file).

    Returns
    -------
    Paths written: the OBJs in frame order (then the colliders' OBJ), then the glTF.

    Raises
    ------
    MeshFileError
        If the index or a frame cannot be read.
    ParameterError
        On an unknown format.
    """
    pvd = Path(pvd)
    chosen = parse_formats(list(formats))
    if not chosen:
        return []
    mesh, frames, times = read_series(pvd)
    written: list[Path] = []
    statics = collider_meshes(mesh, colliders)
    if "obj" in chosen:
        written += write_obj_sequence(pvd.parent, pvd.stem, mesh, frames)
        if statics:
            written.append(write_collider_obj(pvd.parent / f"{pvd.stem}_colliders.obj", statics))
    if "gltf" in chosen:
        glb = pvd.with_suffix(".glb")
        written.append(write_gltf_animation(glb, mesh, frames, times, statics))
    return written

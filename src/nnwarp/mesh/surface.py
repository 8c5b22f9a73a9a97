"""Triangle surfaces: reading any OBJ/OFF/STL/PLY, checking, measuring and decimating.

`read_surface` reads with trimesh (the ``trimesh`` package): polygons are split into
triangles, normals, texture coordinates and materials are ignored, and vertices with the
same position are merged afterwards (exported OBJs repeat a vertex per normal or
texture seam, STL repeats it per facet), so an OBJ with more ``vn`` than ``v`` lines reads
as its ``v`` lines. A ``.gz`` of any of them is read the same way. Errors name the file
and, for OBJ, the line.

`decimate_surface` reduces a dense surface (a scan) by quadric edge collapse
(``fast-simplification``, the ``mesh`` extra) before it is tetrahedralized at a coarse
target size: TetGen keeps every input triangle, so a 100k-face surface can never become a
10k-tet mesh otherwise.
"""

from __future__ import annotations

import io
import logging
import os
import re
from pathlib import Path

import numpy as np

from nnwarp.errors import MeshError, MeshFileError
from nnwarp.mesh.io import SURFACE_SUFFIXES, drop_unused_nodes, on_disk, read_file_bytes, shown

__all__ = [
    "SURFACE_SUFFIXES",
    "Surface",
    "cavities",
    "check_closed_manifold",
    "decimate_surface",
    "enclosed_volume",
    "merge_duplicate_vertices",
    "read_surface",
    "surface_area",
    "winding_numbers",
]

Surface = tuple[np.ndarray, np.ndarray]
"""(V (p,3) float64 positions, F (q,3) int64 triangles)."""


def merge_duplicate_vertices(V: np.ndarray, F: np.ndarray) -> Surface:
    """Merge vertices with identical positions and drop vertices in no triangle.

    Parameters
    ----------
    V : (p,3) float vertex positions.
    F : (q,3) int triangles.

    Returns
    -------
    V : (p',3) float64 unique positions used by some triangle.
    F : (q,3) int64 triangles indexing the new V.
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    uniq, inverse = np.unique(V, axis=0, return_inverse=True)
    F = inverse.ravel()[F]
    V, F, _ = drop_unused_nodes(uniq, F)
    return V, F


_OBJ_INDEX = re.compile(r"^-?\d+")


def _diagnose_obj(path: Path, text: str) -> str | None:
    """The first malformed ``v`` or ``f`` line of an OBJ, as a message, or None."""
    n_v = 0
    for lineno, raw in enumerate(text.splitlines(), start=1):
        tokens = raw.split("#", 1)[0].split()
        if not tokens:
            continue
        if tokens[0] == "v":
            try:
                [float(t) for t in tokens[1:4]]
            except ValueError:
                return f"line {lineno}: vertex with a non-numeric coordinate: {shown(raw.strip())}"
            if len(tokens) < 4:
                return f"line {lineno}: vertex has {len(tokens) - 1} coordinates, expected 3"
            n_v += 1
        elif tokens[0] == "f":
            if len(tokens) < 4:
                return f"line {lineno}: face has {len(tokens) - 1} corners, expected 3 or more"
            for corner in tokens[1:]:
                m = _OBJ_INDEX.match(corner)
                if m is None:
                    return f"line {lineno}: face corner {shown(corner)} is not a vertex index"
                k = int(m.group())
                if k == 0 or k > n_v or k < -n_v:
                    return (
                        f"line {lineno}: face vertex index {k} outside [1, {n_v}] (the"
                        f" {n_v} vertices defined above it)"
                    )
    return None


def _check_header(path: Path, suffix: str, data: bytes) -> None:
    """Refuse a PLY or OFF whose header is cut off (parsers can loop on one)."""
    head = data[: 1 << 20]
    if suffix == ".ply" and b"end_header" not in head:
        raise MeshFileError(path, "PLY header has no 'end_header' line (truncated file?)")
    counts = [ln for ln in head.splitlines()[1:] if ln.strip() and ln.strip()[:1] != b"#"]
    if suffix == ".off" and not counts:
        raise MeshFileError(path, "OFF file has no vertex/face count line (truncated?)")


def read_surface(path: str | os.PathLike[str]) -> Surface:
    """Read a triangle surface (``.obj``, ``.off``, ``.stl``, ``.ply``, or a ``.gz`` of one).

    Polygons are split into triangles; normals, texture coordinates, colours and
    materials are ignored; vertices with equal positions are merged and vertices in no
    triangle dropped.

    Parameters
    ----------
    path : surface file.

    Returns
    -------
    V : (p,3) float64 vertex positions.
    F : (q,3) int64 triangles.

    Raises
    ------
    MeshFileError
        If the file is missing, malformed (names the OBJ line), or holds no triangles.
    """
    import trimesh

    p = Path(path)
    logical = p.with_suffix("") if p.suffix.lower() == ".gz" else p
    suffix = logical.suffix.lower()
    if suffix not in SURFACE_SUFFIXES:
        raise MeshFileError(
            p, f"unknown surface format, expected one of {', '.join(SURFACE_SUFFIXES)}"
        )
    data = read_file_bytes(p)
    where = on_disk(p)
    _check_header(where, suffix, data)
    # trimesh logs parser complaints at WARNING; the error raised below says it instead.
    log = logging.getLogger("trimesh")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        loaded = trimesh.load(
            io.BytesIO(data),
            file_type=suffix[1:],
            force="mesh",
            process=False,
            skip_materials=True,
        )
        V = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
        F = np.asarray(getattr(loaded, "faces", np.zeros((0, 3))), dtype=np.int64)
    except Exception as exc:  # trimesh's parsers raise many types on bad input
        said = _diagnose_obj(where, data.decode(errors="replace")) if suffix == ".obj" else None
        reason = said or f"trimesh cannot read it: {type(exc).__name__}: {exc}"
        raise MeshFileError(where, reason) from None
    finally:
        log.setLevel(level)
    if F.ndim != 2 or F.shape[1] != 3 or len(F) == 0:
        raise MeshFileError(where, "no triangles in file")
    if V.ndim != 2 or V.shape[1] != 3:
        raise MeshFileError(where, f"points have shape {V.shape}, expected (p,3)")
    bad = np.flatnonzero(((F < 0) | (F >= len(V))).any(axis=1))
    if bad.size:
        raise MeshFileError(
            where,
            f"triangle {bad[0]} has vertex indices {F[bad[0]].tolist()} outside"
            f" [0, {len(V) - 1}] ({bad.size} such triangles)",
        )
    nonfinite = np.flatnonzero(~np.isfinite(V).all(axis=1))
    if nonfinite.size:
        raise MeshFileError(where, f"vertex {nonfinite[0]} has a non-finite position")
    return merge_duplicate_vertices(V, F)


def check_closed_manifold(V: np.ndarray, F: np.ndarray, name: str = "surface") -> None:
    """Raise unless every undirected edge of the surface lies in exactly two triangles.

    Parameters
    ----------
    V : (p,3) vertex positions (used in the message).
    F : (q,3) int triangles.
    name : surface name for messages.

    Raises
    ------
    MeshError
        On a degenerate triangle (repeated vertex) or an edge in one triangle (a hole)
        or in more than two (non-manifold); names the edge, its vertices' positions and
        the triangles.
    """
    rep = np.flatnonzero((F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2]))
    if rep.size:
        raise MeshError(f"{name}: triangle {rep[0]} repeats a vertex: {F[rep[0]].tolist()}")
    e = np.sort(F[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    uniq, inverse, counts = np.unique(e, axis=0, return_inverse=True, return_counts=True)
    bad = np.flatnonzero(counts != 2)
    if bad.size:
        k = int(bad[np.argmin(counts[bad])])  # report a hole before a non-manifold edge
        a, b = uniq[k]
        tris = np.flatnonzero(inverse.ravel() == k) // 3
        what = (
            "a boundary edge (the surface is not closed)"
            if counts[k] == 1
            else (f"shared by {counts[k]} triangles (not edge-manifold)")
        )
        raise MeshError(
            f"{name}: edge ({a}, {b}) from {V[a].tolist()} to {V[b].tolist()} is {what};"
            f" triangles {tris.tolist()}; {bad.size} bad edge(s) in all"
        )


def outward_faces(
    V: np.ndarray, F: np.ndarray, holes: list[np.ndarray] | None = None
) -> np.ndarray:
    """The triangles wound consistently, each closed body's facing outward.

    Parameters
    ----------
    V : (p,3) positions; F : (q,3) triangles, in any winding (meshers do not mind it).
    holes : `cavities` of (V, F) where the caller has them (they do not depend on the
        winding); default found here.

    Returns
    -------
    (q,3) int64 triangles, a row's corners possibly swapped (trimesh's
    ``repair.fix_normals``, per body, then the shells that bound a hole (`cavities`)
    facing into it): `enclosed_volume` needs them so; a cube with half its triangles
    reversed read a volume of 0, and a target tet count became 596,500 tets.
    """
    import trimesh

    V = np.asarray(V, dtype=np.float64)
    body = trimesh.Trimesh(V, np.asarray(F), process=False)
    trimesh.repair.fix_normals(body, multibody=True)
    faces = np.array(body.faces, dtype=np.int64)
    for rows in cavities(V, faces) if holes is None else holes:  # a hole's shell faces in
        faces[rows] = faces[rows][:, ::-1]
    return faces


def components(F: np.ndarray) -> list[np.ndarray]:
    """The connected pieces of a triangle surface F (q,3): each a (c,) array of rows of F
    (triangles that share an edge are one piece)."""
    import trimesh

    F = np.asarray(F, dtype=np.int64)
    adjacency = trimesh.graph.face_adjacency(F)
    return [
        np.sort(np.asarray(c, dtype=np.int64))
        for c in trimesh.graph.connected_components(adjacency, nodes=np.arange(len(F)), min_len=1)
    ]


def winding_numbers(V: np.ndarray, F: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(k,) the winding number of a triangle surface (V (p,3), F (q,3)) about each point
    (k,3): the triangles' signed solid angles over 4 pi (Van Oosterom and Strackee, "The
    solid angle of a plane triangle", IEEE Trans. Biomed. Eng. 30, 1983), ~1 inside a
    closed outward surface, ~0 outside, in chunks of about a million point-triangle
    pairs."""
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    points = np.asarray(points, dtype=np.float64)
    out = np.zeros(len(points))
    step = max(1, 1_000_000 // max(len(F), 1))
    for start in range(0, len(points), step):
        p = points[start : start + step, None, :]
        a, b, c = V[F[:, 0]] - p, V[F[:, 1]] - p, V[F[:, 2]] - p  # (m,q,3)
        la, lb, lc = (np.linalg.norm(x, axis=2) for x in (a, b, c))
        det = np.einsum("mqi,mqi->mq", a, np.cross(b, c))
        dots = (
            la * lb * lc
            + np.einsum("mqi,mqi->mq", a, b) * lc
            + np.einsum("mqi,mqi->mq", b, c) * la
            + np.einsum("mqi,mqi->mq", c, a) * lb
        )
        out[start : start + step] = 2.0 * np.arctan2(det, dots).sum(axis=1) / (4.0 * np.pi)
    return out


def cavities(V: np.ndarray, F: np.ndarray) -> list[np.ndarray]:
    """The pieces of a surface (`components`, rows of F (q,3)) that bound a hole in the
    solid: those inside an odd number of the other closed pieces (a hollow box's inner
    shell; a body inside that hole is inside two, and is solid again). A hollow box's
    inner shell turned outward made its volume 1.512 instead of 0.488, and both meshers
    filled the hole."""
    pieces = components(F)
    if len(pieces) < 2:
        return []
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    probe = np.array([V[F[rows[0], 0]] for rows in pieces])  # a vertex of each piece
    depth = np.zeros(len(pieces), dtype=np.int64)
    for k, rows in enumerate(pieces):
        inside = np.abs(winding_numbers(V, F[rows], probe)) > 0.5
        inside[k] = False
        depth += inside
    return [rows for rows, d in zip(pieces, depth, strict=True) if d % 2 == 1]


def enclosed_volume(V: np.ndarray, F: np.ndarray, signed: bool = False) -> float:
    """Volume enclosed by a closed surface, by the divergence theorem.

    Parameters
    ----------
    V : (p,3) positions.
    F : (q,3) triangles, consistently oriented.
    signed : keep the sign: negative where the triangles face inward.

    Returns
    -------
    |sum over triangles of det(v0, v1, v2)| / 6 (without ``signed``), in length units
    cubed (for a surface that is not closed or self-intersects, an estimate).
    """
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    volume = float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum()) / 6.0
    return volume if signed else abs(volume)


def surface_area(V: np.ndarray, F: np.ndarray) -> float:
    """Total area of the triangles (V (p,3), F (q,3)), in length units squared."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return float(0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())


def decimate_surface(V: np.ndarray, F: np.ndarray, target_faces: int) -> Surface:
    """Reduce a surface to about ``target_faces`` triangles by quadric edge collapse.

    Parameters
    ----------
    V : (p,3) positions.
    F : (q,3) triangles.
    target_faces : wanted triangle count, >= 4; nothing is done when q is not above it.

    Returns
    -------
    V : (p',3) float64 positions, F : (q',3) int64 triangles with q' close to the target.

    Raises
    ------
    MeshError
        If the decimation library is missing (names the ``mesh`` extra) or leaves no
        triangle.
    """
    if len(F) <= target_faces:
        return np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64)
    try:
        import fast_simplification
    except ImportError:
        raise MeshError(
            f"decimating {len(F)} triangles to {target_faces} needs fast-simplification:"
            " pip install 'nnwarp[mesh]'"
        ) from None
    reduction = 1.0 - target_faces / len(F)
    V2, F2 = fast_simplification.simplify(
        np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int32), reduction
    )
    if len(F2) == 0:
        raise MeshError(f"decimation of {len(F)} triangles to {target_faces} left none")
    return merge_duplicate_vertices(V2, F2)

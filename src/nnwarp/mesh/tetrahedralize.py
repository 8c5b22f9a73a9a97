"""Tetrahedralize a triangle surface: TetGen first, fTetWild where TetGen fails.

`tetrahedralize` is the robust route (``nnwarp mesh tetrahedralize``):

1. the surface is read (`nnwarp.mesh.surface.read_surface`: any OBJ/OFF/STL/PLY) and
   checked (`check_surface`: at least 4 vertices, not all in one plane, indices in range,
   finite coordinates, no zero-area triangle), since the meshers crash or loop on such
   input rather than fail; when a target size is given and the surface is much finer
   than it, it is decimated first;
2. TetGen (the ``tetgen`` package) meshes it when it is closed and edge-manifold;
3. when the surface is not (holes, non-manifold edges), TetGen fails (a
   self-intersecting surface) or TetGen's output does not validate (zero-volume
   slivers), fTetWild (``pytetwild``, the ``mesh`` extra) meshes it instead: it
   works in an envelope around the input, so it needs neither a closed nor a clean surface;
4. the output is validated before it is returned: every tet positively oriented with a
   volume above ``1e-10 L^3`` (L its longest edge) and a conforming, manifold boundary
   (`TetMesh`).

Which mesher ran, and why, is in the returned `MeshingReport`.

Target size: ``edge_length`` L is the wanted mean edge; ``target_tets`` N gives it from the
enclosed volume V as the regular tet's edge of volume V / N, ``L = (6 sqrt(2) V / N)^(1/3)``.
fTetWild takes L directly (its output is within about 30 % of N); TetGen takes a largest
tet volume, which is calibrated by a second run on the first run's count.

`tetrahedralize_surface` is the TetGen-only function of earlier versions (no fallback,
no validation beyond `TetMesh`'s).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nnwarp.errors import MeshError, MeshFileError, ParameterError
from nnwarp.mesh.io import drop_unused_nodes
from nnwarp.mesh.surface import (
    SURFACE_SUFFIXES,
    Surface,
    cavities,
    check_closed_manifold,
    decimate_surface,
    enclosed_volume,
    merge_duplicate_vertices,
    outward_faces,
    read_surface,
    surface_area,
    winding_numbers,
)
from nnwarp.mesh.tetmesh import TetMesh, signed_volumes

__all__ = [
    "MESHERS",
    "SURFACE_SUFFIXES",
    "MeshingReport",
    "check_closed_manifold",
    "check_surface",
    "merge_duplicate_vertices",
    "read_surface",
    "tetrahedralize",
    "tetrahedralize_surface",
]

MESHERS = ("auto", "tetgen", "ftetwild")

VOLUME_TOL = 1e-10
"""A tet with |volume| <= VOLUME_TOL * (longest edge)^3 is degenerate (as in `TetMesh`)."""

_REGULAR = 6.0 * np.sqrt(2.0)  # edge^3 / volume of a regular tet

TETS_PER_FACE = 15.0
"""Tets TetGen's quality refinement (-q 1.5) makes per boundary triangle of a decimated
surface, with no volume bound (measured on the bunny: 12 at 900 triangles, 14 at 1,800, 13
at 3,600); a target count N decimates to at most N / TETS_PER_FACE triangles."""

FTETWILD_EDGE = 1.15
"""fTetWild's edge length over the regular tet's edge for the target: its output holds
more small tets near detail than a uniform mesh (measured: 1.0 on a sphere, 2.1 on the bunny
at the regular edge), so a target count lands within about 40 %."""

TARGET_SPREAD = (0.5, 2.0)
"""The range of tets / target_tets that `tetrahedralize` gives without a warning (TetGen
lands within 25 %, fTetWild's edge length 0.5-1.8 x on the models measured; a cube at a
target of 200 took 3,581 tets from fTetWild)."""

BOUND_OVER_MEAN = 3.0
"""TetGen's -a bounds the largest tet; its mean tet volume is about a third of the bound."""

MIN_FACES = 200
"""Decimation never goes below this many triangles (the shape would be lost)."""

FLAT_TOL = 1e-6
"""A surface whose vertices all lie within FLAT_TOL x its bounding-box diagonal of one plane
encloses no volume (`check_surface`); fTetWild crashes (segfaults) on such input from
about 1e-8 and returns no tet up to about 1e-4."""

AREA_TOL = 1e-10
"""A triangle with twice its area <= AREA_TOL * (longest edge)^2 is degenerate (zero area:
collinear or coincident corners), relative to its own size as `VOLUME_TOL` is."""


@dataclass
class MeshingReport:
    """What `tetrahedralize` did.

    Attributes
    ----------
    mesher : "tetgen" or "ftetwild", the one whose output was kept.
    input_faces : triangles read (after merging duplicate vertices).
    meshed_faces : triangles given to the mesher (after any decimation).
    tets, nodes : size of the output.
    seconds : wall time of the whole call.
    edge_length : the target mean edge used, or None (no target).
    fallback_reason : why TetGen's result was not kept, or None.
    log : one line per stage, in order.
    """

    mesher: str = ""
    input_faces: int = 0
    meshed_faces: int = 0
    tets: int = 0
    nodes: int = 0
    seconds: float = 0.0
    edge_length: float | None = None
    fallback_reason: str | None = None
    log: list[str] = field(default_factory=list)


@contextmanager
def _heartbeat(say: Callable[[str], None] | None, what: str) -> Iterator[None]:
    """Say ``what`` as the block starts and ``what: N s`` as it ends. TetGen and
    fTetWild hold Python's lock for their whole call, so nothing can be said during one:
    a thread meant to say a line every 10 s said its first only after a 148 s call."""
    if say is None:
        yield
        return
    say(what)
    t0 = time.perf_counter()
    yield
    say(f"{what}: {time.perf_counter() - t0:.0f} s")


def _fail(path: Path | None, name: str, message: str) -> MeshError:
    """The error for a bad surface: `MeshFileError` naming the file, else `MeshError`."""
    return MeshFileError(path, message) if path is not None else MeshError(f"{name}: {message}")


def _degenerate_face(V: np.ndarray, F: np.ndarray) -> tuple[int, str, int] | None:
    """(first face, what is wrong with it, how many faces) for faces of zero area, or None."""
    P = V[F]  # (q,3,3)
    same_index = (F[:, [0, 1, 2]] == F[:, [1, 2, 0]]).any(axis=1)
    same_point = (P[:, [0, 1, 2]] == P[:, [1, 2, 0]]).all(axis=2).any(axis=1)
    longest = np.max(np.linalg.norm(P[:, [1, 2, 0]] - P, axis=2), axis=1)
    twice_area = np.linalg.norm(np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]), axis=1)
    flat = same_index | same_point | (twice_area <= AREA_TOL * longest**2)
    bad = np.flatnonzero(flat)
    if not bad.size:
        return None
    k = int(bad[0])
    f = F[k].tolist()
    pairs = [(0, 1), (1, 2), (2, 0)]
    if same_index[k]:
        i = next(f[a] for a, b in pairs if f[a] == f[b])
        what = f"(vertices {f}) repeats vertex {i} at {V[i].tolist()}"
    elif same_point[k]:
        a, b = next((a, b) for a, b in pairs if (P[k, a] == P[k, b]).all())
        i, j = sorted((f[a], f[b]))
        what = f"(vertices {f}) uses vertices {i} and {j}, which coincide at {P[k, a].tolist()}"
    else:
        what = f"(vertices {f}) has collinear corners {P[k].tolist()}"
    return k, what, int(bad.size)


def check_surface(
    V: np.ndarray, F: np.ndarray, name: str = "surface", path: Path | None = None
) -> None:
    """Refuse a surface no mesher can fill, before one is called (TetGen and fTetWild
    crash, loop or fail obscurely on it).

    Parameters
    ----------
    V : (p,3) float vertex positions.
    F : (q,3) int triangles, 0-based indices into V.
    name : surface name for messages (a ``(V, F)`` tuple's).
    path : the file the surface was read from; messages name it instead of ``name``.

    Raises
    ------
    MeshFileError
        With ``path``: as MeshError, naming the file.
    MeshError
        On no triangles, an index outside [0, p - 1] or a non-finite coordinate (names the
        first triangle or vertex); a triangle of zero area: a repeated vertex, two
        vertices at one position or collinear corners (names the first triangle and the
        vertices); fewer than 4 distinct vertex positions; or all vertices in one plane,
        within `FLAT_TOL` of the bounding-box diagonal (the surface encloses no volume).
    """
    if len(F) == 0:
        raise _fail(path, name, "no triangles")
    out = np.flatnonzero(((F < 0) | (F >= len(V))).any(axis=1))
    if out.size:
        k = int(out[0])
        raise _fail(
            path,
            name,
            f"triangle {k} has vertex indices {F[k].tolist()} outside [0, {len(V) - 1}]"
            f" ({out.size} such triangles)",
        )
    nonfinite = np.flatnonzero(~np.isfinite(V).all(axis=1))
    if nonfinite.size:
        i = int(nonfinite[0])
        raise _fail(
            path,
            name,
            f"vertex {i} has a non-finite position {V[i].tolist()} ({nonfinite.size} such"
            " vertices)",
        )
    flat = _degenerate_face(V, F)
    if flat is not None:
        k, what, count = flat
        if path is not None and "repeats vertex" in what:
            what += " (a repeated vertex, or two coincident vertices: reading merges them)"
        raise _fail(
            path,
            name,
            f"triangle {k} {what}: it has zero area ({count} degenerate triangle(s));"
            " remove or repair degenerate triangles and coincident vertices before meshing",
        )
    used = np.unique(V[np.unique(F)], axis=0)
    if len(used) < 4:
        raise _fail(
            path,
            name,
            f"the triangles use only {len(used)} distinct vertex position(s); a surface"
            " enclosing a volume needs at least 4",
        )
    centred = used - used.mean(axis=0)
    normal = np.linalg.svd(centred, full_matrices=False)[2][-1]
    thickness = float(np.ptp(centred @ normal))
    diagonal = float(np.linalg.norm(used.max(axis=0) - used.min(axis=0)))
    if thickness <= FLAT_TOL * diagonal:
        normal = (np.round(normal, 6) + 0.0).tolist()  # + 0.0: no "-0.0"
        raise _fail(
            path,
            name,
            f"all {len(used)} vertices lie in one plane (normal {normal},"
            f" thickness {thickness:.3g} for a bounding-box diagonal of {diagonal:.3g}):"
            " the surface encloses no volume to fill with tets",
        )


def _as_surface(surface: str | os.PathLike[str] | Surface, name: str | None) -> tuple[Surface, str]:
    """(V (p,3), F (q,3)) and a name from a file or a (V, F) tuple, checked
    (`check_surface`) and merged."""
    if isinstance(surface, (str, os.PathLike)):
        p = Path(surface)
        stem = p.with_suffix("").stem if p.suffix.lower() == ".gz" else p.stem
        V, F = read_surface(surface)
        check_surface(V, F, name or stem, path=p)
        return (V, F), name or stem
    name = name or "surface"
    try:
        V, F = surface
    except (TypeError, ValueError):
        raise ParameterError("surface must be a path or a (V, F) tuple") from None
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F)
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3:
        raise MeshError(f"{name}: V must be (p,3) and F (q,3), got {V.shape}, {F.shape}")
    if F.size and not np.issubdtype(F.dtype, np.integer):
        raise MeshError(f"{name}: triangle indices must be integers, got {F.dtype}")
    F = F.astype(np.int64)
    check_surface(V, F, name)
    return merge_duplicate_vertices(V, F), name


def _solid_only(
    nodes: np.ndarray, elems: np.ndarray, V: np.ndarray, F: np.ndarray, say: Callable[[str], None]
) -> np.ndarray:
    """The tets (m',4) of a mesher's ``elems`` (m,4) that are not in a hole of the
    surface (V, F): where shells bound holes (`cavities`), a tet whose centroid the
    surface, each body facing out and each hole in, winds about less than 1/2 times is
    dropped. Both meshers fill every region a surface bounds: a hollow box came out
    solid (volume 1.0 instead of 0.488)."""
    holes = cavities(V, F)
    elems = np.asarray(elems, dtype=np.int64)
    if not holes:
        return elems
    nodes = np.asarray(nodes, dtype=np.float64)
    faces = outward_faces(V, F, holes)
    inside = winding_numbers(V, faces, nodes[elems[:, :4]].mean(axis=1)) > 0.5
    say(f"dropped {int((~inside).sum())} tets in the {len(holes)} hole(s) the surface bounds")
    return elems[inside]


def _oriented(nodes: np.ndarray, elems: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop unused nodes and swap two nodes of every negatively oriented tet."""
    nodes = np.asarray(nodes, dtype=np.float64)
    elems = np.asarray(elems, dtype=np.int64)[:, :4]
    nodes, elems, _ = drop_unused_nodes(nodes, elems)
    neg = signed_volumes(nodes, elems) < 0
    elems[neg, 2], elems[neg, 3] = elems[neg, 3].copy(), elems[neg, 2].copy()
    return nodes, elems


def _degenerate(nodes: np.ndarray, elems: np.ndarray) -> np.ndarray:
    """Indices of tets with |volume| <= VOLUME_TOL * (longest edge)^3."""
    P = nodes[elems]
    pairs = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]
    longest = np.max([np.linalg.norm(P[:, i] - P[:, j], axis=1) for i, j in pairs], axis=0)
    vol = np.abs(signed_volumes(nodes, elems))
    return np.flatnonzero(vol <= VOLUME_TOL * longest**3)


def _validated(nodes: np.ndarray, elems: np.ndarray, name: str, mesher: str) -> TetMesh:
    """A `TetMesh` of the mesher's output, or MeshError saying what is wrong with it."""
    if elems.ndim != 2 or len(elems) == 0:
        raise MeshError(f"{name}: {mesher} returned no tetrahedra")
    nodes, elems = _oriented(nodes, elems)
    flat = _degenerate(nodes, elems)
    if flat.size:
        raise MeshError(
            f"{name}: {mesher} output has {flat.size} zero-volume tet(s) of {len(elems)}"
            f" (first: tet {flat[0]}, volume {abs(signed_volumes(nodes, elems[flat[:1]]))[0]:.2e})"
        )
    mesh = TetMesh(nodes, elems, name=name)
    mesh.boundary_faces  # noqa: B018 - the boundary check raises here, not later
    return mesh


@contextlib.contextmanager
def _scratch_folder() -> Iterator[None]:
    """Run a mesher in a temporary working folder: TetGen leaves ``_skipped.node`` and
    ``_skipped.face`` there on a self-intersecting surface, fTetWild a
    ``__tracked_surface.stl``; the user's folder is left as it was. (chdir is
    process-wide: not for threads.)"""
    with tempfile.TemporaryDirectory(prefix="nnwarp-mesher-") as scratch:
        with contextlib.chdir(scratch):
            yield


MESHING_DIAGONAL = 1.0
"""The bounding-box diagonal (to a factor of two) a surface is meshed at. The shipped
bunny with a target of 3,000 tets gave 2,709-2,858 TetGen tets at every scale from 1e-6
to 1e6 so; at 0.25 (the bunny's own size) its decimation still depended on the scale
within the factor of two: 3,079 to 12,669 tets, and fTetWild at two of four scales."""


def _unit(V: np.ndarray) -> float:
    """The power of two that scales V (p,3) to a diagonal of about `MESHING_DIAGONAL`
    (1 for a point)."""
    diagonal = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    return 2.0 ** round(np.log2(diagonal / MESHING_DIAGONAL)) if diagonal > 0 else 1.0


def _volume(V: np.ndarray, F: np.ndarray, name: str) -> float:
    """The volume a target tet count is spread over: the one the surface encloses, or,
    where it is not a closed manifold (no enclosed volume: the formula's value moved
    with the origin, 0.03 to 32.7 for one open box, and 0 divided by zero), its convex
    hull's. A MeshError where that is 0."""
    try:
        check_closed_manifold(V, F, name)
        volume = enclosed_volume(V, outward_faces(V, F))  # (a surface's winding may be mixed)
    except MeshError:
        from scipy.spatial import ConvexHull, QhullError

        try:
            volume = float(ConvexHull(V).volume)
        except QhullError:
            volume = 0.0
    if not volume > 0:
        raise MeshError(f"{name}: the surface encloses no volume to fill with tets")
    return float(volume)


def _tetgen(
    V: np.ndarray, F: np.ndarray, max_volume: float | None, min_ratio: float | None
) -> tuple[np.ndarray, np.ndarray]:
    import tetgen

    options: dict[str, object] = {"quiet": True, "quality": min_ratio is not None}
    if min_ratio is not None:
        options["minratio"] = float(min_ratio)
    if max_volume is not None:
        options.update(fixedvolume=True, maxvolume=float(max_volume))
    try:
        with _scratch_folder():
            nodes, elems, *_ = tetgen.TetGen(V, F.astype(np.int32)).tetrahedralize(**options)
    except RuntimeError as exc:
        raise MeshError(f"TetGen failed: {exc}") from None
    return np.asarray(nodes), np.asarray(elems)


def _ftetwild(
    V: np.ndarray, F: np.ndarray, edge_length: float | None
) -> tuple[np.ndarray, np.ndarray]:
    try:
        import pytetwild
    except ImportError:
        raise MeshError("fTetWild is not installed: pip install 'nnwarp[mesh]'") from None
    kw: dict[str, object] = {"quiet": True}
    if edge_length is not None:
        kw["edge_length_abs"] = float(edge_length)
    try:
        with _scratch_folder():
            nodes, elems = pytetwild.tetrahedralize(V, F.astype(np.int32), **kw)
    except Exception as exc:  # the C++ side raises RuntimeError or others
        raise MeshError(f"fTetWild failed: {type(exc).__name__}: {exc}") from None
    return np.asarray(nodes), np.asarray(elems)


def _decimate(
    V: np.ndarray,
    F: np.ndarray,
    wanted: int,
    name: str,
    progress: Callable[[str], None] | None,
    unit: float = 1.0,
) -> tuple[np.ndarray, np.ndarray, bool]:
    """Decimate to about ``wanted`` triangles, trying to keep a closed manifold surface so:
    an edge collapse can pinch two sheets together, so a result that is no longer closed
    and manifold is redone 1.5 times finer (three tries in all). V is in units of
    ``unit`` (`tetrahedralize` meshes at a diagonal of about `MESHING_DIAGONAL`), which messages
    undo.

    Returns
    -------
    V (p',3), F (q',3) : the decimated surface (the last try).
    kept : False when the input was closed and manifold and no try kept it so.
    """
    try:
        check_closed_manifold(V, F, name)
        closed = True
    except MeshError:
        closed = False
    for _ in range(3):
        with _heartbeat(progress, f"decimating {len(F)} triangles to about {wanted}"):
            V2, F2 = decimate_surface(V, F, wanted)
        if not closed:
            return V2, F2, True
        try:
            check_closed_manifold(V2 * unit, F2, name)  # (its message in the surface's units)
            return V2, F2, True
        except MeshError as exc:
            if progress is not None:
                progress(f"decimated surface not manifold ({exc}); decimating less")
        if 1.5 * wanted * 1.2 >= len(F):
            break
        wanted = int(1.5 * wanted)
    return V2, F2, False


def tetrahedralize(
    surface: str | os.PathLike[str] | Surface,
    target_tets: int | None = None,
    edge_length: float | None = None,
    min_ratio: float | None = 1.5,
    mesher: str = "auto",
    name: str | None = None,
    progress: Callable[[str], None] | None = None,
) -> tuple[TetMesh, MeshingReport]:
    """Fill a triangle surface with valid tets: TetGen, else fTetWild (see the module).

    Parameters
    ----------
    surface : a surface file (`read_surface`) or a ``(V (p,3), F (q,3))`` tuple.
    target_tets : wanted number of tets N (approximate, within about 30 %), or None.
    edge_length : wanted mean tet edge L in the surface's length units, or None; give at
        most one of the two. With neither, TetGen meshes with quality only and fTetWild
        with its default edge (1/20 of the bounding-box diagonal).
    min_ratio : TetGen's radius-edge quality bound (``-q``), > 1; None for none.
    mesher : "auto" (TetGen, then fTetWild where TetGen fails), "tetgen" or "ftetwild".
    name : mesh name; default the file stem or ``"surface"``.
    progress : called with one line per stage (as each mesher call starts and ends).

    Returns
    -------
    mesh : TetMesh with positively oriented, non-degenerate tets.
    report : `MeshingReport`: which mesher ran, why, sizes and time.

    Raises
    ------
    MeshFileError
        If the surface file cannot be read, or is no surface a mesher can fill
        (`check_surface`: flat, degenerate triangles, too few vertices; names the file).
    MeshError
        If no mesher gives a valid mesh; names each mesher's failure. For a ``(V, F)``
        tuple, also on what `check_surface` refuses.
    ParameterError
        On a bad target, quality bound or mesher name.
    """
    t0 = time.perf_counter()
    if mesher not in MESHERS:
        raise ParameterError(f"mesher must be one of {', '.join(MESHERS)}, got {mesher!r}")
    if target_tets is not None and edge_length is not None:
        raise ParameterError("give target_tets or edge_length, not both")
    if target_tets is not None and not (int(target_tets) == target_tets and target_tets >= 1):
        raise ParameterError(f"target_tets must be a positive integer, got {target_tets}")
    if edge_length is not None and not (np.isfinite(edge_length) and edge_length > 0):
        raise ParameterError(f"edge_length must be positive, got {edge_length}")
    if min_ratio is not None and not (np.isfinite(min_ratio) and min_ratio > 1):
        raise ParameterError(f"min_ratio must be > 1, got {min_ratio}")
    report = MeshingReport()

    def say(line: str) -> None:
        report.log.append(line)
        if progress is not None:
            progress(line)

    (V, F), name = _as_surface(surface, name)
    report.input_faces = len(F)
    say(f"{name}: {len(V)} vertices, {len(F)} triangles")
    # Meshed at a diagonal of about MESHING_DIAGONAL, scaled by a power of two (exact
    # both ways): the decimation's and fTetWild's tolerances are absolute, so the same
    # bunny in mm gave 3.4 x the target from fTetWild in 148 s, and in um crashed it.
    unit = _unit(V)
    V = V / unit
    if edge_length is not None:
        edge_length = edge_length / unit
    volume = _volume(V, F, name)
    if target_tets is not None:
        edge_length = float((_REGULAR * volume / target_tets) ** (1.0 / 3.0))
    report.edge_length = None if edge_length is None else edge_length * unit
    if edge_length is not None:
        # Triangles of the target edge on the surface (equilateral: sqrt(3)/4 L^2 each);
        # a surface much finer than that is decimated, or the mesh cannot be that coarse.
        wanted = surface_area(V, F) / (np.sqrt(3.0) / 4.0 * edge_length**2)
        if target_tets is not None:
            # TetGen's quality refinement makes about 10 tets per boundary triangle of a
            # simplified surface, whatever the volume bound: that bounds the count.
            wanted = min(wanted, target_tets / TETS_PER_FACE)
        wanted = max(MIN_FACES, int(wanted))
        if len(F) > 1.5 * wanted:
            V2, F2, kept = _decimate(V, F, wanted, name, progress, unit)
            if kept or mesher != "tetgen":
                # A pinched decimation goes to fTetWild, which meshes it at the target size.
                V, F = V2, F2
                say(f"decimated to {len(F)} triangles" + ("" if kept else ", not manifold"))
            else:
                say("decimation did not keep the surface manifold; TetGen meshes the input")
    report.meshed_faces = len(F)

    failures: list[str] = []
    mesh = None
    if mesher in ("auto", "tetgen"):
        try:
            check_closed_manifold(V * unit, F, name)  # (its message in the surface's units)
            max_volume = (
                None if edge_length is None else BOUND_OVER_MEAN * edge_length**3 / _REGULAR
            )
            bound = "none" if max_volume is None else f"{max_volume * unit**3:.4g}"
            with _heartbeat(progress, f"TetGen (max tet volume {bound})"):
                nodes, elems = _tetgen(V, F, max_volume, min_ratio)
                for _ in range(3 if target_tets is not None else 0):
                    # -a bounds the largest tet, not the mean: scale it by the count found.
                    ratio = len(elems) / target_tets
                    if abs(np.log(ratio)) <= np.log(1.25) or not len(elems):
                        break
                    say(f"TetGen gave {len(elems)} tets; scaling the volume bound by {ratio:.2f}")
                    max_volume *= ratio
                    again = _tetgen(V, F, max_volume, min_ratio)
                    if abs(np.log(len(again[1]) / target_tets)) >= abs(np.log(ratio)):
                        break  # quality-bound: the volume bound no longer helps
                    nodes, elems = again
            elems = _solid_only(nodes, elems, V, F, say)
            mesh = _validated(nodes * unit, elems, name, "TetGen")
            report.mesher = "tetgen"
        except MeshError as exc:
            reason = str(exc).removeprefix(f"{name}: ")
            failures.append(f"TetGen: {reason}")
            report.fallback_reason = reason
            if mesher == "tetgen":
                raise MeshError(f"{name}: {reason}") from None
            say(f"TetGen not used: {reason}")
    if mesh is None:
        try:
            edge = "default" if edge_length is None else f"{edge_length * unit:.4g}"
            with _heartbeat(progress, f"fTetWild (edge length {edge})"):
                nodes, elems = _ftetwild(
                    V, F, None if edge_length is None else FTETWILD_EDGE * edge_length
                )
            elems = _solid_only(nodes, elems, V, F, say)
            mesh = _validated(nodes * unit, elems, name, "fTetWild")
            report.mesher = "ftetwild"
        except MeshError as exc:
            failures.append(f"fTetWild: {str(exc).removeprefix(f'{name}: ')}")
            raise MeshError(f"{name}: no valid mesh; " + "; ".join(failures)) from None
    report.tets, report.nodes = mesh.n_tets, mesh.n_nodes
    report.seconds = time.perf_counter() - t0
    say(f"{report.mesher}: {mesh.n_tets} tets, {mesh.n_nodes} nodes in {report.seconds:.1f} s")
    ratio = None if target_tets is None else mesh.n_tets / target_tets
    if ratio is not None and not TARGET_SPREAD[0] <= ratio <= TARGET_SPREAD[1]:
        cure = "" if report.mesher == "tetgen" else " (or --mesher tetgen on a closed manifold)"
        warnings.warn(
            f"{name}: {report.mesher} gave {mesh.n_tets} tets for a target of {target_tets}"
            f" ({ratio:.2g} x); give --edge-length for another size{cure}",
            stacklevel=2,
        )
    return mesh, report


def tetrahedralize_surface(
    surface: str | os.PathLike[str] | Surface,
    max_volume: float | None = None,
    min_ratio: float | None = 1.5,
    name: str | None = None,
) -> TetMesh:
    """Fill a closed triangle surface with tets using TetGen only (see `tetrahedralize`
    for the route with a fallback and a target size).

    Parameters
    ----------
    surface : a surface file (see `read_surface`) or a ``(V (p,3), F (q,3))`` tuple.
    max_volume : target largest tet volume (TetGen ``-a``), in the surface's length
        units cubed; None for no limit. TetGen's final smoothing can leave a few tets
        slightly (about 20 %) above it.
    min_ratio : largest allowed radius-edge ratio (TetGen ``-q``), > 1; None turns off
        quality refinement (fastest, coarsest mesh: no Steiner points beyond those needed).
    name : mesh name; default the file stem or ``"surface"``.

    Returns
    -------
    TetMesh with positively oriented tets.

    Raises
    ------
    MeshError
        If the surface is one no mesher can fill (`check_surface`; a `MeshFileError`
        naming the file for a file), is not closed and edge-manifold (names an edge), or
        TetGen fails (e.g. on a self-intersecting surface).
    ParameterError
        On ``max_volume <= 0`` or ``min_ratio <= 1``.
    """
    (V, F), name = _as_surface(surface, name)
    if max_volume is not None and not (np.isfinite(max_volume) and max_volume > 0):
        raise ParameterError(f"max_volume must be positive, got {max_volume}")
    if min_ratio is not None and not (np.isfinite(min_ratio) and min_ratio > 1):
        raise ParameterError(f"min_ratio must be > 1, got {min_ratio}")
    check_closed_manifold(V, F, name)
    try:
        nodes, elems = _tetgen(V, F, max_volume, min_ratio)
    except MeshError as exc:
        raise MeshError(f"{name}: {exc}") from None
    if elems.ndim != 2 or len(elems) == 0:
        raise MeshError(f"{name}: TetGen returned no tetrahedra")
    nodes, elems = _oriented(nodes, elems)
    return TetMesh(nodes, elems, name=name)

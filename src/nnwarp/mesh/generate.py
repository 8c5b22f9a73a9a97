"""Procedural beams: unions of axis-aligned boxes on a hex grid, split into tets.

Every occupied grid cell is split into six tets along its main diagonal (the Kuhn or
Freudenthal split): tet ``p`` for a permutation ``p`` of the axes is the path
``v000 -> +e_p0 -> +e_p1 -> +e_p2 = v111``. Each cell face is then cut along the diagonal
through its lowest and highest corners, and neighbouring cells see the same diagonal, so
the split is conforming on the whole grid.

Shapes are built in a reference box union and then, for ``tapered``, ``twisted``,
``bent``, ``Y`` and ``arrow``, moved by a smooth (or piecewise affine)
orientation-preserving map of the positions; the tets keep their connectivity. Beams
lie along +x with the anchor end (the face at min x) unchanged by every map.
`beam_shape_domains` gives the generator's own split of a shape into its parts (stem,
arms), one label a tet.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from itertools import permutations
from typing import Any

import numpy as np

from nnwarp.errors import MeshError, ParameterError
from nnwarp.mesh.tetmesh import TetMesh, signed_volumes

BEAM_KINDS = ("box", "T", "L", "cross", "Y", "arrow", "tapered", "twisted", "bent")

Vec3 = tuple[float, float, float]
IVec3 = tuple[int, int, int]


def _kuhn_tets() -> np.ndarray:
    """(6,4) local corner ids (bit 0 = x, 1 = y, 2 = z) of the Kuhn split, positive."""
    corners = np.array([[(c >> a) & 1 for a in range(3)] for c in range(8)], dtype=float)
    out = []
    for perm in permutations(range(3)):
        ids = [0]
        for a in perm:
            ids.append(ids[-1] | (1 << a))
        out.append(ids)
    tets = np.array(out, dtype=np.int64)
    vol = signed_volumes(corners, tets)
    neg = vol < 0
    tets[neg, 2], tets[neg, 3] = tets[neg, 3].copy(), tets[neg, 2].copy()
    return tets


_KUHN = _kuhn_tets()

SPLITS = ("kuhn", "mirrored")
"""How `voxel_mesh` cuts a cell into six tets: "kuhn", every cell alike along its
(0,0,0)-(1,1,1) diagonal; "mirrored", each cell reflected along every axis whose cell
index is odd (Kuhn's split mirrored cell by cell, still conforming: a face's diagonal
depends only on the reflections across it, which its two cells share). The uniform
split is chiral: it couples bending to the other directions (the 24 x 4 x 4 training
beam sagging under gravity moves 0.107 out of its plane, linear and Neo-Hookean alike,
at E = 1e4 and a tip sag of 1.5); mirrored, a box with an even number of cells across is
its own mirror image about its mid-planes (its u_z is the symmetric Poisson contraction,
max 0.009, mean 0), so a beam pressed onto an obstacle does not roll off sideways."""


def check_split(split: str) -> str:
    """A `SPLITS` name, or ParameterError listing them."""
    if split not in SPLITS:
        raise ParameterError(f"unknown split {split!r}; choose from {', '.join(SPLITS)}")
    return split


def voxel_mesh(
    occupied: np.ndarray,
    spacing: Sequence[float] = (1.0, 1.0, 1.0),
    origin: Sequence[float] = (0.0, 0.0, 0.0),
    name: str = "voxels",
    split: str = "kuhn",
) -> TetMesh:
    """Tet mesh of the occupied cells of a regular hex grid, six tets a cell.

    Parameters
    ----------
    occupied : (a,b,c) bool array; cell (i,j,k) spans
        ``origin + spacing * [(i,j,k), (i+1,j+1,k+1)]``.
    spacing : (3,) positive cell size along x, y, z.
    origin : (3,) position of grid corner (0,0,0).
    name : mesh name.
    split : how a cell is cut (`SPLITS`): "kuhn" (default) or "mirrored".

    Returns
    -------
    TetMesh with 6 * (number of occupied cells) positively oriented tets and only the
    grid nodes that touch an occupied cell.
    """
    occ = np.asarray(occupied, dtype=bool)
    h = np.asarray(spacing, dtype=np.float64)
    o = _check_point(origin, "origin")
    if occ.ndim != 3:
        raise ParameterError(f"occupied must be a 3-d array of cells, got shape {occ.shape}")
    if h.shape != (3,) or not (np.isfinite(h) & (h > 0)).all():
        raise ParameterError(f"spacing must be 3 finite positive numbers, got {spacing}")
    if not occ.any():
        raise ParameterError(f"{name}: no occupied cells")
    a, b, c = occ.shape
    cells = np.argwhere(occ)  # (k,3)
    offsets = np.array([[(q >> ax) & 1 for ax in range(3)] for q in range(8)])
    corner_ijk = cells[:, None, :] + offsets[None, :, :]  # (k,8,3)
    dims = np.array([a + 1, b + 1, c + 1])
    corner_id = np.ravel_multi_index(corner_ijk.reshape(-1, 3).T, dims).reshape(-1, 8)
    if check_split(split) == "kuhn":
        tets = corner_id[:, _KUHN].reshape(-1, 4)
    else:  # local corner bit a flipped where the cell index along a is odd
        odd = cells & 1
        flip = odd[:, 0] | (odd[:, 1] << 1) | (odd[:, 2] << 2)  # (k,)
        local = _KUHN[None, :, :] ^ flip[:, None, None]  # (k,6,4)
        tets = np.take_along_axis(corner_id, local.reshape(len(cells), -1), axis=1)
        tets = tets.reshape(len(cells), 6, 4)
        mirrored = odd.sum(axis=1) % 2 == 1  # an odd number of reflections turns a tet
        tets[mirrored, :, 2], tets[mirrored, :, 3] = tets[mirrored, :, 3], tets[mirrored, :, 2]
        tets = tets.reshape(-1, 4)
    used, tets = np.unique(tets, return_inverse=True)
    tets = tets.reshape(-1, 4)
    ijk = np.stack(np.unravel_index(used, dims), axis=1)
    X = o + ijk * h
    return TetMesh(X, tets, name=name)


MAX_CELLS = 2_000_000
"""Most grid cells a generator builds (12 million tets): more would not fit in memory
(about 2 kB a tet once simulated), so it is refused up front."""


def box_union(
    boxes: Sequence[tuple[Sequence[int], Sequence[int]]],
    spacing: Sequence[float],
    origin: Sequence[float] = (0.0, 0.0, 0.0),
    name: str = "boxes",
    split: str = "kuhn",
) -> TetMesh:
    """Tet mesh of a union of boxes given in integer grid-cell coordinates.

    Parameters
    ----------
    boxes : list of ``(lo, hi)`` pairs of (3,) int cell coordinates; a box covers the
        cells ``lo <= (i,j,k) < hi`` (coordinates may be negative).
    spacing : (3,) positive cell size.
    origin : (3,) position of grid point (0,0,0).
    name : mesh name.
    split : how a cell is cut (`SPLITS`).

    Returns
    -------
    TetMesh of the union (see `voxel_mesh`).
    """
    if not boxes:
        raise ParameterError(f"{name}: no boxes")
    lo_hi = [(np.asarray(lo, dtype=np.int64), np.asarray(hi, dtype=np.int64)) for lo, hi in boxes]
    for k, (lo, hi) in enumerate(lo_hi):
        if lo.shape != (3,) or hi.shape != (3,) or not (hi > lo).all():
            raise ParameterError(f"{name}: box {k} needs lo < hi, each of 3 ints")
    low = np.min([lo for lo, _ in lo_hi], axis=0)
    high = np.max([hi for _, hi in lo_hi], axis=0)
    # at most MAX_CELLS occupied (a long arm of a shape passed the stem's check and ended
    # in a MemoryError), and a bounding grid of at most 25 bytes a cell of those
    boxed = sum(int(np.prod(hi - lo)) for lo, hi in lo_hi)  # >= the occupied cells
    grid = int(np.prod(high - low))
    if min(boxed, grid) > MAX_CELLS or grid > 25 * MAX_CELLS:
        raise ParameterError(
            f"{name}: its boxes span {grid:,} grid cells ({boxed:,} in the boxes); at most"
            f" {MAX_CELLS:,} cells are generated (a bigger mesh would not fit in memory)"
        )
    occ = np.zeros(high - low, dtype=bool)
    for lo, hi in lo_hi:
        s = tuple(slice(int(a), int(b)) for a, b in zip(lo - low, hi - low, strict=True))
        occ[s] = True
    occupied = int(occ.sum())
    if occupied > MAX_CELLS:
        raise ParameterError(
            f"{name}: {occupied:,} grid cells ({6 * occupied:,} tets); at most"
            f" {MAX_CELLS:,} cells are generated (a bigger mesh would not fit in memory)"
        )
    h = np.asarray(spacing, dtype=np.float64)
    origin = np.asarray(origin, dtype=np.float64) + low * h
    return voxel_mesh(occ, h, origin, name=name, split=split)


def _check_resolution(resolution: Sequence[int]) -> IVec3:
    r = tuple(int(v) for v in resolution)
    if len(r) != 3 or min(r) < 1 or any(v != float(w) for v, w in zip(r, resolution, strict=True)):
        raise ParameterError(f"resolution must be 3 positive ints, got {resolution}")
    cells = r[0] * r[1] * r[2]
    if cells > MAX_CELLS:
        raise ParameterError(
            f"resolution {list(r)} is {cells:,} grid cells ({6 * cells:,} tets); at most"
            f" {MAX_CELLS:,} cells are generated (a bigger mesh would not fit in memory)"
        )
    return r  # type: ignore[return-value]


def _check_point(point: Sequence[float], what: str) -> np.ndarray:
    """(3,) float64 of a position argument (``center``, ``origin``); ParameterError
    naming it where it is not 3 finite numbers (numpy's broadcast error before)."""
    try:
        p = np.asarray(point, dtype=np.float64)
    except (TypeError, ValueError):
        p = np.zeros(0)
    if p.shape != (3,) or not np.isfinite(p).all():
        raise ParameterError(f"{what} must be 3 finite numbers, got {point!r}")
    return p


def _check_size(size: Sequence[float]) -> np.ndarray:
    s = np.asarray(size, dtype=np.float64)
    if s.shape != (3,) or not (np.isfinite(s) & (s > 0)).all():
        raise ParameterError(f"size must be 3 positive numbers, got {size}")
    return s


def box_beam(
    size: Sequence[float] = (6.0, 1.0, 1.0),
    resolution: Sequence[int] = (18, 3, 3),
    center: Sequence[float] = (0.0, 0.0, 0.0),
    name: str = "box_beam",
) -> TetMesh:
    """A box beam, by default the authors' training beam [-3,3] x [-0.5,0.5]^2.

    Parameters
    ----------
    size : (3,) edge lengths along x, y, z.
    resolution : (3,) number of grid cells along x, y, z.
    center : (3,) centre of the box.
    name : mesh name.

    Returns
    -------
    TetMesh with ``prod(resolution + 1)`` nodes and ``6 * prod(resolution)`` tets.
    """
    s = _check_size(size)
    r = _check_resolution(resolution)
    c = _check_point(center, "center")
    return voxel_mesh(np.ones(r, dtype=bool), s / np.array(r), c - s / 2, name=name)


def quarter_annulus(
    inner: float = 1.0,
    outer: float = 2.0,
    height: float = 0.1,
    resolution: Sequence[int] = (8, 12, 1),
    name: str = "quarter_annulus",
) -> TetMesh:
    """A quarter of a thick-walled tube: inner <= r <= outer, 0 <= theta <= pi/2,
    0 <= z <= height, structured in (r, theta, z).

    The (r, theta, z) grid is split into Kuhn tets (`voxel_mesh`) and mapped to
    (r cos theta, r sin theta, z); the map's Jacobian is r > 0, so every tet stays
    positive (checked). The end faces lie exactly on the planes x = 0 (theta = pi/2) and
    y = 0 (theta = 0): symmetry planes of the whole tube (Lame's thick cylinder).

    Parameters
    ----------
    inner, outer : radii a < b.
    height : thickness along z, > 0.
    resolution : (3,) cells along r, theta, z.
    name : mesh name.

    Returns
    -------
    TetMesh with ``prod(resolution + 1)`` nodes and ``6 * prod(resolution)`` tets.
    """
    if not (math.isfinite(inner) and math.isfinite(outer) and 0 < inner < outer):
        raise ParameterError(f"quarter annulus radii need 0 < inner < outer, got {inner}, {outer}")
    if not (math.isfinite(height) and height > 0):
        raise ParameterError(f"quarter annulus height must be > 0, got {height}")
    nr, nt, nz = _check_resolution(resolution)
    grid = voxel_mesh(np.ones((nr, nt, nz), dtype=bool), (1.0, 1.0, 1.0), name=name)
    ijk = np.rint(grid.X).astype(np.int64)
    r = inner + (outer - inner) * ijk[:, 0] / nr
    theta = 0.5 * np.pi * ijk[:, 1] / nt
    X = np.stack([r * np.cos(theta), r * np.sin(theta), height * ijk[:, 2] / nz], axis=1)
    X[ijk[:, 1] == nt, 0] = 0.0  # exactly on the symmetry planes
    X[ijk[:, 1] == 0, 1] = 0.0
    vol = signed_volumes(X, grid.tets)
    if not (vol > 0).all():
        raise MeshError(f"{name}: {int((vol <= 0).sum())} tets not positive; refine theta")
    return TetMesh(X, grid.tets, name=name)


def _cells(length: float, h: float, what: str) -> int:
    n = int(round(length / h))
    if n < 1:
        raise ParameterError(f"{what} {length} is shorter than one grid cell ({h})")
    return n


_Box = tuple[tuple[int, int, int], tuple[int, int, int]]


def _shape_boxes(
    kind: str, r: IVec3, s: np.ndarray, arm_length: float | None
) -> tuple[list[_Box], list[list[_Box]]]:
    """Grid-cell boxes of a reference (unmapped) beam shape and of its domains.

    Parameters
    ----------
    kind : a `BEAM_KINDS` name; r : (3,) stem cells; s : (3,) stem size;
    arm_length : see `beam_shape`.

    Returns
    -------
    boxes : the ``(lo, hi)`` cell boxes whose union is the shape (`box_union`).
    parts : one list of disjoint boxes per domain; together they tile the shape, and a
        cell belongs to the first part whose boxes hold it.
    """
    nx, ny, nz = r
    stem: _Box = ((0, 0, 0), (nx, ny, nz))
    if kind in ("box", "tapered", "twisted", "bent"):
        return [stem], [[stem]]
    h = s / np.array(r)
    arm = s[0] / 3 if arm_length is None else float(arm_length)
    if not (np.isfinite(arm) and arm > 0):  # (inf: an OverflowError counting its cells)
        raise ParameterError(f"arm_length must be finite and positive, got {arm_length}")
    na = _cells(arm, h[1], "arm_length")
    t = int(round(s[1] / h[0]))  # the bar is one stem width (size[1]) thick in x
    if t < 1:
        raise ParameterError(
            f"a {kind} shape's bar is one stem width ({s[1]:g}) thick along x, less than one"
            f" grid cell ({h[0]:g}): use resolution[0] >= {int(np.floor(0.5 * s[0] / s[1])) + 1}"
            f" (it is {nx})"
        )
    t = min(t, nx)
    x0 = nx - t if kind != "cross" else (nx - t) // 2
    left = 0 if kind == "L" else -na
    bar: _Box = ((x0, left, 0), (x0 + t, ny + na, nz))
    minus: _Box = ((x0, -na, 0), (x0 + t, 0, nz))
    plus: _Box = ((x0, ny, 0), (x0 + t, ny + na, nz))
    if kind == "L":
        parts = [[stem], [plus]]
    elif kind == "cross":
        parts = [[((0, 0, 0), (x0 + t, ny, nz))], [((x0 + t, 0, 0), (nx, ny, nz))], [minus], [plus]]
    else:
        parts = [[stem], [minus], [plus]]
    return [stem, bar], parts


def beam_shape(
    kind: str,
    resolution: Sequence[int] = (18, 3, 3),
    size: Sequence[float] = (6.0, 1.0, 1.0),
    center: Sequence[float] = (0.0, 0.0, 0.0),
    *,
    arm_length: float | None = None,
    y_angle: float = np.pi / 4,
    taper: float = 0.5,
    twist: float = np.pi / 2,
    bend: float = np.pi / 2,
    name: str | None = None,
    split: str = "kuhn",
) -> TetMesh:
    """A beam-like test shape along +x, anchored (by convention) at its min-x face.

    The stem is the box ``size`` centred at ``center`` with ``resolution`` cells; arms
    use the same cell size, so lengths are rounded to whole cells.

    Parameters
    ----------
    kind : one of ``BEAM_KINDS``:

        - ``"box"``: the stem alone (`box_beam`);
        - ``"T"``: a crossbar along y at the free (max-x) end, one stem width thick in x,
          sticking out ``arm_length`` on both sides;
        - ``"L"``: the same bar on the +y side only;
        - ``"cross"``: the crossbar at the middle of the stem;
        - ``"Y"``: a T whose arms are sheared forward (+x) by ``y_angle``;
        - ``"arrow"``: a T whose arms are swept backward (-x, toward the anchor end) by
          ``y_angle``, the mirror image of ``"Y"``;
        - ``"tapered"``: cross-section scaled linearly from 1 at min x to ``taper``;
        - ``"twisted"``: cross-section rotated about the x axis by an angle growing
          linearly from 0 to ``twist`` (radians);
        - ``"bent"``: x axis bent into a circular arc of angle ``bend`` (radians) in the
          xy plane, curving toward +y; the arc length stays ``size[0]``.
    resolution : (3,) cells of the stem along x, y, z.
    size : (3,) stem edge lengths.
    center : (3,) centre of the (reference) stem.
    arm_length : how far the T/L/cross/Y/arrow arms stick out past the stem; default
        ``size[0] / 3``.
    y_angle : shear angle of the Y arms (forward) and arrow arms (backward), in
        (0, pi/2) radians.
    taper : end-to-start cross-section scale of the tapered beam, > 0.
    twist : total twist angle of the twisted beam, radians.
    bend : arc angle of the bent beam, in (0, 2 pi) radians.
    name : mesh name; default ``f"beam_{kind}"``.
    split : how a grid cell is cut into tets (`SPLITS`).

    Returns
    -------
    TetMesh with positive tet volumes.

    Raises
    ------
    ParameterError
        On an unknown kind or parameters out of range (arrow arms swept behind the
        anchor end included).
    """
    if kind not in BEAM_KINDS:
        raise ParameterError(f"unknown beam kind {kind!r}, expected one of {BEAM_KINDS}")
    name = name or f"beam_{kind}"
    s = _check_size(size)
    r = _check_resolution(resolution)
    c = _check_point(center, "center")
    h = s / np.array(r)
    boxes, _ = _shape_boxes(kind, r, s, arm_length)
    mesh = box_union(boxes, h, c - s / 2, name=name, split=split)
    X = np.array(mesh.X)
    x_rel = (X[:, 0] - (c[0] - s[0] / 2)) / s[0]  # 0 at the anchor end, 1 at the tip
    y, z = X[:, 1] - c[1], X[:, 2] - c[2]

    if kind in ("Y", "arrow"):
        if not 0 < y_angle < np.pi / 2:
            raise ParameterError(f"y_angle must be in (0, pi/2), got {y_angle}")
        # The kinks at |y| = width/2 are grid planes, so the map is affine (a shear,
        # det 1) on every tet.
        sign = 1.0 if kind == "Y" else -1.0
        X[:, 0] += sign * np.tan(y_angle) * np.maximum(np.abs(y) - s[1] / 2, 0.0)
        back = c[0] - s[0] / 2
        if X[:, 0].min() < back - 1e-12 * s[0]:
            raise ParameterError(
                f"{name}: arrow arms swept by y_angle {y_angle:.3g} reach x ="
                f" {X[:, 0].min():.3g}, behind the anchor end x = {back:.3g}; use a"
                " smaller y_angle or arm_length"
            )
    elif kind == "tapered":
        if not (np.isfinite(taper) and taper > 0):
            raise ParameterError(f"taper must be positive, got {taper}")
        scale = 1.0 + (taper - 1.0) * x_rel
        X[:, 1] = c[1] + scale * y
        X[:, 2] = c[2] + scale * z
    elif kind == "twisted":
        if not np.isfinite(twist):
            raise ParameterError(f"twist must be finite, got {twist}")
        if abs(twist) > np.pi / 4 * r[0]:  # a layer of cells turns by more than 45 deg
            raise ParameterError(
                f"twist {twist:.6g} rad over {r[0]} cells along x turns a layer by"
                f" {abs(twist) / r[0]:.3g} rad, more than pi/4 (the mesh cannot follow"
                " it: 36 pi over 18 cells gave the straight box back); use resolution[0] >="
                f" {int(np.ceil(abs(twist) / (np.pi / 4)))} or a smaller twist"
            )
        th = twist * x_rel
        X[:, 1] = c[1] + np.cos(th) * y - np.sin(th) * z
        X[:, 2] = c[2] + np.sin(th) * y + np.cos(th) * z
    elif kind == "bent":
        if not 0 < bend < 2 * np.pi:
            raise ParameterError(f"bend must be in (0, 2 pi), got {bend}")
        radius = s[0] / bend
        if radius <= s[1] / 2:
            raise ParameterError(
                f"bend {bend} gives radius {radius:.3g}, not more than the half width"
                f" {s[1] / 2:.3g}; the beam would fold over itself"
            )
        th = x_rel * bend
        # Polar map of (arc length, y): Jacobian determinant (R - y) / R > 0.
        X[:, 0] = c[0] - s[0] / 2 + (radius - y) * np.sin(th)
        X[:, 1] = c[1] + radius - (radius - y) * np.cos(th)
    else:
        return mesh

    vol = signed_volumes(X, mesh.tets)
    if (vol <= 0).any():
        e = int(np.argmin(vol))
        raise MeshError(
            f"{name}: the {kind} map inverts tet {e} (volume {vol[e]:.3e}); use a finer"
            " resolution or a milder parameter"
        )
    try:
        return TetMesh(X, mesh.tets, name=name)
    except MeshError as exc:  # a map so strong that a tet is flat for its size
        knob = {"Y": "y_angle", "arrow": "y_angle", "tapered": "taper"}.get(kind, kind)
        raise MeshError(
            f"{name}: the {kind} map flattens a tet ({exc}); use a milder {knob} or a"
            " finer resolution"
        ) from None


def beam_shape_domains(
    kind: str,
    resolution: Sequence[int] = (18, 3, 3),
    size: Sequence[float] = (6.0, 1.0, 1.0),
    center: Sequence[float] = (0.0, 0.0, 0.0),
    *,
    arm_length: float | None = None,
    **shape: Any,
) -> np.ndarray:
    """The generator's own domain labels of a `beam_shape`: its stem and arms.

    Takes the same arguments as `beam_shape` and labels the tets of the mesh it returns,
    in the same order:

    - ``"box"``, ``"tapered"``, ``"twisted"``, ``"bent"``: one domain, 0;
    - ``"T"``, ``"Y"``, ``"arrow"``: 0 the stem (with the block where the arms join
      it), 1 the -y arm, 2 the +y arm;
    - ``"L"``: 0 the stem (with the joint), 1 the +y arm;
    - ``"cross"``: 0 the lower stem (anchor side, with the junction block), 1 the upper
      stem, 2 the -y arm, 3 the +y arm.

    Parameters
    ----------
    kind, resolution, size, center, arm_length : as in `beam_shape`.
    shape : `beam_shape`'s other keyword arguments (y_angle, taper, twist, bend, name).

    Returns
    -------
    (m,) int64 labels in [0, d), d the domain count above; every domain is non-empty
    and face-connected.

    Raises
    ------
    ParameterError
        As `beam_shape`; also for a cross whose stem is no longer than the crossbar is
        thick (it would have no upper stem).
    """
    mesh = beam_shape(kind, resolution, size, center, arm_length=arm_length, **shape)
    s = _check_size(size)
    r = _check_resolution(resolution)
    boxes, parts = _shape_boxes(kind, r, s, arm_length)
    ref = box_union(boxes, s / np.array(r), np.zeros(3), name="reference")
    # Grid point (0,0,0) is at the origin, and Kuhn tet centroids lie strictly inside
    # their cell, so the floor gives the cell.
    cell = np.floor(ref.X[ref.tets].mean(axis=1) / (s / np.array(r))).astype(np.int64)
    labels = np.full(ref.n_tets, -1, dtype=np.int64)
    for k in range(len(parts) - 1, -1, -1):
        for lo, hi in parts[k]:
            inside = ((cell >= np.array(lo)) & (cell < np.array(hi))).all(axis=1)
            labels[inside] = k
    counts = np.bincount(labels[labels >= 0], minlength=len(parts))
    if (labels < 0).any() or ref.n_tets != mesh.n_tets:  # pragma: no cover - internal
        raise MeshError(f"{mesh.name}: domain boxes do not tile the {kind} shape")
    if (counts == 0).any():
        raise ParameterError(
            f"{mesh.name}: domain {int(np.argmin(counts))} of the {kind} shape is empty"
            f" (resolution {tuple(r)}: the stem is no longer than the crossbar is thick)"
        )
    return labels

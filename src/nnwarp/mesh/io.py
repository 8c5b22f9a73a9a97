"""Reading and writing tetrahedral meshes and the files that go with them.

Formats read by `read_mesh`:

- TetGen ``.node`` / ``.ele`` (0- or 1-based; the base is the first node id in the
  ``.node`` file), given as either file or as the basename without extension;
- Vega ``.veg`` (``*VERTICES`` and ``*ELEMENTS`` / ``TET`` sections, 1-based);
- everything meshio reads that holds tetrahedra (Gmsh ``.msh`` 2.2 and 4.1, Medit
  ``.mesh``, VTK ``.vtu`` / ``.vtk``); the tetra cells are kept and surface, line and
  vertex cells beside them ignored. Other volume cells (hexahedra, wedges, pyramids,
  higher-order tets, polyhedra) are refused with a `MeshFileError` naming the type and
  count, since dropping them would drop part of the body.

In TetGen and Vega files the node ids and the tet ids must each run consecutively from 0
or 1 in file order: rows are numbered by their order, so a file whose ids skip, repeat or
go back is refused, naming the line, rather than read with rows under the wrong id.

Quadratic 10-node tets (TetGen ``.ele`` with 10 nodes a tet, meshio ``tetra10``) are
read as linear tets by their 4 corners, with a warning; their mid-edge nodes, in no
linear tet, are dropped (below).

Nodes that belong to no tet are dropped with a warning and the tets renumbered, because
`TetMesh` rejects unused nodes; the mesh keeps the old -> new map (`TetMesh.node_map`),
through which anchor files, which refer to the file's numbering, are read
(`nnwarp.mesh.anchors.anchors_from_file`). Those files, and a scene's node ids, number the
nodes as the mesh file does: from 1 for a TetGen or Vega file whose first node id is 1
(`TetMesh.index_base`, `TetMesh.from_file_nodes`). Domain files label tets, which keep
their order.

The NNWarp authors' side files are read by `read_anchor_dofs` (``*.constraint.txt``:
a count, then one constrained DOF ``3 * node + axis`` a line) and `read_domains`
(``*.domains.txt``: number of domains, number of tets, then one 0-based label a tet);
`write_domains` writes the latter.

Every reader also opens a gzip-compressed file: ``bunny.off.gz`` given as such, or
``bunny.off`` (or the TetGen basename) when only the ``.gz`` twin exists, which is how the
meshes shipped in the package are stored (`nnwarp.mesh.shipped`).

Every parse error raises `MeshFileError` naming the file and, where it applies, the line.
"""

from __future__ import annotations

import gzip
import io
import os
import re
import shlex
import tempfile
import warnings
from collections.abc import Mapping
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path
from typing import NamedTuple

import numpy as np

from nnwarp.errors import MeshError, MeshFileError, ParameterError
from nnwarp.files import atomic_path, atomic_paths, prepare_output_file
from nnwarp.mesh.tetmesh import TetMesh

MESHIO_READ_SUFFIXES = (".msh", ".mesh", ".vtu", ".vtk")
SURFACE_SUFFIXES = (".obj", ".off", ".stl", ".ply")
"""Triangle-surface files (`nnwarp.mesh.surface`): not tet meshes; `_resolve` says so."""
WRITE_SUFFIXES = (".vtu", ".vtk", ".msh", ".node", ".ele")

_Lines = list[tuple[int, list[str]]]


class _FileMesh(NamedTuple):
    """What a reader found: X (n,3) every node in the file, tets (m,4) 0-based, the id
    of the file's first node (0 or 1), a note for the warning about dropped nodes
    (quadratic tets read by their corners) or None, and the line of each node and tet
    in a text file (None for meshio's formats)."""

    X: np.ndarray
    tets: np.ndarray
    base: int = 0
    note: str | None = None
    node_lines: list[int] | None = None
    tet_lines: list[int] | None = None


# --------------------------------------------------------------------------------------
# small text-parsing helpers
# --------------------------------------------------------------------------------------


def on_disk(path: str | os.PathLike[str]) -> Path:
    """The file that holds ``path``: itself, else its gzip twin ``path.gz`` if only that exists.

    Parameters
    ----------
    path : a file name, with or without ``.gz``.

    Returns
    -------
    The path to open (it may not exist: the caller reports that).
    """
    p = Path(path)
    if p.exists() or p.suffix.lower() == ".gz" or not p.name:  # "/" or "." has no twin
        return p
    twin = p.with_name(p.name + ".gz")
    return twin if twin.exists() else p


def _exists(path: Path) -> bool:
    return on_disk(path).exists()


def _logical(path: Path) -> Path:
    """The name without a trailing ``.gz`` (whose suffix says the format)."""
    return path.with_suffix("") if path.suffix.lower() == ".gz" else path


def read_file_bytes(path: str | os.PathLike[str]) -> bytes:
    """The bytes of a file, decompressed if it (or its only twin) is gzip-compressed.

    Parameters
    ----------
    path : file name, with or without ``.gz`` (see `on_disk`).

    Returns
    -------
    The file's content.

    Raises
    ------
    MeshFileError
        If the file is missing, not a regular file, unreadable or a corrupt gzip file.
    """
    p = on_disk(path)
    _check_regular(p)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise MeshFileError(Path(path), "file not found") from None
    except OSError as exc:
        raise MeshFileError(p, f"cannot read file ({exc})") from None
    if p.suffix.lower() == ".gz":
        try:
            return gzip.decompress(data)
        except (OSError, EOFError, gzip.BadGzipFile) as exc:
            raise MeshFileError(p, f"corrupt gzip file ({exc})") from None
    return data


def _check_regular(path: Path) -> None:
    """Refuse a path that exists but is not a regular file: reading a FIFO would wait
    forever for a writer, a device or folder is not a mesh."""
    if path.exists() and not path.is_file():
        kind = "a folder" if path.is_dir() else "not a regular file (a FIFO or device?)"
        raise MeshFileError(path, f"is {kind}; give a mesh file")


def _data_lines(path: Path) -> _Lines:
    """(1-based line number, tokens) of every line that is not blank or a ``#`` comment."""
    try:
        text = read_file_bytes(path).decode("utf-8-sig")  # a byte-order mark is no token
    except UnicodeDecodeError as exc:
        raise MeshFileError(on_disk(path), f"cannot read file ({exc})") from None
    out: _Lines = []
    for i, raw in enumerate(text.splitlines(), start=1):
        tokens = raw.split("#", 1)[0].split()
        if tokens:
            out.append((i, tokens))
    return out


def _last_line(lines: _Lines) -> int | None:
    return lines[-1][0] if lines else None


SHOWN_CHARS = 40
"""The most characters of a file's token quoted in an error message."""
MESHIO_REASON_CHARS = 200
"""The most characters of meshio's own error message quoted in ours."""


def shown(token: str) -> str:
    """A token as an error message quotes it: its repr, cut to `SHOWN_CHARS` characters
    (a garbled or binary file can hold one of megabytes)."""
    if len(token) <= SHOWN_CHARS:
        return repr(token)
    return f"{token[:SHOWN_CHARS]!r}... ({len(token)} characters)"


def _int(path: Path, token: str, line: int, what: str) -> int:
    try:
        return int(token)
    except ValueError:
        raise MeshFileError(path, f"{what} {shown(token)} is not an integer", line=line) from None


def _table(
    path: Path, lines: _Lines, start: int, count: int, width: int, what: str, dtype: type
) -> np.ndarray:
    """Parse ``count`` rows of at least ``width`` numeric tokens starting at ``lines[start]``.

    Returns a (count, width) array; extra columns (attributes, markers) are ignored.
    """
    rows = lines[start : start + count]
    if len(rows) < count:
        raise MeshFileError(
            path,
            f"file ends after {len(rows)} of {count} {what} lines (truncated file?)",
            line=_last_line(lines),
        )
    for lineno, tokens in rows:
        if len(tokens) < width:
            raise MeshFileError(
                path,
                f"{what} line has {len(tokens)} values, expected at least {width}",
                line=lineno,
            )
    block = [tokens[:width] for _, tokens in rows]
    try:
        return np.array(block, dtype=np.str_).astype(dtype)
    except (ValueError, OverflowError):  # the line and token are found below
        pass
    big = np.iinfo(np.int64).max
    for lineno, tokens in rows:
        for tok in tokens[:width]:
            try:
                value = int(tok) if dtype is np.int64 else float(tok)
            except ValueError:
                kind = "an integer" if dtype is np.int64 else "a number"
                raise MeshFileError(
                    path, f"{what} value {shown(tok)} is not {kind}", line=lineno
                ) from None
            if dtype is np.int64 and abs(value) > big:
                raise MeshFileError(
                    path,
                    f"{what} value {shown(tok)} is beyond the 64-bit integer range",
                    line=lineno,
                )
    raise MeshFileError(path, f"cannot parse {what} lines")  # pragma: no cover


def _check_ids(path: Path, ids: np.ndarray, linenos: list[int], what: str) -> int:
    """Check ids run consecutively from 0 or 1; return that base.

    Rows are read in file order, so ids that skip, repeat or go back would pair a row
    with the wrong id (a tet's domain label, a node's anchor) if they were let through.
    """
    base = int(ids[0])
    if base not in (0, 1):
        raise MeshFileError(
            path, f"first {what} id is {base}; ids must start at 0 or 1", line=linenos[0]
        )
    wrong = np.flatnonzero(ids != base + np.arange(len(ids)))
    if wrong.size:
        i = int(wrong[0])
        raise MeshFileError(
            path,
            f"{what} id {int(ids[i])} out of sequence, expected {base + i} (ids must run"
            f" consecutively from {base}, in file order)",
            line=linenos[i],
        )
    return base


def _check_tet_indices(
    path: Path, tets: np.ndarray, linenos: list[int], base: int, n_nodes: int
) -> np.ndarray:
    """Shift ``tets`` by ``base`` after checking every index is in [base, base + n - 1]."""
    bad = np.flatnonzero(((tets < base) | (tets >= base + n_nodes)).any(axis=1))
    if bad.size:
        e = int(bad[0])
        hint = ""
        if base == 1 and (tets == 0).any():
            hint = "; the node ids are 1-based but the tets use index 0 (wrong index base?)"
        elif base == 0 and (tets == n_nodes).any():
            hint = "; the node ids are 0-based but a tet uses index n (wrong index base?)"
        raise MeshFileError(
            path,
            f"tet node indices {tets[e].tolist()} outside [{base}, {base + n_nodes - 1}]{hint}",
            line=linenos[e],
        )
    return tets - base


# --------------------------------------------------------------------------------------
# TetGen .node / .ele
# --------------------------------------------------------------------------------------


def _tetgen_base(path: Path) -> Path:
    """Basename (no extension) of a TetGen pair given either file or the basename."""
    if path.suffix.lower() in (".node", ".ele"):
        return path.with_suffix("")
    return path


def _tetgen_file(base: Path, extension: str) -> Path:
    """``base`` + ``extension`` (".node" or ".ele"), or its upper-case spelling where only
    that lies on disk (``BAR.NODE``: it was looked for as ``BAR.NODE.node``)."""
    lower = base.with_name(base.name + extension)
    upper = base.with_name(base.name + extension.upper())
    return upper if not _exists(lower) and _exists(upper) else lower


def _tetgen_header(path: Path, lines: _Lines, layout: str) -> tuple[int, list[str]]:
    """(line number, fields) of a TetGen file's header, which has at least two fields."""
    if not lines:
        raise MeshFileError(path, "file is empty")
    hl, head = lines[0]
    if len(head) < 2:
        raise MeshFileError(path, f"header needs {layout}", hl)
    return hl, head


def _read_tetgen(base: Path) -> _FileMesh:
    node_path = _tetgen_file(base, ".node")
    ele_path = _tetgen_file(base, ".ele")

    lines = _data_lines(node_path)
    hl, head = _tetgen_header(node_path, lines, "'<#nodes> <dim> [#attrs] [marker]'")
    n = _int(node_path, head[0], hl, "node count")
    dim = _int(node_path, head[1], hl, "dimension")
    if dim != 3:
        raise MeshFileError(node_path, f"dimension is {dim}, only 3 is supported", line=hl)
    if n <= 0:
        raise MeshFileError(node_path, f"node count is {n}; nodes must be listed here", hl)
    table = _table(node_path, lines, 1, n, 4, "node", np.float64)
    linenos = [ln for ln, _ in lines[1 : 1 + n]]
    ids = table[:, 0]
    if not np.array_equal(ids, np.round(ids)):
        i = int(np.flatnonzero(ids != np.round(ids))[0])
        raise MeshFileError(node_path, f"node id {ids[i]} is not an integer", linenos[i])
    node_base = _check_ids(node_path, ids.astype(np.int64), linenos, "node")
    if len(lines) > 1 + n:
        raise MeshFileError(
            node_path, f"more node lines than the {n} in the header", line=lines[1 + n][0]
        )
    X = table[:, 1:4]
    node_lines = linenos

    lines = _data_lines(ele_path)
    hl, head = _tetgen_header(ele_path, lines, "'<#tets> <nodes per tet> [#attrs]'")
    m = _int(ele_path, head[0], hl, "tet count")
    per = _int(ele_path, head[1], hl, "nodes per tet")
    if per not in (4, 10):
        raise MeshFileError(ele_path, f"{per} nodes per tet; only 4 (or 10) supported", hl)
    if m <= 0:
        raise MeshFileError(ele_path, f"tet count is {m}", line=hl)
    # Only the 4 corners are kept of a 10-node tet (TetGen lists them first).
    table = _table(ele_path, lines, 1, m, 1 + per, "tet", np.int64)
    if len(lines) > 1 + m:
        raise MeshFileError(
            ele_path, f"more tet lines than the {m} in the header", line=lines[1 + m][0]
        )
    linenos = [ln for ln, _ in lines[1 : 1 + m]]
    _check_ids(ele_path, table[:, 0], linenos, "tet")
    tets = _check_tet_indices(ele_path, table[:, 1:5], linenos, node_base, n)
    note = None
    if per == 10:
        note = f"{ele_path} has 10-node (quadratic) tets, read as linear tets by their 4 corners"
    return _FileMesh(X, tets, node_base, note, node_lines, linenos)


def _write_tetgen(base: Path, X: np.ndarray, tets: np.ndarray, attrs: np.ndarray | None) -> None:
    n_attr = 0 if attrs is None else attrs.shape[1]
    node_cols = np.c_[np.arange(len(X)), X] if attrs is None else np.c_[np.arange(len(X)), X, attrs]
    fmt = ["%d"] + ["%.17g"] * (3 + n_attr)
    pair = (base.with_name(base.name + ".node"), base.with_name(base.name + ".ele"))
    # both renamed once both are written: never a new .node beside an old .ele
    with atomic_paths(*pair) as (node, ele):
        np.savetxt(node, node_cols, fmt=fmt, header=f"{len(X)} 3 {n_attr} 0", comments="")
        np.savetxt(
            ele,
            np.c_[np.arange(len(tets)), tets],
            fmt="%d",
            header=f"{len(tets)} 4 0",
            comments="",
        )


# --------------------------------------------------------------------------------------
# Vega .veg
# --------------------------------------------------------------------------------------


def _read_veg(path: Path) -> _FileMesh:
    lines = _data_lines(path)
    keys = {tokens[0].upper(): i for i, (_, tokens) in enumerate(lines) if tokens[0][0] == "*"}
    if "*INCLUDE" in keys:
        raise MeshFileError(path, "*INCLUDE is not supported", line=lines[keys["*INCLUDE"]][0])
    for key in ("*VERTICES", "*ELEMENTS"):
        if key not in keys:
            raise MeshFileError(path, f"no {key} section")

    i = keys["*VERTICES"] + 1
    if i >= len(lines):
        raise MeshFileError(path, "file ends after *VERTICES", line=_last_line(lines))
    hl, head = lines[i]
    n = _int(path, head[0], hl, "vertex count")
    if n <= 0:
        raise MeshFileError(path, f"vertex count is {n}", line=hl)
    rows = lines[i + 1 : i + 1 + n]
    for ln, tokens in rows:
        if tokens[0].startswith("*"):
            raise MeshFileError(path, f"section starts before the {n} vertices end", line=ln)
    table = _table(path, lines, i + 1, n, 4, "vertex", np.float64)
    _section_ends(path, lines, i + 1 + n, "vertex", n, hl)
    linenos = [ln for ln, _ in rows]
    ids = table[:, 0]
    if not np.array_equal(ids, np.round(ids)):
        k = int(np.flatnonzero(ids != np.round(ids))[0])
        raise MeshFileError(path, f"vertex id {ids[k]} is not an integer", line=linenos[k])
    base = _check_ids(path, ids.astype(np.int64), linenos, "vertex")
    X = table[:, 1:4]
    node_lines = linenos

    i = keys["*ELEMENTS"] + 1
    if i >= len(lines):
        raise MeshFileError(path, "file ends after *ELEMENTS", line=_last_line(lines))
    ln, tokens = lines[i]
    if tokens[0].upper() != "TET":
        raise MeshFileError(path, f"element type {shown(tokens[0])}; only TET is supported", ln)
    i += 1
    if i >= len(lines):
        raise MeshFileError(path, "file ends after TET", line=_last_line(lines))
    hl, head = lines[i]
    m = _int(path, head[0], hl, "element count")
    if len(head) > 1 and head[1] != "4":
        raise MeshFileError(path, f"{shown(head[1])} nodes per element, expected 4", line=hl)
    if m <= 0:
        raise MeshFileError(path, f"element count is {m}", line=hl)
    rows = lines[i + 1 : i + 1 + m]
    for ln, tokens in rows:
        if tokens[0].startswith("*"):
            raise MeshFileError(path, f"section starts before the {m} elements end", line=ln)
    table = _table(path, lines, i + 1, m, 5, "element", np.int64)
    _section_ends(path, lines, i + 1 + m, "element", m, hl)
    linenos = [ln for ln, _ in rows]
    _check_ids(path, table[:, 0], linenos, "element")
    tets = _check_tet_indices(path, table[:, 1:5], linenos, base, n)
    return _FileMesh(X, tets, base, None, node_lines, linenos)


def _section_ends(path: Path, lines: list, j: int, what: str, count: int, count_line: int) -> None:
    """Refuse a .veg section with more rows than its count says: data line j (of
    `_data_lines`), if any, must start the next ``*`` section (else the extra rows were
    silently dropped: a count of 449 read 449 of the 450 tets)."""
    if j < len(lines) and not lines[j][1][0].startswith("*"):
        raise MeshFileError(
            path,
            f"more {what} lines than the {count} of the count on line {count_line}",
            line=lines[j][0],
        )


# --------------------------------------------------------------------------------------
# meshio formats
# --------------------------------------------------------------------------------------


_MESHIO_FORMATS = {
    ".msh": "gmsh",
    ".mesh": "medit",
    ".vtu": "vtu",
    ".vtk": "vtk",
    ".obj": "obj",
    ".off": "off",
    ".stl": "stl",
    ".ply": "ply",
}


def read_with_meshio(path: Path):  # noqa: ANN201 - a meshio.Mesh (meshio imported lazily)
    """``meshio.read(path)`` with every failure turned into `MeshFileError`.

    meshio prints its readers' errors and then calls ``sys.exit(1)`` when no reader
    accepts a file; its output is captured and the exit becomes an error naming the file.
    Numpy and parser exceptions from inside meshio (IndexError, ValueError, ...) are
    wrapped the same way.
    """
    import meshio

    path = Path(path)
    if not _exists(path):
        raise MeshFileError(path, "file not found")
    _check_regular(on_disk(path))
    if on_disk(path).suffix.lower() == ".gz":  # meshio reads named files only
        data = read_file_bytes(path)
        name = _logical(on_disk(path)).name
        with tempfile.TemporaryDirectory(prefix="nnwarp-gz-") as folder:
            plain = Path(folder) / name
            plain.write_bytes(data)
            try:
                return read_with_meshio(plain)
            except MeshFileError as exc:  # name the user's file, not the temporary one
                message = str(exc).removeprefix(f"{plain}: ")
                raise MeshFileError(on_disk(path), message) from None
    suffix = path.suffix.lower()
    if suffix in (".ply", ".off"):
        # meshio's PLY and OFF readers loop forever at the end of a file whose header
        # never ends, so check the header is there first.
        with open(path, "rb") as fh:
            head = fh.read(1 << 20)
        if suffix == ".ply" and b"end_header" not in head:
            raise MeshFileError(path, "PLY header has no 'end_header' line (truncated file?)")
        counts = [ln for ln in head.splitlines()[1:] if ln.strip() and ln.strip()[:1] != b"#"]
        if suffix == ".off" and not counts:
            raise MeshFileError(path, "OFF file has no vertex/face count line (truncated?)")
    if suffix == ".msh":
        _check_gmsh_counts(path)
    out, err = io.StringIO(), io.StringIO()
    try:
        # meshio's Gmsh 4.1 reader prints a stray newline; keep stdout clean. The format
        # is named so that a .msh is read as Gmsh only (meshio's ANSYS reader, tried
        # first otherwise, can loop forever on a truncated file).
        with redirect_stdout(out), redirect_stderr(err):
            return meshio.read(path, file_format=_MESHIO_FORMATS.get(suffix))
    except (Exception, SystemExit) as exc:  # meshio raises many types, or exits
        said = [ln.strip() for ln in (out.getvalue() + err.getvalue()).splitlines()]
        said = [ln for ln in said if ln]
        reason = "; ".join(said[-2:]) if isinstance(exc, SystemExit) else str(exc)
        if len(reason) > MESHIO_REASON_CHARS:  # meshio quotes the file's tokens whole
            reason = f"{reason[:MESHIO_REASON_CHARS]}... ({len(reason)} characters)"
        if not reason:  # e.g. a failed assert in the legacy VTK reader's parsing
            reason = "the reader gave no reason: the file is malformed or truncated"
        elif isinstance(exc, IndexError):  # a cell's node index past the nodes read
            reason += " (a cell names a node the file does not hold, or the file is truncated)"
        raise MeshFileError(
            path, f"meshio cannot read it: {type(exc).__name__}: {reason}"
        ) from None


def _check_gmsh_counts(path: Path) -> None:
    """Refuse an ASCII Gmsh file (2.x or 4.x) whose $Nodes or $Elements section holds
    another number of lines than its count line says: meshio reads as many as the count
    and drops the rest without a word (a count of 2628 for 2629 tets read 2628). Binary
    files, and files meshio will refuse anyway, are left to meshio."""
    with open(path, "rb") as fh:
        lines = fh.read().decode("latin-1").splitlines()
    where = {ln.strip(): i for i, ln in enumerate(lines) if ln.startswith("$")}
    fmt = where.get("$MeshFormat")
    if fmt is None or fmt + 1 >= len(lines):
        return
    head = lines[fmt + 1].split()
    if len(head) < 2 or head[1] != "0":  # binary
        return
    major, _, minor = head[0].partition(".")
    # a node's lines: Gmsh 4.1 (and "4", as meshio reads it) lists a block's tags, then
    # its coordinates; 4.0 one line a node (it was refused as truncated, a line short a
    # node)
    node_lines = 1 if (major, minor) == ("4", "0") else 2
    for name, per_item in (("Nodes", node_lines), ("Elements", 1)):
        start, end = where.get(f"${name}"), where.get(f"$End{name}")
        if start is None or end is None or end <= start + 1:
            continue
        counts = lines[start + 1].split()
        try:
            numbers = [int(t) for t in counts[:2]]
        except ValueError:
            continue  # meshio names the bad token
        rows = sum(1 for ln in lines[start + 2 : end] if ln.strip())
        if major == "2":
            expected = numbers[0]
        elif major == "4" and len(numbers) == 2:
            # blocks: a header line each, then one line per element (a tag line and a
            # coordinate line per node)
            expected = numbers[0] + per_item * numbers[1]
        else:
            continue
        if rows != expected:
            raise MeshFileError(
                path,
                f"${name} holds {rows} lines after its count line (line {start + 2}), which"
                f" says {expected}: the file is truncated or its count is wrong",
                line=end + 1,
            )


LINEAR_TET = "tetra"
QUADRATIC_TET = "tetra10"
"""meshio cell types read as tets: linear ones, and quadratic ones by their 4 corners
(meshio, like VTK and Gmsh, lists a tetra10's corners first)."""


_VOLUME_PREFIXES = ("tetra", "hexahedron", "wedge", "pyramid", "polyhedron")


def _volume_cells(m) -> dict[str, int]:  # noqa: ANN001 - a meshio.Mesh
    """Number of cells of each 3-d cell type in a meshio mesh (blocks of a type summed)."""
    counts: dict[str, int] = {}
    for c in m.cells:
        dim = getattr(c, "dim", None)  # meshio's topological dimension of the type
        if dim is None:
            dim = 3 if c.type.startswith(_VOLUME_PREFIXES) else 0
        if dim == 3 and len(c.data):
            counts[c.type] = counts.get(c.type, 0) + len(c.data)
    return counts


def _read_meshio(path: Path) -> _FileMesh:
    m = read_with_meshio(path)
    volume = _volume_cells(m)
    other = {t: k for t, k in volume.items() if t not in (LINEAR_TET, QUADRATIC_TET)}
    if other:
        kinds = ", ".join(f"{k} {t} cell(s)" for t, k in sorted(other.items()))
        tets = volume.get(LINEAR_TET, 0) + volume.get(QUADRATIC_TET, 0)
        beside = f" beside {tets} tet(s)" if tets else ""
        raise MeshFileError(
            path,
            f"holds {kinds}{beside}; only tetrahedra are read (tetra, or tetra10 by its"
            " corners), and reading the tets alone would drop part of the body: convert the"
            " mesh to linear tets, e.g. split each cell into tets or remesh the volume with"
            " gmsh or TetGen",
        )
    blocks = [
        np.asarray(c.data)[:, :4]
        for c in m.cells
        if c.type in (LINEAR_TET, QUADRATIC_TET) and len(c.data)
    ]
    if not blocks:
        kinds = sorted({c.type for c in m.cells}) or ["none"]
        raise MeshFileError(path, f"no tetrahedra in file (cell types: {', '.join(kinds)})")
    X = np.asarray(m.points, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 3:
        raise MeshFileError(path, f"points have shape {X.shape}, expected (n,3)")
    tets = np.concatenate(blocks).astype(np.int64)
    bad = np.flatnonzero(((tets < 0) | (tets >= len(X))).any(axis=1))
    if bad.size:
        raise MeshFileError(
            path, f"tet {bad[0]} has node indices {tets[bad[0]].tolist()} outside [0, {len(X) - 1}]"
        )
    note = None
    if QUADRATIC_TET in volume:
        note = (
            f"{path} has {volume[QUADRATIC_TET]} tetra10 (quadratic) cell(s), read as linear"
            " tets by their 4 corners"
        )
    return _FileMesh(X, tets, 0, note)


# --------------------------------------------------------------------------------------
# public API
# --------------------------------------------------------------------------------------


def _resolve(path: str | os.PathLike[str]) -> tuple[str, Path]:
    """(format, path) where format is 'tetgen', 'veg' or 'meshio'. A ``.gz`` named is the
    path read (it was dropped, so ``bar.vtu.gz`` read a plain ``bar.vtu`` beside it); the
    format is its suffix before the ``.gz``. A TetGen path is the pair's basename."""
    given = Path(path)
    p = _logical(given)
    opened = given if given.suffix.lower() == ".gz" else p
    suffix = p.suffix.lower()
    if suffix in (".node", ".ele"):
        return "tetgen", _tetgen_base(p)
    if suffix == ".veg":
        return "veg", opened
    if suffix in MESHIO_READ_SUFFIXES and _exists(opened):
        return "meshio", opened
    if p.name and _exists(_tetgen_file(p, ".node")):
        return "tetgen", p
    if suffix in MESHIO_READ_SUFFIXES:
        return "meshio", opened
    if suffix in SURFACE_SUFFIXES:
        out = shlex.quote(f"{p.stem}.vtu")
        raise MeshFileError(
            p,
            f"{suffix} is a triangle surface, not a tet mesh: fill it with tets first, e.g."
            f" nnwarp mesh tetrahedralize {shlex.quote(str(path))} {out}",
        )
    expected = (
        f"expected .node/.ele (or their basename), .veg or one of {', '.join(MESHIO_READ_SUFFIXES)}"
    )
    if p.is_dir():
        raise MeshFileError(p, f"is a folder; give a mesh file ({expected})")
    if p.exists():
        shown_suffix = repr(p.suffix) if p.suffix else "no extension"
        raise MeshFileError(p, f"unknown mesh format ({shown_suffix}); {expected}")
    raise MeshFileError(p, f"unknown mesh format or file not found; {expected}")


def read_tet_arrays(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray]:
    """Read positions and tets from a mesh file without building a `TetMesh`.

    Parameters
    ----------
    path : mesh file; see `read_mesh` for the formats.

    Returns
    -------
    X : (n,3) float64 positions, every node in the file.
    tets : (m,4) int64 0-based node indices, as listed in the file.

    Raises
    ------
    MeshFileError
        If the file is missing or cannot be parsed; names the line where it applies.
    """
    found = _read_file(path)
    return found.X, found.tets


def _read_file(path: str | os.PathLike[str]) -> _FileMesh:
    """Positions, 0-based tets, index base and note of any mesh file (`read_mesh`)."""
    kind, p = _resolve(path)
    if kind == "tetgen":
        return _read_tetgen(p)
    if kind == "veg":
        return _read_veg(p)
    return _read_meshio(p)


def drop_unused_nodes(X: np.ndarray, tets: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Remove nodes that belong to no tet and renumber the tets.

    Parameters
    ----------
    X : (n,3) positions.
    tets : (m,4) node indices in [0, n).

    Returns
    -------
    X : (n',3) positions of the used nodes, in their original order.
    tets : (m,4) int64 indices into the new X.
    kept : (n',) int64 original index of each kept node (new -> old map).
    """
    tets = np.asarray(tets, dtype=np.int64)
    used = np.zeros(len(X), dtype=bool)
    used[tets.ravel()] = True
    kept = np.flatnonzero(used)
    if len(kept) == len(X):
        return X, tets, kept
    new = np.full(len(X), -1, dtype=np.int64)
    new[kept] = np.arange(len(kept))
    return X[kept], new[tets], kept


def _line_of(
    message: str,
    on_node: bool,
    node_lines: list[int] | None,
    tet_lines: list[int] | None,
    base: int,
) -> int | None:
    """The file line of the node a `TetMesh` message starts with (``node 7 ...``, in the
    file's numbering from ``base``), else of the first tet it names (``tet 3``, ``tets 3
    and 9``: counted from 0 in file order); None where the reader kept no lines."""
    found = re.match(r"node (\d+)", message) if on_node else re.search(r"\btets? (\d+)", message)
    lines = node_lines if on_node else tet_lines
    if found is None or lines is None:
        return None
    k = int(found.group(1)) - (base if on_node else 0)
    return lines[k] if 0 <= k < len(lines) else None


def read_mesh(path: str | os.PathLike[str], name: str | None = None) -> TetMesh:
    """Read a tetrahedral mesh file.

    Parameters
    ----------
    path : a TetGen ``.node`` or ``.ele`` file or their common basename (e.g.
        ``meshes/dummybar.1``), a Vega ``.veg`` file, or a ``.msh`` (Gmsh 2.2/4.1),
        ``.mesh`` (Medit), ``.vtu`` or ``.vtk`` file read with meshio.
    name : mesh name; defaults to the file name without extension.

    Returns
    -------
    TetMesh with the file's tets; nodes that belong to no tet are dropped (with a
    warning) and the others renumbered in order, the map kept as ``mesh.node_map``, and
    the id of the file's first node (1 for a 1-based TetGen or Vega file, else 0) as
    ``mesh.index_base``: node ids in the file's numbering go through
    `TetMesh.from_file_nodes`. Quadratic tets are read by their corners, with a warning.

    Raises
    ------
    MeshFileError
        If the file is missing or malformed (truncated, wrong counts, non-numeric
        tokens, indices out of range or in the wrong base; names the line), or holds
        volume cells other than tets (hexahedra, wedges, ...; names the type and count).
    MeshError
        If the tets are invalid (repeated nodes, zero volume).
    """
    kind, p = _resolve(path)
    X, tets, base, note, node_lines, tet_lines = _read_file(path)
    if name is None:
        name = p.name if kind == "tetgen" else _logical(p).stem
    n_file = len(X)
    X, tets, kept = drop_unused_nodes(X, tets)
    node_map = None
    if note is not None and len(kept) == n_file:
        warnings.warn(note, stacklevel=2)
    if len(kept) < n_file:
        unused = np.setdiff1d(np.arange(n_file), kept)
        first = f"first is node {unused[0] + base} in the file's numbering, from {base}"
        said = f"{p}: dropped {unused.size} node(s) that belong to no tet ({first})"
        if note is not None:
            said = (
                f"{note}; dropped {unused.size} node(s) that belong to no tet (the mid-edge"
                f" nodes; {first})"
            )
        warnings.warn(
            f"{said}; the others are renumbered, and anchor files and point-force node"
            " lists in the file's numbering are mapped to the new one",
            stacklevel=2,
        )
        node_map = np.full(n_file, -1, dtype=np.int64)
        node_map[kept] = np.arange(len(kept))
    try:
        mesh = TetMesh(X, tets, name=name, node_map=node_map, index_base=base)
        mesh.boundary_faces  # noqa: B018 - checked here, so errors name the file
        return mesh
    except MeshFileError:
        raise
    except MeshError as exc:  # name the file (and line) the nodes or tets came from
        message = str(exc).removeprefix(f"{name}: ")
        where = p
        on_node = message.startswith("node")
        if kind == "tetgen":
            where = p.with_name(p.name + (".node" if on_node else ".ele"))
        line = _line_of(message, on_node, node_lines, tet_lines, base)
        raise MeshError(f"{where}{'' if line is None else f', line {line}'}: {message}") from None


def _point_data(
    mesh: TetMesh, point_data: Mapping[str, np.ndarray] | None
) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for key, value in (point_data or {}).items():
        a = np.asarray(value)
        if a.ndim == 0 or a.shape[0] != mesh.n_nodes:
            raise ParameterError(
                f"point_data[{key!r}] has shape {a.shape}; its first axis must be the"
                f" {mesh.n_nodes} nodes of {mesh.name}"
            )
        out[str(key)] = a
    return out


def check_mesh_output(path: str | os.PathLike[str]) -> Path:
    """Check, before any work, that a mesh can be written to ``path``.

    Parameters
    ----------
    path : output file (see `write_mesh` for the extensions).

    Returns
    -------
    The path, as a Path, ready to be written.

    Raises
    ------
    ParameterError
        On an unknown extension, a path that is a folder, or a folder that cannot be
        written.
    """

    p = Path(path)
    if p.is_dir():
        raise ParameterError(
            f"cannot write {p}: it is a folder; give a mesh file, e.g. {p / 'mesh.vtu'}"
        )
    if p.suffix.lower() not in WRITE_SUFFIXES:
        raise ParameterError(
            f"cannot write {p}: unknown extension {p.suffix!r}, expected one of"
            f" {', '.join(WRITE_SUFFIXES)}"
        )
    prepare_output_file(p, "output mesh")
    return p


def write_mesh(
    mesh: TetMesh,
    path: str | os.PathLike[str],
    point_data: Mapping[str, np.ndarray] | None = None,
) -> None:
    """Write a mesh, atomically (a temp file in the same folder, then ``os.replace``).

    Parameters
    ----------
    mesh : the mesh to write.
    path : output file. ``.vtu`` / ``.vtk`` (VTK), ``.msh`` (Gmsh 2.2, binary) or
        ``.node`` / ``.ele`` (TetGen, 0-based; both files are written next to each other,
        and renamed into place once both are complete).
    point_data : optional per-node arrays, each of shape (n,) or (n,k). TetGen files
        store them as node attribute columns, in the given order (read back ignores them).

    Raises
    ------
    ParameterError
        On an unknown extension, point data of the wrong length, or a place that cannot
        be written (`check_mesh_output`).
    """
    p = check_mesh_output(path)
    suffix = p.suffix.lower()
    data = _point_data(mesh, point_data)
    if suffix in (".node", ".ele"):
        cols = [a.reshape(len(a), -1).astype(np.float64) for a in data.values()]
        attrs = np.concatenate(cols, axis=1) if cols else None
        _write_tetgen(p.with_suffix(""), mesh.X, mesh.tets, attrs)
        return

    import meshio

    cells = [("tetra", np.asarray(mesh.tets))]
    if suffix == ".msh":
        # Binary, because meshio 5.3's ASCII Gmsh writer garbles node data under
        # numpy 2 ("np.float64(...)" tokens); zero tags stop it warning about them.
        tags = [np.zeros(mesh.n_tets, dtype=np.int64)]
        cell_data = {"gmsh:physical": tags, "gmsh:geometrical": tags}
        m = meshio.Mesh(mesh.X, cells, point_data=data, cell_data=cell_data)
        with atomic_path(p) as tmp:
            m.write(tmp, file_format="gmsh22", binary=True)
        return
    m = meshio.Mesh(mesh.X, cells, point_data=data)
    with atomic_path(p) as tmp:
        m.write(tmp, file_format=suffix[1:])


def read_anchor_dofs(path: str | os.PathLike[str]) -> np.ndarray:
    """Read an NNWarp ``*.constraint.txt`` file of constrained DOF indices.

    Parameters
    ----------
    path : text file; first line the count k, then one DOF index ``3 * node + axis``
        a line (``#`` comments and blank lines are skipped).

    Returns
    -------
    (k,) int64 DOF indices, in file order.

    Raises
    ------
    MeshFileError
        On a bad count, a non-integer or negative index, or too few or too many lines.
    """
    p = Path(path)
    lines = _data_lines(p)
    if not lines:
        raise MeshFileError(p, "file is empty; expected a DOF count on the first line")
    hl, head = lines[0]
    k = _int(p, head[0], hl, "DOF count")
    if len(head) != 1 or k < 0:
        raise MeshFileError(p, "first line must be one non-negative DOF count", line=hl)
    return _index_list(p, lines, 1, k, "DOF index")


def _index_list(p: Path, lines: _Lines, start: int, k: int, what: str) -> np.ndarray:
    rows = lines[start:]
    if len(rows) < k:
        raise MeshFileError(
            p,
            f"expected {k} {what} lines, found {len(rows)} (truncated file or wrong count?)",
            line=_last_line(lines),
        )
    if len(rows) > k:
        raise MeshFileError(p, f"more than the {k} {what} lines the count says", line=rows[k][0])
    for ln, tokens in rows:
        if len(tokens) != 1:
            raise MeshFileError(p, f"expected one {what} a line, got {len(tokens)}", line=ln)
    values = _table(p, lines, start, k, 1, what, np.int64)[:, 0] if k else np.zeros(0, int)
    neg = np.flatnonzero(values < 0)
    if neg.size:
        raise MeshFileError(p, f"negative {what} {values[neg[0]]}", line=rows[neg[0]][0])
    return values.astype(np.int64)


def anchor_nodes_from_dofs(dofs: np.ndarray, n_nodes: int, index_base: int = 0) -> np.ndarray:
    """Nodes that have constrained DOFs.

    Parameters
    ----------
    dofs : (k,) int DOF indices ``3 * node + axis``, node as the mesh file numbers it.
    n_nodes : number of mesh nodes n.
    index_base : the file's first node id b (`TetMesh.index_base`: 1 for a 1-based
        TetGen or Vega file); the nodes are b .. b + n - 1.

    Returns
    -------
    (a,) sorted unique int64 node ids, in the same numbering as ``dofs`` (from b). A
    warning is issued if some node has only one or two of its three DOFs listed (it is
    still returned as an anchor).

    Raises
    ------
    ParameterError
        If a DOF is outside [3b, 3(b + n)).
    """
    dofs = np.asarray(dofs, dtype=np.int64).ravel()
    lo, hi = 3 * index_base, 3 * (index_base + n_nodes)
    bad = np.flatnonzero((dofs < lo) | (dofs >= hi))
    if bad.size:
        numbered = "" if index_base == 0 else f", numbered from {index_base}"
        raise ParameterError(
            f"DOF index {dofs[bad[0]]} (entry {bad[0]}) is outside [{lo}, {hi - 1}]"
            f" for a mesh of {n_nodes} nodes{numbered}"
        )
    dofs = np.unique(dofs)
    nodes, counts = np.unique(dofs // 3, return_counts=True)
    partial = nodes[counts < 3]
    if partial.size:
        warnings.warn(
            f"{partial.size} anchor node(s) have only some of their 3 DOFs listed, first is"
            f" node {partial[0]}; treating them as fully fixed",
            stacklevel=2,
        )
    return nodes.astype(np.int64)


def read_domains(path: str | os.PathLike[str], n_tets: int | None = None) -> np.ndarray:
    """Read an NNWarp ``*.domains.txt`` substructuring file.

    Parameters
    ----------
    path : text file; line 1 the number of domains d, line 2 the number of tets m,
        then one 0-based domain label a tet, in ``.ele`` order.
    n_tets : if given, the mesh's tet count, checked against line 2.

    Returns
    -------
    (m,) int64 labels in [0, d).

    Raises
    ------
    MeshFileError
        On bad counts, a count that differs from ``n_tets``, too few or too many labels,
        or a label outside [0, d); names the line.
    """
    p = Path(path)
    lines = _data_lines(p)
    if len(lines) < 2:
        raise MeshFileError(p, "expected the domain count and tet count on the first two lines")
    (l1, t1), (l2, t2) = lines[0], lines[1]
    d = _int(p, t1[0], l1, "domain count")
    m = _int(p, t2[0], l2, "tet count")
    if len(t1) != 1 or d <= 0:
        raise MeshFileError(p, "line must be one positive domain count", line=l1)
    if len(t2) != 1 or m <= 0:
        raise MeshFileError(p, "line must be one positive tet count", line=l2)
    if n_tets is not None and m != n_tets:
        raise MeshFileError(p, f"file is for {m} tets but the mesh has {n_tets}", line=l2)
    if d > m:
        raise MeshFileError(
            p, f"{d} domains for {m} tets: every domain holds at least one tet", line=l1
        )
    labels = _index_list(p, lines, 2, m, "domain label")
    big = np.flatnonzero(labels >= d)
    if big.size:
        raise MeshFileError(
            p,
            f"domain label {labels[big[0]]} is outside [0, {d - 1}] ({d} domains)",
            line=lines[2 + big[0]][0],
        )
    return labels


def write_domains(
    path: str | os.PathLike[str], labels: np.ndarray, n_domains: int | None = None
) -> None:
    """Write an NNWarp ``*.domains.txt`` file, atomically (see `read_domains`).

    Parameters
    ----------
    path : output file.
    labels : (m,) non-negative int domain label a tet, in ``.ele`` order.
    n_domains : the domain count d on line 1; default ``max(labels) + 1``.

    Raises
    ------
    ParameterError
        If the labels are not a non-empty 1-d array of non-negative integers, or a label
        is not below ``n_domains``.
    """
    p = Path(path)
    a = np.asarray(labels)
    if a.ndim != 1 or a.size == 0 or a.dtype.kind not in "iu":
        raise ParameterError(
            f"cannot write {p}: domain labels must be a non-empty 1-d integer array, got"
            f" {a.dtype} {a.shape}"
        )
    a = a.astype(np.int64)
    d = int(a.max()) + 1 if n_domains is None else int(n_domains)
    if a.min() < 0 or a.max() >= d:
        bad = int(np.flatnonzero((a < 0) | (a >= d))[0])
        raise ParameterError(
            f"cannot write {p}: tet {bad} has domain label {a[bad]}, outside [0, {d - 1}]"
        )
    with atomic_path(p) as tmp:
        np.savetxt(tmp, a, fmt="%d", header=f"{d}\n{len(a)}", comments="")

"""Files written atomically, and output places checked before the work.

Every file nnwarp writes goes to a temporary name in its folder and is renamed into
place (`atomic_path`; files that belong together, such as a TetGen ``.node`` and
``.ele``, with `atomic_paths`: renamed only once all are written), so a reader never
sees a half-written file and an interrupted write leaves any previous file intact; a
path that is a folder, or lies under a file, is a `ParameterError` naming it, not an
OSError. A temporary is named ``.NAME.XXXXXXXX.tmp`` and NAME's suffix
(``.net.npz.k3j_x9ab.tmp.npz``; ``.NAME.XXXX.tmp`` before the writers were one); what a
process killed mid-write (SIGKILL, power loss) left behind is found by
`stale_temporaries`. `prepare_output_folder` and
`prepare_output_file` check an output place before any work is done (making the
folder), and `check_output_folder` and `check_output_file` check one without making
anything, so a bad ``--out`` or ``--json`` is an error up front, not after the work.
`write_json` writes figures as strict JSON (non-finite numbers as null), for the CLI and
the benchmarks alike. `ARCHIVE_ERRORS` are what reading a damaged ``.npz`` raises.
"""

from __future__ import annotations

import json
import math
import os
import re
import tempfile
import zipfile
import zlib
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from nnwarp.errors import ParameterError

__all__ = [
    "ARCHIVE_ERRORS",
    "atomic_path",
    "atomic_paths",
    "atomic_write_bytes",
    "atomic_write_with",
    "check_output_file",
    "check_output_folder",
    "prepare_output_file",
    "prepare_output_folder",
    "stale_temporaries",
]

# What zipfile and numpy raise reading a damaged .npz (every reader of one: the net file,
# the kept references): a bad header or CRC, a truncated member, an unknown compression
# method (NotImplementedError), an encrypted member (RuntimeError) or a corrupt deflate
# stream (zlib.error); a malformed array header is a ValueError, named by each reader.
ARCHIVE_ERRORS = (
    OSError,
    EOFError,
    zipfile.BadZipFile,
    NotImplementedError,
    RuntimeError,
    zlib.error,
)


def _publish(tmp: str, path: Path) -> None:
    """Give the temporary file the usual permissions (mkstemp makes it 0600), rename it.

    Raises
    ------
    ParameterError
        If ``path`` is a folder (it appeared since `atomic_path` checked), naming it.
    """
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    try:
        os.replace(tmp, path)
    except IsADirectoryError:
        raise ParameterError(f"{path}: is a directory; give a file name") from None


def _file_above(path: Path) -> Path | None:
    """The nearest existing ancestor of ``path`` when it is not a folder, else None."""
    above = next((a for a in path.parents if a.exists()), None)
    return above if above is not None and not above.is_dir() else None


def _check_place(path: Path, name: str, kind: str) -> None:
    """Raise ParameterError when ``path`` cannot become a ``kind`` ("file" or "folder").

    Checks, leaving nothing behind: the path is not an existing thing of the other kind,
    no ancestor is a file, and the nearest existing folder (the path itself for an
    existing folder) is writable, by a file made and removed there. ``name`` starts each
    message (e.g. "--json o2").
    """
    if kind == "file" and path.is_dir():
        raise ParameterError(f"{name}: is a directory; give a file name")
    if kind == "file" and path.exists() and not path.is_file():
        raise ParameterError(f"{name}: is not a regular file; give a file name")
    if kind == "folder" and path.exists() and not path.is_dir():
        raise ParameterError(f"{name}: is an existing file, not a folder")
    above = _file_above(path)
    if above is not None:
        raise ParameterError(f"{name}: a parent, {above}, is an existing file, not a folder")
    if kind == "folder" and path.is_dir():
        where = path
    else:
        where = next((a for a in path.parents if a.exists()), Path("."))
    if not os.access(where, os.W_OK | os.X_OK):
        raise ParameterError(f"{name}: cannot write there ({where}: permission denied)")
    try:  # a probe: os.access lets root pass where nothing can be written (/proc, /sys)
        fd, probe = tempfile.mkstemp(prefix=".nnwarp-probe-", dir=where)
    except OSError as exc:
        raise ParameterError(f"{name}: cannot write there ({where}: {exc.strerror})") from None
    os.close(fd)
    os.unlink(probe)


def check_output_file(path: Path | str, option: str = "output file") -> Path:
    """Check, before any work and leaving nothing behind, that a file can be written
    at ``path`` (by `atomic_path`).

    Parameters
    ----------
    path : the file (it may exist: it is replaced when written; its folders may not,
        they are made when it is written).
    option : how messages name it (e.g. ``"--json"``).

    Returns
    -------
    The file, as a Path.

    Raises
    ------
    ParameterError
        If the path is a folder or special file, a parent of it is a file, or the
        nearest existing folder above it is not writable; the message names the option
        and the path (``--json o2: is a directory; give a file name``).
    """
    p = Path(path)
    _check_place(p, f"{option} {p}", "file")
    return p


def check_output_folder(path: Path | str, option: str = "output folder") -> Path:
    """Check, before any work and leaving nothing behind, that an output folder can be
    made (or used) at ``path``.

    Parameters
    ----------
    path : the folder (it may exist, or not yet).
    option : how messages name it (e.g. ``"--out"``).

    Returns
    -------
    The folder, as a Path.

    Raises
    ------
    ParameterError
        If the path is an existing file, a parent of it is a file, or the folder (or
        the nearest existing one above it) is not writable; the message names the
        option and the path.
    """
    p = Path(path)
    _check_place(p, f"{option} {p}", "folder")
    return p


def prepare_output_folder(path: Path | str, what: str = "output folder") -> Path:
    """Create an output folder (and its parents) and check that files can be made in it.

    Parameters
    ----------
    path : the folder.
    what : how messages name it (e.g. ``"--out"``).

    Returns
    -------
    The folder, as a Path.

    Raises
    ------
    ParameterError
        If the path is an existing file, cannot be created, or is not writable; the
        message names the path.
    """
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise ParameterError(f"{what} {folder}: is an existing file, not a folder")
    above = next((a for a in folder.absolute().parents if a.exists()), None)
    if above is not None and not above.is_dir():
        raise ParameterError(f"{what} {folder}: {above} is an existing file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".nnwarp-probe.", suffix=".tmp")
    except OSError as exc:
        raise ParameterError(
            f"{what} {folder}: cannot write there ({exc.strerror or exc})"
        ) from None
    os.close(fd)
    os.unlink(probe)
    return folder


def prepare_output_file(path: Path | str, what: str = "output file") -> Path:
    """Check an output file can be written: its folder is made and writable, and the
    path is not a folder or other non-regular file.

    Parameters
    ----------
    path : the file (it may exist; it is replaced when written).
    what : how messages name it (e.g. ``"--out"``).

    Returns
    -------
    The file, as a Path.

    Raises
    ------
    ParameterError
        If the path is a folder or special file, or its folder cannot be written.
    """
    p = Path(path)
    if p.exists() and not p.is_file():
        kind = "a folder" if p.is_dir() else "not a regular file"
        raise ParameterError(f"{what} {p}: is {kind}; give a file name")
    prepare_output_folder(p.parent, f"{what} {p}: folder")
    return p


_TEMPORARY = re.compile(r"^\.(?P<name>.+)\.\w+\.tmp(\.[^.]*)?$")
"""An `atomic_paths` temporary's name: ``.NAME.XXXXXXXX.tmp`` + NAME's suffix (or none,
as nnwarp's writers named them before); the group ``name`` is the file it becomes."""


def _temporary(path: Path) -> Path:
    """Make the temporary file beside ``path`` (see `_TEMPORARY`), after the checks.

    Raises
    ------
    ParameterError
        If ``path`` is a folder, lies under a file, or its folder cannot be made or
        written; the message names the path.
    """
    if path.is_dir():
        raise ParameterError(f"{path}: is a directory; give a file name")
    above = _file_above(path)
    if above is not None:
        raise ParameterError(f"{path}: a parent, {above}, is an existing file, not a folder")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        # the suffix last, lower-case: writers that look at it (pyvista, imageio) see
        # the format (pyvista refused ".PNG" with a traceback)
        fd, tmp = tempfile.mkstemp(
            dir=path.parent, prefix=f".{path.name}.", suffix=f".tmp{path.suffix.lower()}"
        )
    except OSError as exc:
        raise ParameterError(f"{path}: cannot write there ({exc.strerror or exc})") from None
    os.close(fd)
    return Path(tmp)


@contextmanager
def atomic_paths(*paths: Path | str) -> Iterator[list[Path]]:
    """Yield a temporary path beside each of ``paths``; once the block ends without an
    error, each is renamed onto its path (all written before any is renamed).

    For files that are read together (a TetGen mesh's ``.node`` and ``.ele``): an
    interrupted or failed write leaves every path as it was, never a new file beside
    an old one (only a process killed between the renames, a window of microseconds,
    could leave one). The temporaries have their paths' suffixes (writers that look at it see
    the right format) and the usual permissions once published; on any error they are
    removed.

    Raises
    ------
    ParameterError
        If a path is a folder, lies under a file, or its folder cannot be made or
        written; the message names the path.
    """
    targets = [Path(p) for p in paths]
    temporaries: list[Path] = []
    try:
        for target in targets:
            temporaries.append(_temporary(target))
        yield list(temporaries)
        for tmp, target in zip(temporaries, targets, strict=True):
            _publish(str(tmp), target)
    except BaseException:
        for tmp in temporaries:
            tmp.unlink(missing_ok=True)
        raise


@contextmanager
def atomic_path(path: Path | str) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is renamed onto ``path``
    (`atomic_paths` of one path).

    The temporary file has ``path``'s suffix (writers that look at it see the right
    format) and the usual permissions once published; on any error it is removed and
    ``path`` is left as it was.

    Raises
    ------
    ParameterError
        If ``path`` is a folder, lies under a file, or its folder cannot be made or
        written; the message names the path.
    """
    with atomic_paths(path) as (tmp,):
        yield tmp


def stale_temporaries(folder: Path | str, names: re.Pattern[str]) -> list[Path]:
    """The temporaries of `atomic_paths` in ``folder`` that were to become a file whose
    name ``names`` matches: what a process killed mid-write (SIGKILL) left behind, for a
    resumed or repeated run to remove. Other hidden files are not listed.

    Parameters
    ----------
    folder : the output folder (none listed when it does not exist).
    names : the final file names to look for (``re.Pattern.fullmatch``).
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    out = []
    for p in sorted(folder.iterdir()):
        m = _TEMPORARY.match(p.name)
        if m is not None and names.fullmatch(m["name"]) and p.is_file():
            out.append(p)
    return out


def atomic_write_bytes(path: Path | str, data: bytes) -> None:
    """Write bytes to `path` atomically (`atomic_path`)."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_with(path: Path | str, writer: Callable[[str], object]) -> None:
    """Call ``writer(tmp_path)`` then rename the temporary file onto `path`."""
    with atomic_path(path) as tmp:
        writer(str(tmp))


def json_safe(data: object) -> object:
    """``data`` as JSON data: numpy scalars and arrays as numbers and lists, and every
    non-finite float (an error against a zero reference, an unknown buckling factor, a
    diverged run's errors) as None: JSON has no inf or NaN (``json.dumps`` would write
    ``NaN`` or ``Infinity``, which JSON readers refuse)."""
    if isinstance(data, np.generic | np.ndarray):
        data = data.tolist()
    if isinstance(data, float):
        return data if math.isfinite(data) else None
    if isinstance(data, dict):
        return {k: json_safe(v) for k, v in data.items()}
    if isinstance(data, list | tuple):
        return [json_safe(v) for v in data]
    return data


def write_json(path: Path | str, data: object) -> Path:
    """Write ``data`` as indented JSON to ``path``, atomically (`atomic_path`), as
    `json_safe` makes it (non-finite numbers as null, numpy values as numbers and
    lists). Returns the path."""
    text = json.dumps(json_safe(data), indent=1, allow_nan=False)
    atomic_write_bytes(path, text.encode())
    return Path(path)

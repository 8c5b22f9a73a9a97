"""Finding the meshes that ship with nnwarp, or a folder that overrides them.

The package carries the NNWarp authors' meshes (``nnwarp-authors/``: the beam, dragon and
armadillo with their anchor and domain files, MIT) and the classic meshes the tests and
docs use (``classic/``), large text files gzip-compressed; ``meshes/MANIFEST.md`` in the
package lists sources, licences and credits. A name such as
``"nnwarp-authors/dummybar.1"`` is looked up, in order, in

1. the folder named by the environment variable ``NNWARP_MESHES`` (if set), then
2. the shipped copy, ``nnwarp/meshes/`` inside the installed package.

A name counts as present in a folder when the file, its gzip twin (``name.gz``) or, for a
TetGen basename, ``name.node`` / ``name.node.gz`` is there; the readers of
`nnwarp.mesh.io` open the ``.gz`` twin transparently, so the path returned can be given
to any of them as it is.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

from nnwarp.errors import MeshFileError

__all__ = ["ENV_VAR", "SHIPPED", "find_mesh", "mesh_path", "mesh_roots"]

ENV_VAR = "NNWARP_MESHES"
"""Environment variable naming a folder searched before the shipped meshes."""

SHIPPED = Path(__file__).resolve().parents[1] / "meshes"
"""The meshes shipped inside the package."""


def mesh_roots() -> list[Path]:
    """Folders searched for a mesh name, first match wins.

    Returns
    -------
    ``[$NNWARP_MESHES, SHIPPED]``, or ``[SHIPPED]`` when the variable is unset or empty.
    """
    env = os.environ.get(ENV_VAR, "").strip()
    if env and not Path(env).is_dir():  # a typo: only the shipped meshes are found
        warnings.warn(
            f"{ENV_VAR}={env}: no such folder; the meshes shipped in the package are used",
            stacklevel=2,
        )
    return [Path(env), SHIPPED] if env else [SHIPPED]


def present(candidate: Path) -> bool:
    """Whether a file, its ``.gz`` twin, a TetGen pair or a folder lies at ``candidate``."""
    if not candidate.name:  # "/", "." or "": a folder, with no twin or pair beside it
        return candidate.exists()
    twins = (candidate, candidate.with_name(candidate.name + ".gz"))
    tetgen = (candidate.with_name(candidate.name + s) for s in (".node", ".node.gz"))
    return any(p.exists() for p in twins) or any(p.is_file() for p in tetgen)


def find_mesh(name: str | os.PathLike[str]) -> Path | None:
    """The path of a shipped (or overriding) mesh file or folder, or None if absent.

    Parameters
    ----------
    name : path relative to a mesh folder, e.g. ``"nnwarp-authors/dummybar.1"``,
        ``"classic/bunny.off"`` or ``"nnwarp-authors"`` (a folder).

    Returns
    -------
    ``root / name`` for the first root of `mesh_roots` that has it (without any ``.gz``:
    the readers find the twin), else None.
    """
    for root in mesh_roots():
        candidate = root / name
        if present(candidate):
            return candidate
    return None


def mesh_path(name: str | os.PathLike[str]) -> Path:
    """Like `find_mesh`, but raise when no folder has the name.

    Parameters
    ----------
    name : path relative to a mesh folder (see `find_mesh`).

    Returns
    -------
    The path to give to a reader (`nnwarp.mesh.io.read_mesh`, `read_anchor_dofs`, ...).

    Raises
    ------
    MeshFileError
        Naming every folder searched, when none of them has it.
    """
    found = find_mesh(name)
    if found is None:
        searched = ", ".join(
            f"{root} (${ENV_VAR})" if root != SHIPPED else f"{root} (shipped)"
            for root in mesh_roots()
        )
        raise MeshFileError(name, f"no such mesh in {searched}; see {SHIPPED / 'MANIFEST.md'}")
    return found

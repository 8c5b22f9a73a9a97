"""Full FEM's reference of a comparison kept on disk, so that a rerun reuses it.

`nnwarp compare` measures every method against full FEM, which is most of its time on
a large mesh (the dragon's static Neo-Hookean equilibrium at the generalization suite's
25 % level: about a minute; a 100-frame run: minutes). With ``--out DIR`` the reference
is kept in DIR as ``full-<key>.npz`` (its row of figures and its poses), and a later
comparison with the same key takes it from there instead of solving again: another set
of methods or nets, a refinement, or a run stopped after the reference was solved.

The key is a SHA-256 over everything full FEM's answer depends on: the library's
version, the mesh's nodes and tets, the anchors, the external nodal forces (gravity,
direction, magnitude and density are in them), and the comparison's material and
stepping settings (`REFERENCE_SETTINGS`). A file that cannot be read, or whose key or
shapes do not match, is not used (a warning says so) and is written anew. Files are
written atomically and read without pickle.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from pathlib import Path

import numpy as np

from nnwarp import __version__
from nnwarp.files import ARCHIVE_ERRORS, atomic_write_with

__all__ = ["REFERENCE_SETTINGS", "ReferenceStore"]

REFERENCE_SETTINGS = (
    "material",
    "young",
    "poisson",
    "density",
    "rayleigh",
    "damping",
    "integrator",
    "dt",
    "frames",
    "static",
    "timing_frames",
    "fixed_dofs",
)
"""The `nnwarp.evaluate.compare.CompareConfig` fields that full FEM's reference depends
on (with the forces); the others (net, precision, refinement, dynamics fix, domains,
workers, choice) change only the other rows."""


class ReferenceStore:
    """Where one comparison's reference is kept (see the module docstring).

    Parameters
    ----------
    folder : the folder (``nnwarp compare --out``).
    mesh_nodes : (n,3) rest positions; tets : (m,4); anchors : (k,) anchored nodes.
    forces : (n,3) external nodal forces.
    settings : the `REFERENCE_SETTINGS` values (name -> value).

    Attributes
    ----------
    path : ``folder / f"full-{key}.npz"``.
    """

    def __init__(
        self,
        folder: str | Path,
        mesh_nodes: np.ndarray,
        tets: np.ndarray,
        anchors: np.ndarray,
        forces: np.ndarray,
        settings: dict[str, object],
    ) -> None:
        digest = hashlib.sha256(__version__.encode())
        for array in (mesh_nodes, tets, anchors, forces):
            a = np.ascontiguousarray(array)
            digest.update(f"{a.dtype}{a.shape}".encode())
            digest.update(a.tobytes())
        digest.update(json.dumps(settings, sort_keys=True, default=list).encode())
        self.key = digest.hexdigest()[:24]
        self.n_nodes = len(mesh_nodes)
        self.path = Path(folder) / f"full-{self.key}.npz"

    def load(self) -> tuple[dict, np.ndarray] | None:
        """(full FEM's row, its poses: static (n,3), a run (frames,n,3)) kept in `path`,
        or None when there is none or it cannot be used (with a warning)."""
        if not self.path.exists():
            return None
        try:
            with np.load(self.path, allow_pickle=False) as z:
                key, row, poses = str(z["key"]), json.loads(str(z["row"])), z["poses"]
        except (*ARCHIVE_ERRORS, ValueError, KeyError) as exc:
            warnings.warn(f"{self.path}: not a kept reference ({exc}); solving again", stacklevel=2)
            return None
        if key != self.key or poses.shape[-2:] != (self.n_nodes, 3) or not isinstance(row, dict):
            warnings.warn(f"{self.path}: another reference; solving again", stacklevel=2)
            return None
        return row, poses

    def save(self, row: dict, poses: np.ndarray) -> None:
        """Keep full FEM's row and poses in `path` (atomically)."""
        arrays = {"key": np.array(self.key), "row": np.array(json.dumps(row))}
        arrays["poses"] = np.asarray(poses, dtype=np.float64)

        def write(tmp: str) -> None:
            with open(tmp, "wb") as fh:  # a handle: savez adds no ".npz" of its own
                np.savez_compressed(fh, **arrays)

        atomic_write_with(self.path, write)

"""Side-by-side offscreen renders of deformed shapes (matplotlib, Agg).

Each panel draws the deformed boundary surface projected on the xy plane, faces sorted
back to front along z (painter's order) and coloured by the displacement magnitude
(mean over the face's corners), with one colour scale shared by all panels.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nnwarp.errors import ParameterError
from nnwarp.files import atomic_write_with
from nnwarp.mesh.tetmesh import TetMesh


def render_comparison(
    mesh: TetMesh,
    displacements: dict[str, np.ndarray],
    path: str | Path,
    title: str = "",
    cmap: str = "viridis",
    values: dict[str, np.ndarray] | None = None,
    value_label: str = "|u|",
) -> Path:
    """Write a PNG with one xy-projection panel per displacement.

    Parameters
    ----------
    mesh : rest mesh.
    displacements : panel title -> (n,3) displacement, e.g. {"full FEM": u, "NNWarp":
        u_nn, "linear": u_lin}.
    path : PNG file, written atomically.
    title : figure title.
    cmap : matplotlib colour map of |u|.
    values : optional panel title -> (n,) per-node values coloured instead of |u| (e.g.
        each node's error against full FEM); panels without an entry show |u|.
    value_label : the colour bar's label.

    Returns
    -------
    The path written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection

    if not displacements:
        raise ParameterError("render_comparison needs at least one displacement")
    faces = mesh.boundary_faces
    mags = {}
    for name, u in displacements.items():
        u = np.asarray(u, dtype=np.float64)
        if u.shape != mesh.X.shape:
            raise ParameterError(
                f"displacement {name!r} has shape {u.shape}, expected {mesh.X.shape}"
            )
        per_node = np.linalg.norm(u, axis=1)
        if values is not None and name in values:
            per_node = np.asarray(values[name], dtype=np.float64).reshape(-1)
            if per_node.shape != (mesh.n_nodes,):
                raise ParameterError(f"values {name!r} must have shape ({mesh.n_nodes},)")
        mags[name] = per_node[faces].mean(axis=1)
    vmax = max(float(m.max()) for m in mags.values()) or 1.0
    deformed = {k: mesh.X + np.asarray(u) for k, u in displacements.items()}
    allx = np.concatenate([x for x in deformed.values()] + [mesh.X])
    lo, hi = allx.min(axis=0), allx.max(axis=0)
    pad = 0.05 * float(np.max(hi - lo))
    n = len(displacements)
    fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 4.2), squeeze=False)
    norm = matplotlib.colors.Normalize(0.0, vmax)
    for ax, (name, x) in zip(axes[0], deformed.items(), strict=True):
        tri = x[faces]
        order = np.argsort(tri[:, :, 2].mean(axis=1))
        rest = PolyCollection(mesh.X[faces][:, :, :2], facecolors="none", edgecolors="0.85", lw=0.2)
        ax.add_collection(rest)
        pc = PolyCollection(tri[order][:, :, :2], array=mags[name][order], cmap=cmap, norm=norm)
        pc.set_edgecolor("k")
        pc.set_linewidth(0.1)
        ax.add_collection(pc)
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
        ax.set_aspect("equal")
        ax.set_title(name)
        ax.set_xlabel("x")
        ax.set_ylabel("y")
    fig.colorbar(
        matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap),
        ax=list(axes[0]),
        shrink=0.8,
        label=value_label,
    )
    if title:
        fig.suptitle(title)
    path = Path(path)
    atomic_write_with(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
    plt.close(fig)
    return path

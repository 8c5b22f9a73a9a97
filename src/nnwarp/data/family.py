"""The training family: generated shapes with varied anchor layouts, for a net that
generalizes beyond the one-face-anchored beam.

The paper trains on one beam anchored at one end face, with force directions in one
octant. Its features then meet values they never saw on bodies anchored otherwise: a
figure standing on its feet has every node above its anchors, so its digression feature
(the angle to the force seen from the nearest anchor) sits at the end of the range the
beam never reaches, and the net's correction turns into noise that inverts elements
(docs/results.md, "Generalization"). The family covers those layouts with small meshes:

- ``beam``: the authors' training beam (added by the recipe from its own files);
- ``table``: a slab on four legs, anchored at the four feet (separate regions);
- ``arch``: a span on two pillars, anchored at both feet;
- ``column``: a standing 1 x 3 x 1 column anchored at its base;
- ``band``: the 6 x 1 x 1 beam held at a band around its middle;
- ``L``: the L-shaped beam anchored at its far end.

`write_family` writes the generated members as TetGen files with the anchor predicate
of each; `scripts/make_family_net.sh` generates a dataset per member with force
directions over the whole sphere (`nnwarp data generate --directions sphere`) and trains
one net on the pooled poses (`nnwarp train DS1 DS2 ...`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from nnwarp.mesh.generate import beam_shape, box_beam, box_union
from nnwarp.mesh.io import write_mesh
from nnwarp.mesh.tetmesh import TetMesh

__all__ = ["FAMILY", "table_mesh", "write_family"]


def table_mesh(cell: float = 0.25) -> TetMesh:
    """A 4 x 0.5 x 2 slab on four 0.5 x 1.5 x 0.5 legs (at cell 0.25), feet at y = 0."""
    slab = ((0, 6, 0), (16, 8, 8))
    legs = [((i, 0, k), (i + 2, 6, k + 2)) for i in (0, 14) for k in (0, 6)]
    return box_union([slab, *legs], (cell, cell, cell), name="table")


def _arch() -> TetMesh:
    span = ((0, 8, 0), (20, 10, 4))
    pillars = [((0, 0, 0), (3, 8, 4)), ((17, 0, 0), (20, 8, 4))]
    return box_union([span, *pillars], (0.25, 0.25, 0.25), name="arch")


def _column() -> TetMesh:
    mesh = box_beam(size=(1.0, 3.0, 1.0), resolution=(4, 12, 4), name="column")
    return TetMesh(mesh.X - np.array([0.0, mesh.X[:, 1].min(), 0.0]), mesh.tets, name="column")


def _band() -> TetMesh:
    return box_beam(size=(6.0, 1.0, 1.0), resolution=(24, 4, 4), name="band")


def _l_beam() -> TetMesh:
    base = beam_shape("L", resolution=(24, 4, 4), size=(6.0, 1.0, 1.0))
    X = base.X * np.array([-1.0, 1.0, -1.0])  # anchored at +x, like the training beam
    return TetMesh(X, base.tets, name="L")


FAMILY: dict[str, tuple[Callable[[], TetMesh], str]] = {
    "table": (table_mesh, "y < 1e-6"),
    "arch": (_arch, "y < 1e-6"),
    "column": (_column, "y < 1e-6"),
    "band": (_band, "x > -0.3 and x < 0.3"),
    "L": (_l_beam, "x > 2.999"),
}
"""Generated members: name -> (mesh builder, anchor predicate)."""


def write_family(folder: str | Path) -> list[tuple[str, Path, str]]:
    """Write every generated member as TetGen files ``folder/<name>.node`` / ``.ele``.

    Returns
    -------
    (name, mesh path without extension, anchor predicate) per member.
    """

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for name, (build, anchors) in FAMILY.items():
        base = folder / name
        write_mesh(build(), base.with_suffix(".node"))
        out.append((name, base, anchors))
    return out

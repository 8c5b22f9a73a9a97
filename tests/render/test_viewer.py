"""The drag force of the interactive viewer (no window needed)."""

from __future__ import annotations

import numpy as np

from nnwarp.render.viewer import make_viewer


def test_drag_pulls_the_grabbed_node_along_the_drag():
    viewer = make_viewer("beam", anchors="x > 2.9")
    tip = int(np.argmin(viewer.mesh.X[:, 0]))
    assert viewer.nearest_surface_node(viewer.mesh.X[tip] + [-0.01, 0, 0]) == tip
    assert not viewer.forces().any()
    viewer.pull_node(tip, viewer.mesh.X[tip] + [0.0, 0.0, 0.5])
    f = viewer.forces()
    assert np.flatnonzero(np.abs(f).sum(axis=1)).tolist() == [tip]
    assert f[tip, 2] > 0 and f[tip, 0] == f[tip, 1] == 0
    for _ in range(5):
        viewer.advance()
    assert viewer.state.u[tip, 2] > 0
    viewer.pull_node(None)
    assert not viewer.forces().any()

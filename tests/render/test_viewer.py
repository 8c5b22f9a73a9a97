"""The drag force of the interactive viewer, and what it registers with polyscope for a
scene (its colliders, both bodies): a fake polyscope module, no window needed."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nnwarp.render.viewer import _register, make_viewer

SCENES = Path(__file__).resolve().parents[2] / "examples" / "scenes"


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


class _Structure:
    """What a fake polyscope structure records."""

    def __init__(self, kind, name, points, faces=None):
        self.kind, self.name = kind, name
        self.points = np.array(points, dtype=float)
        self.faces = None if faces is None else np.array(faces)
        self.color = None

    def set_color(self, color):
        self.color = tuple(color)

    def set_radius(self, r):
        self.radius = r

    def set_enabled(self, on):
        self.enabled = on

    def update_vertex_positions(self, points):
        self.points = np.array(points, dtype=float)


class FakePolyscope:
    """The part of polyscope the viewer calls, recording what it is given (no window)."""

    def __init__(self):
        self.structures = {}
        self.shots = []

    def _add(self, kind, name, points, faces=None, **_):
        self.structures[name] = _Structure(kind, name, points, faces)
        return self.structures[name]

    def register_surface_mesh(self, name, V, F, **kw):
        return self._add("surface", name, V, F)

    def register_point_cloud(self, name, P, **kw):
        return self._add("points", name, P)

    def register_curve_network(self, name, P, E, **kw):
        return self._add("curve", name, P, E)

    def has_curve_network(self, name):
        return name in self.structures

    def get_curve_network(self, name):
        return self.structures[name]

    def screenshot(self, path, transparent_bg=True):
        self.shots.append(path)
        Path(path).write_bytes(b"png")

    def __getattr__(self, name):  # init, set_up_dir, ...: accepted, ignored
        return lambda *a, **k: None


def _scene_viewer(name):
    from nnwarp.render.viewer import scene_viewer
    from nnwarp.scene import Scene, build_simulator

    scene = Scene.from_toml(SCENES / name).with_overrides(resolution=[12, 2, 2])
    return scene_viewer(build_simulator(scene))


def test_a_scenes_colliders_are_registered_as_grey_surfaces_beside_the_body():
    from nnwarp.render.viewer import COLLIDER_COLOR, SURFACE

    viewer = _scene_viewer("beam_on_box.toml")
    ps = FakePolyscope()
    _register(ps, viewer)
    assert set(ps.structures) == {SURFACE, "anchors", "collider_1"}
    box = ps.structures["collider_1"]
    assert box.kind == "surface" and box.color == COLLIDER_COLOR and len(box.faces) == 12
    # the scene's box, [-3.5, -1] x [-3, -1.2] x [-1, 1]
    np.testing.assert_allclose(box.points.min(axis=0), [-3.5, -3.0, -1.0])
    np.testing.assert_allclose(box.points.max(axis=0), [-1.0, -1.2, 1.0])
    assert np.all(viewer.mesh.X[viewer.anchors, 0] > 2.9)
    np.testing.assert_array_equal(ps.structures["anchors"].points, viewer.mesh.X[viewer.anchors])


def test_the_scene_viewer_steps_the_contact_and_shows_both_bodies(tmp_path, monkeypatch):
    from nnwarp.render import viewer as module

    viewer = _scene_viewer("beam_on_plane.toml")
    ps = FakePolyscope()
    monkeypatch.setattr(module, "_polyscope", lambda: ps)
    # the scripted pull drags the free tip 0.3 bounding radii down, under gravity: the
    # plane y = -1.3 holds it
    path = module.run_viewer(viewer, screenshot=tmp_path / "shot.png", frames=60)
    assert path.read_bytes() == b"png"
    quad = ps.structures["collider_1"].points
    np.testing.assert_allclose(quad[:, 1], -1.3)
    shown = ps.structures[module.SURFACE].points
    np.testing.assert_allclose(shown, viewer.positions)
    assert shown[:, 1].min() < -1.25  # it reached the plane ...
    assert shown[:, 1].min() > -1.3 - 1e-9  # ... and stayed above it

    two = _scene_viewer("beam_on_beam.toml")
    _register(ps := FakePolyscope(), two)
    assert "collider_1" not in ps.structures  # no static collider in that scene
    n = two.mesh.n_nodes
    assert len(ps.structures[module.SURFACE].points) == n  # both beams, one surface
    # each beam's anchors, in the stacked numbering: +x end of the first, -x of the second
    X = two.mesh.X[two.anchors]
    assert np.any(X[:, 0] > 2.9) and np.any(X[:, 0] < -2.9)
    assert np.all(np.abs(X[:, 0]) > 2.9)


def test_view_with_a_scene_refuses_the_mesh_options(capsys):
    from nnwarp.cli import main

    scene = str(SCENES / "beam_on_plane.toml")
    assert main(["view", scene, "--young", "5e4", "--gravity"]) == 2
    err = capsys.readouterr().err
    assert "a scene sets its own model; --gravity, --young apply to a mesh" in err
    assert main(["view", scene, "--young", "3"]) == 2  # one option: "applies", not "apply"
    assert "a scene sets its own model; --young applies to a mesh" in capsys.readouterr().err


def test_the_scripted_pull_of_a_scene_without_anchors_takes_a_free_node(tmp_path, monkeypatch):
    """Lamé's cylinder has no fully anchored node, only symmetry planes and plane strain:
    the screenshot ended in "zero-size array to reduction operation minimum"."""
    from nnwarp.render import viewer as module
    from nnwarp.scene import Scene, build_simulator

    viewer = module.scene_viewer(build_simulator(Scene.from_toml(SCENES / "lame_cylinder.toml")))
    assert not len(viewer.anchors) and len(viewer.fixed_dofs)
    node = viewer.pulled_node()
    x, y, _ = viewer.mesh.X[node]  # the outer wall, midway between the planes x = 0, y = 0
    np.testing.assert_allclose([np.hypot(x, y), np.arctan2(y, x)], [2.0, np.pi / 4], atol=0.1)
    ps = FakePolyscope()
    monkeypatch.setattr(module, "_polyscope", lambda: ps)
    path = module.run_viewer(viewer, screenshot=tmp_path / "lame.png", frames=2)
    assert path.read_bytes() == b"png"
    assert viewer.state.u[node, 1] < 0  # pulled down, its y free
    beam = make_viewer("beam", anchors="x > 2.9")  # with anchors: the node farthest from them
    assert beam.mesh.X[beam.pulled_node(), 0] == beam.mesh.X[:, 0].min()

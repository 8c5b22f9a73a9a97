"""``[[colliders]]`` in scene files: parsing, clear errors naming the table and key, and
a scene that runs with contact."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nnwarp.contact.colliders import Box, MeshCollider, Plane, Sphere
from nnwarp.contact.simulator import ContactSimulator
from nnwarp.contact.tables import parse_colliders
from nnwarp.errors import ParameterError
from nnwarp.scene import Scene, build_simulator

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "scenes"


def test_every_type_parses_and_builds():
    specs = parse_colliders(
        [
            {"type": "plane", "point": [0, -1.3, 0], "normal": [0, 1, 0], "friction": 0.5},
            {"type": "sphere", "center": [-2, -2, 0], "radius": 1},
            {"type": "box", "min": [-3, -3, -1], "max": [-1, -1.2, 1], "friction": 0},
        ]
    )
    built = [s.build() for s in specs]
    assert [type(c) for c in built] == [Plane, Sphere, Box]
    assert built[0].friction == 0.5 and built[1].radius == 1.0 and built[1].friction == 0.0
    assert parse_colliders([s.to_dict() for s in specs]) == specs


def test_a_mesh_collider_is_read_relative_to_the_scene(tmp_path):
    pytest.importorskip("igl")
    trimesh = pytest.importorskip("trimesh")
    trimesh.creation.box(extents=(1.0, 1.0, 1.0)).export(tmp_path / "step.obj")
    scene = Scene.from_dict(
        {"colliders": [{"type": "mesh", "path": "step.obj", "friction": 0.2}]},
        tmp_path / "scene.toml",
    )
    (collider,) = [c.build(scene.resolve) for c in scene.colliders]
    assert isinstance(collider, MeshCollider) and collider.friction == 0.2
    assert collider.signed_distance(np.zeros((1, 3)))[0][0] == pytest.approx(-0.5)


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"type": "cone"}, r"\[\[colliders\]\] #1 type must be one of plane, sphere, box, mesh"),
        ({"type": "plane", "point": [0, 0, 0]}, r"#1 \(plane\) needs point and normal"),
        (
            {"type": "sphere", "center": [0, 0, 0], "radius": 1, "size": 2},
            r"#1 \(sphere\) unknown key 'size'",
        ),
        ({"type": "box", "min": [0, 0], "max": [1, 1, 1]}, r"#1 \(box\) min must be a list of 3"),
        (
            {"type": "box", "min": [0, 0, 0], "max": [1, -1, 1]},
            r"#1 \(box\): box min must be below max",
        ),
        ({"type": "sphere", "center": [0, 0, 0], "radius": -1}, r"#1 \(sphere\): sphere radius"),
        (
            {"type": "plane", "point": [0, 0, 0], "normal": [0, 0, 0]},
            r"#1 \(plane\): plane normal must not be zero",
        ),
        (
            {"type": "plane", "point": [0, 0, 0], "normal": [0, 1, 0], "friction": -1},
            r"#1 \(plane\) friction must be >= 0",
        ),
        ({"type": "mesh", "path": ""}, r"#1 \(mesh\) path must be a non-empty string"),
    ],
)
def test_bad_tables_name_the_table_and_the_key(table, message):
    with pytest.raises(ParameterError, match=message):
        Scene.from_dict({"colliders": [table]}, Path("scene.toml"))


def test_colliders_must_be_tables_and_a_missing_mesh_file_names_the_table(tmp_path):
    with pytest.raises(ParameterError, match="colliders must be"):
        Scene.from_dict({"colliders": {"type": "plane"}})
    table = {"type": "mesh", "path": "nowhere.obj"}
    scene = Scene.from_dict({"colliders": [table]}, tmp_path / "scene.toml")
    with pytest.raises(ParameterError, match=r"\[\[colliders\]\] #1 \(mesh\) path"):
        scene.colliders[0].build(scene.resolve)


def test_a_missing_mesh_collider_file_is_named_resolved_and_absolute(tmp_path, monkeypatch):
    """The message was only "nowhere.obj: file not found" for a scene given by a relative
    path, unlike a missing [mesh], anchor or net file."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "scenes").mkdir()
    table = {"type": "mesh", "path": "nowhere.obj"}
    scene = Scene.from_dict({"colliders": [table]}, Path("scenes/scene.toml"))
    with pytest.raises(ParameterError) as err:
        scene.colliders[0].build(scene.resolve)
    message = f"[[colliders]] #1 (mesh) path: {tmp_path / 'scenes' / 'nowhere.obj'}: file not"
    assert message in str(err.value), err.value


def test_colliders_with_domains_are_refused_before_anything_is_built(monkeypatch):
    """The substructured simulator (two worker processes here) was built first, and not
    closed when the error came."""
    import nnwarp.scene

    def built(*args, **kwargs):
        raise AssertionError("a simulator was built")

    monkeypatch.setattr(nnwarp.scene, "build_substructured", built)
    monkeypatch.setattr(nnwarp.scene, "build", built)
    plane = {"type": "plane", "point": [0.0, -5.0, 0.0], "normal": [0.0, 1.0, 0.0]}
    mesh = {"generator": "T", "resolution": [6, 1, 1], "domains": "generator", "workers": 2}
    scene = Scene.from_dict({"mesh": mesh, "colliders": [plane]}, Path("t.toml"))
    with pytest.raises(ParameterError, match=r"^t\.toml: \[\[colliders\]\]: contact runs unsub"):
        build_simulator(scene)


def test_shipped_contact_scenes_build_a_contact_simulator():
    for name in ("beam_on_plane", "beam_on_sphere", "beam_on_box"):
        scene = Scene.from_toml(EXAMPLES / f"{name}.toml")
        assert len(scene.colliders) == 1
        small = scene.with_overrides(resolution=[6, 1, 1], frames=2)
        assert small.colliders == scene.colliders  # the overrides keep the colliders
        built = build_simulator(small)
        assert isinstance(built.simulator, ContactSimulator)
        assert built.simulator.sim.__class__.__name__ == "NNWarpSimulator"


def test_a_static_solve_of_a_scene_with_colliders_is_refused(tmp_path):
    from nnwarp.solve import solve_scene

    scene = Scene.from_toml(EXAMPLES / "beam_on_plane.toml")
    with pytest.raises(ParameterError, match="time steps only"):
        solve_scene(scene, folder=tmp_path)


def test_refining_frames_is_refused_with_colliders():
    # the refinement solves the step without contact and would replace the corrected
    # frame by one inside the collider
    plane = {"type": "plane", "point": [0.0, -1.3, 0.0], "normal": [0.0, 1.0, 0.0]}
    data = {"method": {"max_residual": 0.1, "on_residual": "refine"}, "colliders": [plane]}
    with pytest.raises(
        ParameterError, match=r"on_residual = 'refine' cannot be used with \[\[colliders\]\]"
    ):
        Scene.from_dict(data)
    scene = Scene.from_dict({**data, "method": {"max_residual": 0.1}})
    with pytest.raises(ParameterError, match="on_residual"):
        scene.with_overrides(on_residual="refine")
    assert Scene.from_dict({**data, "colliders": []}).method.on_residual == "refine"


def test_a_body_inside_a_collider_at_rest_is_refused():
    """A plane through the default beam (its rest pose half below the plane) would be
    pushed out by contact in the first frames and crushed; the shipped scenes touch."""
    for point, inside in (([0.0, 0.0, 0.0], True), ([0.0, -0.5, 0.0], False)):
        plane = {"type": "plane", "point": point, "normal": [0.0, 1.0, 0.0]}
        scene = Scene.from_dict({"colliders": [plane], "output": {"frames": 1}})
        small = scene.with_overrides(resolution=[6, 1, 1])
        if inside:
            with pytest.raises(ParameterError, match=r"inside \[\[colliders\]\] #1 at rest"):
                build_simulator(small)
        else:
            build_simulator(small).simulator.close()


def test_a_thin_collider_through_the_body_between_its_nodes_is_refused():
    """A wall through the 12x2x2 beam between two planes of nodes (x = 0 and 0.5) holds
    no node but cuts 24 of its 288 tets; it was let through, and had no effect. The tet
    centres are tested too."""
    wall = {"type": "box", "min": [0.15, -3.0, -2.0], "max": [0.35, 3.0, 2.0]}
    scene = Scene.from_dict(
        {
            "mesh": {"generator": "beam", "resolution": [12, 2, 2]},
            "colliders": [wall],
            "output": {"frames": 1},
        }
    )
    with pytest.raises(ParameterError, match=r"inside \[\[colliders\]\] #1 at rest \(\d+ of"):
        build_simulator(scene)
    beside = {**wall, "min": [3.1, -3.0, -2.0], "max": [3.3, 3.0, 2.0]}
    build_simulator(Scene.from_dict({**scene.to_dict(), "colliders": [beside]})).simulator.close()


def test_an_output_name_is_a_plain_file_name():
    for name in ("../../escape", "a/b", "..", "c\\d"):
        with pytest.raises(ParameterError, match=r"\[output\] name must be a plain file name"):
            Scene.from_dict({"output": {"name": name}})
    assert Scene.from_dict({"output": {"name": "beam.v2"}}).output.name == "beam.v2"

"""`nnwarp solve`: a scene's static equilibrium as a field, and the Lame benchmark."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import meshio
import numpy as np
import pytest

from nnwarp.cli import main
from nnwarp.errors import NNWarpError, ParameterError
from nnwarp.evaluate.analytic import lame_radial_displacement, lame_wall_error
from nnwarp.mesh.generate import quarter_annulus
from nnwarp.scene import Scene, build_simulator, scene_setup
from nnwarp.solve import solve_scene

LAME = Path(__file__).resolve().parents[1] / "examples" / "scenes" / "lame_cylinder.toml"


def lame_error(scene: Scene, result) -> float:  # noqa: ANN001 - a SolveResult
    (a, b), mat = scene.mesh.radii, scene.material
    p = scene.forces[0].params["pressure"]
    return lame_wall_error(result.mesh, result.u, a, b, p, mat.young, mat.poisson)["relative_error"]


@pytest.mark.parametrize("method", ["linear", "full"])
def test_lame_cylinder_within_one_percent(method: str, tmp_path: Path) -> None:
    """The shipped scene: u_r at the inner wall within 1 % of Lame's closed form."""
    scene = Scene.from_toml(LAME)
    result = solve_scene(scene, method, tmp_path)
    assert result.converged
    assert abs(lame_error(scene, result)) < 0.01
    assert np.all(result.u[:, 2] == 0.0)  # plane strain: u_z held on every node


def test_lame_cylinder_converges_at_rate_two(tmp_path: Path) -> None:
    scene = Scene.from_toml(LAME)
    errors = []
    for k, res in enumerate([(4, 6, 1), (8, 12, 1), (16, 24, 1)]):
        s = scene.with_overrides(resolution=list(res))
        errors.append(abs(lame_error(s, solve_scene(s, "linear", tmp_path / str(k)))))
    rate = np.polyfit(np.log([1, 0.5, 0.25]), np.log(errors), 1)[0]
    assert 1.8 < rate < 2.2, (errors, rate)


def test_lame_closed_form_at_the_walls() -> None:
    # sigma_r(b) = 0 and u_r from the hoop strain: u_r(b) = b eps_t at r = b
    a, b, p, E, nu = 1.0, 3.0, 2.0, 10.0, 0.25
    s_t = p * a * a / (b * b - a * a) * 2.0  # hoop stress at r = b; sigma_r(b) = 0
    s_z = nu * s_t  # plane strain
    eps_t = (s_t - nu * s_z) / E
    assert math.isclose(lame_radial_displacement(b, a, b, p, E, nu), b * eps_t, rel_tol=1e-12)


def test_quarter_annulus_is_positive_and_on_its_planes() -> None:
    mesh = quarter_annulus(1.0, 2.0, 0.2, (3, 5, 2))
    assert mesh.n_nodes == 4 * 6 * 3 and mesh.n_tets == 6 * 3 * 5 * 2
    assert (mesh.volumes > 0).all()
    assert np.isclose(mesh.volume, 0.2 * np.pi * 3 / 4, rtol=0.05)
    assert (mesh.X[:, 0] == 0).sum() == 4 * 3 and (mesh.X[:, 1] == 0).sum() == 4 * 3


def test_solve_command_writes_the_fields_and_the_figures(tmp_path: Path, capsys) -> None:
    out, js = tmp_path / "out", tmp_path / "figures.json"
    scene = tmp_path / "lame.toml"
    text = LAME.read_text().replace("resolution = [16, 24, 1]", "resolution = [4, 6, 1]")
    scene.write_text(text)
    code = main(["solve", str(scene), "--method", "full", "--out", str(out), "--json", str(js)])
    assert code == 0
    printed = capsys.readouterr().out
    assert "Newton 1: residual" in printed and "load step to 1.0000" in printed
    assert "physics check: relative residual" in printed
    assert "buckling check: the linear branch is stable" in printed  # a pressurized tube
    m = meshio.read(out / "static.vtu")
    for name in ("displacement", "von_mises", "green_strain", "residual", "fixed_components"):
        assert name in m.point_data, name
    assert m.point_data["displacement"].shape == (len(m.points), 3)
    # the points are the pose, as a simulation's frames (the rest ones drew as the pose)
    from nnwarp.render.series import read_frame
    from nnwarp.scene import Scene
    from nnwarp.solve import scene_setup

    rest = scene_setup(Scene.from_toml(scene)).body.mesh.X
    drawn, u = read_frame(out / "static.vtu")
    np.testing.assert_allclose(drawn.X, rest, atol=1e-12)
    np.testing.assert_allclose(m.points, rest + u, atol=1e-12)
    figures = json.loads(js.read_text())
    assert figures["converged"] is True and figures["method"] == "full"
    assert figures["relative_residual"] < 1e-8
    assert 1e-4 < figures["max_displacement"] < 3e-4
    assert 15 < figures["von_mises_max"] < 30  # Lame: 23.1 Pa at the inner wall
    assert figures["stability"]["buckles"] is False


def test_solve_warns_where_the_load_buckles_the_body(tmp_path: Path, capsys) -> None:
    """A beam anchored at its +x end under its own weight along +x: at E = 1e3 the load is
    twice the linear branch's first buckling load (tests/evaluate/test_compare.py), so a
    linear solve warns that it stays on the linear branch."""
    scene = tmp_path / "column.toml"
    scene.write_text(
        '[mesh]\ngenerator = "beam"\nresolution = [12, 2, 2]\nanchors = "x > 2.9"\n'
        '[material]\nmodel = "neo-hookean"\nyoung = 1e3\npoisson = 0.3\n'
        '[method]\nname = "linear"\n'
        '[[forces]]\ntype = "gravity"\ng = [9.8, 0.0, 0.0]\n'
    )
    js = tmp_path / "figures.json"
    with pytest.warns(UserWarning, match="linear stays on the linear branch"):
        code = main(["solve", str(scene), "--out", str(tmp_path / "out"), "--json", str(js)])
    assert code == 0
    assert "buckling check: buckles: the load is 1.99 x" in capsys.readouterr().out
    stability = json.loads(js.read_text())["stability"]
    assert stability["buckles"] is True and stability["load_factor"] == pytest.approx(0.501, 0.01)


def write_scene(tmp_path: Path, constraints: str) -> Path:
    path = tmp_path / "s.toml"
    path.write_text(
        '[mesh]\ngenerator = "quarter-annulus"\nresolution = [2, 3, 1]\n'
        '[method]\nname = "linear"\n' + constraints
    )
    return path


@pytest.mark.parametrize(
    ("constraints", "message"),
    [
        ('[[constraints]]\nwhere = "x < 1e-9"\ncomponents = "xw"\n', "components must be letters"),
        ('[[constraints]]\nwhere = "x < 1e-9"\ncomponents = "xx"\n', "twice"),
        ('[[constraints]]\ncomponents = "x"\n', "needs where"),
        (
            '[[constraints]]\nwhere = "x < 1e-9"\nnodes = [1]\n',
            "gives both where and nodes; keep one of them",
        ),
        ('[[constraints]]\nwhere = "q < 1"\n', "cannot parse"),
        ('[[constraints]]\nwhere = "x < 1e-9"\nfixed = true\n', "unknown key 'fixed'"),
        ('[[constraints]]\nwhere = "x < 1e-9"\nramp = 1.0\n', "ramp needs a displacement"),
        ('[[constraints]]\nwhere = "x < 1e-9"\ndisplacement = [1, 2]\n', "list of 3 numbers"),
        (
            '[[constraints]]\nwhere = "x < 1e-9"\nrotation = { axis = [0, 0, 0], degrees = 9 }\n',
            "axis must not be zero",
        ),
        (
            '[[constraints]]\nwhere = "x < 1e-9"\nrotation = { degrees = 9 }\n',
            "rotation needs axis",
        ),
        (
            '[[constraints]]\nwhere = "x < 1e-9"\ndisplacement = [1, 0, 0]\nramp = -1\n',
            "ramp >= 0",
        ),
    ],
)
def test_bad_constraint_tables_are_named(tmp_path: Path, constraints: str, message: str) -> None:
    path = write_scene(tmp_path, constraints)
    with pytest.raises(ParameterError, match=message) as info:
        Scene.from_toml(path)
    assert str(path) in str(info.value) and "[[constraints]] #1" in str(info.value)


def test_constraint_matching_no_node_names_the_file_and_table(tmp_path: Path) -> None:
    path = write_scene(tmp_path, '[[constraints]]\nwhere = "x > 99"\ncomponents = "x"\n')
    with pytest.raises(ParameterError, match="selects no node") as info:
        scene_setup(Scene.from_toml(path))
    assert str(path) in str(info.value) and "[[constraints]] #1" in str(info.value)


def test_constraint_by_node_list_and_anchor_file_per_dof(tmp_path: Path) -> None:
    path = write_scene(tmp_path, '[[constraints]]\nnodes = [0, 1]\ncomponents = "yz"\n')
    body = scene_setup(Scene.from_toml(path)).body
    assert body.fixed_dofs.tolist() == [1, 2, 4, 5] and body.anchors.size == 0
    dofs = tmp_path / "a.constraint.txt"
    dofs.write_text("5\n0\n1\n2\n5\n7\n")  # node 0 whole, node 1 in z, node 2 in y
    text = path.read_text().replace(
        '"quarter-annulus"\n', f'"quarter-annulus"\nanchors = "{dofs}"\n'
    )
    path.write_text(text)
    body = scene_setup(Scene.from_toml(path)).body
    assert body.anchors.tolist() == [0] and body.fixed_dofs.tolist() == [4, 5, 7]


def test_every_shipped_scene_parses() -> None:
    scenes = sorted((LAME.parents[1]).rglob("*.toml"))
    assert LAME in scenes
    for path in scenes:
        Scene.from_toml(path)


TWIST = LAME.with_name("twisted_beam.toml")


def test_a_moving_constraint_from_a_scene_holds_its_nodes_on_the_motion(tmp_path: Path) -> None:
    scene = Scene.from_toml(TWIST)
    (entry,) = scene.constraints
    assert entry.motion is not None and entry.motion.ramp == 1.0
    assert math.degrees(entry.motion.angle) == pytest.approx(90.0)
    again = Scene.from_dict(scene.to_dict(), scene.source)
    assert again.constraints == scene.constraints  # written back as it was read
    setup = scene_setup(scene)
    moving = setup.body.moving
    assert moving is not None and len(moving) == 3 * 25  # the -x face, whole nodes
    end = np.unique(moving.dofs // 3)
    assert np.all(setup.mesh.X[end, 0] < -2.999)
    result = solve_scene(scene, "linear", tmp_path)
    x = setup.mesh.X[end] + result.u[end]  # the end face, a quarter turn about x
    np.testing.assert_allclose(x[:, 1], -setup.mesh.X[end, 2], atol=1e-12)
    np.testing.assert_allclose(x[:, 2], setup.mesh.X[end, 1], atol=1e-12)
    with pytest.raises(ParameterError, match="'corotational' method does not hold prescribed"):
        solve_scene(scene, "corotational", tmp_path)


def test_scene_split_reaches_the_generated_beam(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text('[mesh]\ngenerator = "beam"\nresolution = [6, 2, 2]\nsplit = "mirrored"\n')
    scene = Scene.from_toml(path)
    assert scene.mesh.split == "mirrored" and scene.to_dict()["mesh"]["split"] == "mirrored"
    mirrored = scene_setup(scene).mesh
    kuhn = scene_setup(Scene.from_dict({"mesh": {"resolution": [6, 2, 2]}})).mesh
    assert mirrored.n_tets == kuhn.n_tets and not np.array_equal(mirrored.tets, kuhn.tets)
    path.write_text('[mesh]\ngenerator = "beam"\nsplit = "diagonal"\n')
    with pytest.raises(ParameterError, match="split must be one of kuhn, mirrored"):
        Scene.from_toml(path)
    path.write_text('[mesh]\ngenerator = "quarter-annulus"\nsplit = "mirrored"\n')
    with pytest.raises(ParameterError, match="split belongs to a generated beam"):
        Scene.from_toml(path)


def test_solve_auto_chooses_among_the_nets_and_the_domains(tmp_path: Path, capsys) -> None:
    """``nnwarp solve --method auto``: the static pose of smallest error estimate among
    the beam net, the family net and (with [mesh] domains) substructured NNWarp."""
    path = tmp_path / "t.toml"
    path.write_text(
        '[mesh]\ngenerator = "T"\nresolution = [8, 2, 2]\ndomains = "generator"\n'
        "[material]\nyoung = 2e4\n"
        f'[output]\nfolder = "{tmp_path / "out"}"\n'
    )
    result = solve_scene(Scene.from_toml(path), "auto")
    choice = result.choice
    assert set(choice.candidates) == {"nnwarp", "family", "substructured"}
    estimates = {k: c.estimate for k, c in choice.candidates.items()}
    assert choice.name == min(estimates, key=estimates.get)
    assert result.method == f"nnwarp (auto: {choice.name})"
    assert np.array_equal(result.u, choice.candidates[choice.name].u)
    assert result.summary()["choice"]["chosen"] == choice.name
    out = tmp_path / "auto.json"
    assert main(["solve", str(path), "--method", "auto", "--json", str(out), "--quiet"]) == 0
    assert f"auto: chose {choice.name}" in capsys.readouterr().out
    assert json.loads(out.read_text())["choice"]["chosen"] == choice.name


def test_solve_with_domains_is_substructured_or_refused(tmp_path: Path) -> None:
    """``[mesh] domains`` with --method nnwarp solved the whole body before (the pose was
    bit for bit the one without domains); a method that does not substructure is
    refused, and so are a refinement and a residual threshold in ``simulate``, which the
    substructured step ignored."""
    text = (
        '[mesh]\ngenerator = "T"\nresolution = [8, 2, 2]\ndomains = "generator"\n'
        "[material]\nyoung = 2e4\n"
        f'[output]\nfolder = "{tmp_path / "out"}"\nframes = 2\n'
    )
    (tmp_path / "t.toml").write_text(text)
    (tmp_path / "whole.toml").write_text(text.replace('domains = "generator"\n', ""))
    scene = Scene.from_toml(tmp_path / "t.toml")
    sub = solve_scene(scene, "nnwarp")
    whole = solve_scene(Scene.from_toml(tmp_path / "whole.toml"), "nnwarp")
    assert sub.method == "nnwarp (substructured)"
    assert np.abs(sub.u - whole.u).max() > 1e-3 * np.abs(whole.u).max()
    with pytest.raises(ParameterError, match="substructuring runs the nnwarp method, not 'full'"):
        solve_scene(scene, "full")
    for change in ({"refine": 2}, {"max_residual": 0.1, "on_residual": "refine"}):
        with pytest.raises(ParameterError, match="no refinement yet"):
            build_simulator(scene.with_overrides(**change))


def test_a_substructured_run_is_checked_and_stopped_by_max_residual(tmp_path: Path) -> None:
    """A substructured scene's frames had no physics check (residuals empty, no VTU field,
    max_residual refused): its glued pose is now checked under the whole body's
    material, as `nnwarp compare` checks its substructured row."""
    from nnwarp.scene import run_scene

    text = (
        '[mesh]\ngenerator = "T"\nresolution = [8, 2, 2]\ndomains = "generator"\n'
        "[material]\nyoung = 3e3\n"
        f'[output]\nfolder = "{tmp_path / "out"}"\nframes = 4\n'
    )
    (tmp_path / "t.toml").write_text(text)
    scene = Scene.from_toml(tmp_path / "t.toml")
    done = run_scene(scene, progress=False)
    assert len(done.residuals) == done.frames == 4 and min(done.residuals) > 1e-3
    # how much of it sits at the interfaces, whose kinks full FEM does not have
    assert 0.05 < done.summary()["residual_interface_share"] <= 1.0
    from dataclasses import replace

    full_space = run_scene(replace(scene, mesh=replace(scene.mesh, domains=None)), progress=False)
    assert "residual_interface_share" not in full_space.summary()
    vtu = meshio.read(tmp_path / "out" / "frame_00003.vtu")
    assert vtu.point_data["residual"].shape == (len(vtu.points),)
    stop = scene.with_overrides(max_residual=1e-3, on_residual="stop")
    stopped = run_scene(stop, progress=False)
    assert stopped.stopped and "max_residual" in stopped.stopped and stopped.frames == 0


SCENES = LAME.parent
CELLS = "resolution = [6, 1, 1]\n"


@pytest.mark.parametrize("name", ["beam_on_slab.toml", "beam_on_beam.toml"])
def test_solve_refuses_several_bodies(name: str, tmp_path: Path) -> None:
    """It solved the default beam instead, ignoring [[bodies]]."""
    with pytest.raises(ParameterError, match=r"\[\[bodies\]\].*nnwarp simulate") as info:
        solve_scene(Scene.from_toml(SCENES / name), folder=tmp_path / "out")
    assert name in str(info.value) and not (tmp_path / "out").exists()


def test_solve_refuses_domains_with_another_method_before_any_work(tmp_path: Path) -> None:
    """It built the set-up and ran the buckling check (its warning) first."""
    path = tmp_path / "Tdom.toml"
    path.write_text('[mesh]\ngenerator = "T"\nresolution = [6, 1, 1]\ndomains = "generator"\n')
    with pytest.raises(ParameterError, match=r"\[mesh\] domains: .* not 'linear'") as info:
        solve_scene(Scene.from_toml(path), "linear", tmp_path / "out")
    assert str(path) in str(info.value) and not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ('[method]\non_residual = "stop"\n', "[method] on_residual"),  # ignored before
        ('[method]\non_residual = "refine"\n', "[method] on_residual"),
        ('[mesh]\npath = "nnwarp-authors/dummybar.1"\nresolution = [12, 2, 2]\n', "resolution"),
        (
            "[[forces]]\ntype = 'point'\nnodes = [1]\nnear = [0, 0, 0]\nforce = [0, 0, 1]\n",
            "not both",
        ),
        ("[[forces]]\ntype = 'directional'\ndirection = [0, 0, 0]\n", "[[forces]] #1 direction"),
        ("[[forces]]\ntype = 'circular'\naxis = [0, 0, 0]\n", "[[forces]] #1 axis"),
        (  # the stiffness overflowed: "matrix is not positive definite (pivot nan)"
            "[material]\nyoung = 1e308\n",
            "[material] E (Young's modulus) must be at most 1e+30 Pa",
        ),
        (  # solved to max |u| inf and a NaN residual, "converged"
            "[material]\ndensity = 1e300\n",
            "[material] density must be at most 1e+30 kg/m^3",
        ),
        (  # likewise
            "[[forces]]\ntype = 'gravity'\ng = [0, -1e300, 0]\n",
            "[[forces]] #1 g must be at most 1e+30 m/s^2 in length",
        ),
        (  # density g overflowed: "force on node 0 is not finite: [0.0, -inf, 0.0]"
            "[material]\ndensity = 1e200\n[[forces]]\ntype = 'gravity'\ng = [0, -1e200, 0]\n",
            "[material] density must be at most 1e+30 kg/m^3",
        ),
        (  # solved to max |u| inf
            "[[forces]]\ntype = 'point'\nnear = [0, 0, 0]\nforce = [0, 1e300, 0]\n",
            "[[forces]] #1 force must be at most 1e+30 N in length",
        ),
        (  # in a body's own loads too
            "[[bodies]]\n[[bodies.forces]]\ntype = 'gravity'\ng = [1e300, 0, 0]\n",
            "[[forces]] #1 g must be at most 1e+30 m/s^2 in length",
        ),
        (  # solved to max |u| inf, "converged"; full: "force_scale must be finite and >= 0"
            "[[forces]]\ntype = 'directional'\ndirection = [0, -1, 0]\nmagnitude = 1e300\n",
            "[[forces]] #1 magnitude must be at most 1e+60 N/m^3",
        ),
        (  # likewise
            "[[forces]]\ntype = 'circular'\naxis = [1, 0, 0]\nmagnitude = -1e300\n",
            "[[forces]] #1 magnitude must be at most 1e+60 N/m^3",
        ),
        (  # likewise
            "[[forces]]\ntype = 'traction'\nwhere = 'x < 0.1'\ntraction = [0, -1e300, 0]\n",
            "[[forces]] #1 traction must be at most 1e+30 Pa in length",
        ),
        (  # likewise
            "[[forces]]\ntype = 'pressure'\nwhere = 'x < 0.1'\npressure = 1e300\n",
            "[[forces]] #1 pressure must be at most 1e+30 Pa (",
        ),
        (  # a body's own loads too
            "[[bodies]]\n[[bodies.forces]]\ntype = 'pressure'\nwhere = 'x < 0.1'\n"
            "pressure = -1e300\n",
            "[[forces]] #1 pressure must be at most 1e+30 Pa (",
        ),
    ],
)
def test_bad_scene_values_are_refused_when_read(tmp_path: Path, text: str, key: str) -> None:
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises(ParameterError) as info:
        Scene.from_toml(path)
    assert str(path) in str(info.value) and key in str(info.value)


def test_loads_at_their_bounds_are_taken() -> None:
    """The bounds refuse only what overflows: a field of `MAX_BODY_FORCE` (the most a
    gravity load may carry, `MAX_DENSITY` times `MAX_GRAVITY`) and a traction or pressure of
    `MAX_TRACTION` are read."""
    from nnwarp.fem.materials import MAX_BODY_FORCE, MAX_DENSITY, MAX_GRAVITY, MAX_TRACTION

    assert MAX_BODY_FORCE == MAX_DENSITY * MAX_GRAVITY
    forces = [
        {"type": "directional", "direction": [0, -1, 0], "magnitude": MAX_BODY_FORCE},
        {"type": "circular", "axis": [1, 0, 0], "magnitude": -MAX_BODY_FORCE},
        {"type": "traction", "where": "x < 0.1", "traction": [0, MAX_TRACTION, 0]},
        {"type": "pressure", "where": "x < 0.1", "pressure": -MAX_TRACTION},
    ]
    scene = Scene.from_dict({"forces": forces})
    assert [f.type for f in scene.forces] == [f["type"] for f in forces]


@pytest.mark.parametrize(
    ("text", "key"),
    [
        (  # the force acted twice on node 5
            "[[forces]]\ntype = 'point'\nnodes = [5, 5]\nforce = [0, 0, 1]\n",
            "[[forces]] #1 nodes lists node 5 more than once",
        ),
        (
            "[[constraints]]\nnodes = [3, 7, 3]\ncomponents = 'x'\n",
            "[[constraints]] #1 nodes lists node 3 more than once",
        ),
        # read as 2 workers
        ('[mesh]\ndomains = "generator"\nworkers = 2.0\n', "[mesh] workers must be 1 or 2"),
    ],
)
def test_repeated_nodes_and_a_float_worker_count_are_refused_when_read(
    tmp_path: Path, text: str, key: str
) -> None:
    """They were taken as given: a point force listing a node twice put twice the force
    on it, and workers = 2.0 was taken as 2."""
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises(ParameterError) as info:
        Scene.from_toml(path)
    assert str(path) in str(info.value) and key in str(info.value), info.value


@pytest.mark.parametrize(
    ("text", "key"),
    [
        (f'[mesh]\n{CELLS}anchors = "x > 29"\n', "[mesh] anchors: condition 'x > 29' selects no"),
        (f'[mesh]\n{CELLS}anchors = "x >> 2"\n', "[mesh] anchors: cannot parse"),
        (f'[mesh]\n{CELLS}anchors = "ends.txt"\n', "[mesh] anchors: no anchor file {dir}/ends.txt"),
        ('[mesh]\npath = "gone.vtu"\n', "[mesh] path: no mesh file {dir}/gone.vtu"),
        (f'[mesh]\n{CELLS}[method]\nnet = "gone.npz"\n', "[method] net: no network file {dir}/"),
        (
            f"[mesh]\n{CELLS}[[colliders]]\ntype = 'plane'\npoint = [0, 0, 0]"
            "\nnormal = [0, 1, 0]\n",
            "[[colliders]] #1",
        ),
        (
            f"[mesh]\n{CELLS}[[forces]]\ntype = 'pressure'\nwhere = 'x > 9'\npressure = 1\n",
            "[[forces]] #1",
        ),
        (
            f'[mesh]\ngenerator = "T"\n{CELLS}domains = "generator"\n'
            "[[constraints]]\nwhere = 'z < -0.49'\ncomponents = 'z'\n",
            "[mesh] domains cannot be used with [[constraints]]",
        ),
        (  # NNWarp on the quarter annulus, which has no default anchors
            '[mesh]\ngenerator = "quarter-annulus"\nresolution = [2, 3, 1]\n',
            "[mesh] anchors: NNWarp's features (method 'nnwarp') measure the distance to fully"
            " anchored nodes, and quarter-annulus has no anchors",
        ),
        (  # NNWarp's features take the first body force's direction ([method] name before)
            f"[mesh]\n{CELLS}[[forces]]\ntype = 'gravity'\ng = [0, 0, 0]\n"
            "[[forces]]\ntype = 'directional'\ndirection = [0, 0, -1]\n",
            "[[forces]] #1 g: NNWarp's features (method 'nnwarp') take the direction",
        ),
        (  # every node held ([method] name = 'nnwarp': ... every node is anchored before)
            f'[mesh]\n{CELLS}anchors = "x > 0"\n'
            "[[constraints]]\nwhere = 'x < 0.1'\ncomponents = 'xyz'\n",
            "[mesh] anchors and [[constraints]]: every node of beam is anchored or constrained",
        ),
        (  # one domain (the box beam's generator) for two processes: named no key before
            f'[mesh]\n{CELLS}domains = "generator"\nworkers = 2\n',
            "[mesh] workers = 2 (--workers) steps the domains split over two processes, and"
            " [mesh] domains = 'generator' gives one domain",
        ),
        (  # a method's own error (the Poisson reconstruction needs a fixed node)
            '[mesh]\ngenerator = "quarter-annulus"\nresolution = [2, 3, 1]\n'
            '[method]\nname = "rotation-strain"\n',
            "[method] name = 'rotation-strain': Poisson reconstruction needs a fixed node",
        ),
    ],
)
def test_errors_of_building_a_scene_name_the_file_and_the_key(
    tmp_path: Path, text: str, key: str
) -> None:
    """They named neither before (a missing file by its name unresolved, or not at all)."""
    folder = tmp_path / "scenes"
    folder.mkdir()
    path = folder / "s.toml"
    path.write_text(text)
    with pytest.raises(NNWarpError) as info:
        build_simulator(Scene.from_toml(path)).setup.forces()
    message = str(info.value)
    assert message.startswith(f"{path}: ") and key.format(dir=folder) in message, message


def test_an_anchor_file_holding_every_node_names_the_key(tmp_path: Path) -> None:
    """It was "[method] name = 'nnwarp': beam: every node is anchored" (the simulator's)."""
    from nnwarp.mesh.generate import box_beam

    n = box_beam(resolution=(6, 1, 1)).n_nodes
    (tmp_path / "all.txt").write_text(f"{3 * n}\n" + "\n".join(map(str, range(3 * n))) + "\n")
    path = tmp_path / "s.toml"
    path.write_text(f'[mesh]\n{CELLS}anchors = "all.txt"\n')
    with pytest.raises(ParameterError) as info:
        build_simulator(Scene.from_toml(path))
    assert str(info.value) == (
        f"{path}: [mesh] anchors: anchor file {tmp_path / 'all.txt'} lists every DOF of all"
        f" {n} nodes; nothing would be free"
    )


@pytest.mark.parametrize(
    ("method", "text"),
    [(None, ""), ("auto", ""), ("nnwarp", "[method]\nname = 'linear'\n")],
)
def test_solve_names_a_zero_gravity_for_nnwarp(tmp_path: Path, capsys, method, text) -> None:
    """It was "gravity g must be a finite non-zero 3-vector, got [0.0, 0.0, 0.0]" (from
    NNWarp's features), naming neither the scene file nor the key."""
    path = tmp_path / "s.toml"
    path.write_text(f"[mesh]\n{CELLS}{text}[[forces]]\ntype = 'gravity'\ng = [0, 0, 0]\n")
    key = f"{path}: [[forces]] #1 g: NNWarp's features (method 'nnwarp') take the direction"
    with pytest.raises(ParameterError) as info:
        solve_scene(Scene.from_toml(path), method, tmp_path / "out")
    assert str(info.value).startswith(key), info.value
    args = [] if method is None else ["--method", method]
    assert main(["solve", str(path), *args, "--out", str(tmp_path / "out"), "--quiet"]) == 2
    assert f"nnwarp: error: {key}" in capsys.readouterr().err


def test_zero_gravity_is_no_error_for_a_method_without_features(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text(
        f"[mesh]\n{CELLS}[method]\nname = 'linear'\n[[forces]]\ntype = 'gravity'\ng = [0, 0, 0]\n"
    )
    built = build_simulator(Scene.from_toml(path))
    assert not built.forces.any()


def test_example_scenes_write_into_the_repository_out_folder() -> None:
    """lame_cylinder and twisted_beam wrote into examples/scenes/out."""
    out = SCENES.parents[1] / "out"
    for path in sorted(SCENES.glob("*.toml")):
        scene = Scene.from_toml(path)
        assert Path(scene.resolve(scene.output.folder)).resolve().is_relative_to(out), path


def test_the_scene_docs_list_every_method_and_generator() -> None:
    from nnwarp.mesh.generate import BEAM_KINDS
    from nnwarp.sim.registry import METHODS

    text = (SCENES.parents[1] / "docs" / "scenes.md").read_text()
    generators = text[text.index('generator = "beam"') : text.index("# path =")]
    methods = text[text.index('name = "nnwarp"') : text.index("net = ")]
    assert [k for k in BEAM_KINDS if not re.search(rf"\b{k}\b", generators)] == []
    assert [m for m in METHODS if not re.search(rf"(?<![-\w]){m}(?![-\w])", methods)] == []


def test_solve_estimates_an_nnwarp_pose_warns_where_it_is_far_and_refines_it(
    tmp_path: Path, capsys
) -> None:
    """A soft beam sagging by most of its length: NNWarp's static pose is far off full
    FEM's, its error estimate says so with a warning, and ``--refine`` (it was ignored:
    the pose came out unrefined) brings it to full FEM's; ``[method] max_residual`` warns
    (it was ignored too)."""
    path = tmp_path / "soft.toml"
    path.write_text(
        '[mesh]\ngenerator = "beam"\nresolution = [12, 2, 2]\n'
        "[material]\nyoung = 1500\n[method]\nmax_residual = 1e-3\n"
    )
    scene = Scene.from_toml(path)
    full = solve_scene(scene, "full", tmp_path / "full").u
    with pytest.warns(UserWarning) as said:
        plain = solve_scene(scene, "nnwarp", tmp_path / "plain")
    said = [str(w.message) for w in said]
    assert any("may be well off the material's equilibrium" in s for s in said), said
    assert any("exceeds [method] max_residual = 0.001" in s for s in said), said
    error = np.linalg.norm(plain.u - full) / np.linalg.norm(full)
    assert error > 0.08 and plain.estimate > 0.1  # measured: 9.1 % and 0.185
    assert plain.summary()["error_estimate"] == plain.estimate
    out = tmp_path / "refined.json"
    args = ["solve", str(path), "--refine", "10", "--out", str(tmp_path / "r"), "--quiet"]
    assert main([*args, "--json", str(out)]) == 0
    assert "error estimate: " in capsys.readouterr().out
    u = meshio.read(tmp_path / "r" / "static.vtu").point_data["displacement"]
    refined = np.linalg.norm(u - full) / np.linalg.norm(full)
    assert refined < 0.02 < error
    # the refined pose's estimate is near its error (measured 0.0062 at 0.52 %; with the
    # unrefined rule it was 0.0008)
    assert 0.5 * refined < json.loads(out.read_text())["error_estimate"] < 0.02


def test_solve_warns_of_a_refined_pose_still_far_and_asks_for_more_iterations(
    tmp_path: Path,
) -> None:
    """Two iterations on the soft beam leave it 6.0 % off: the refined pose's estimate
    says so (measured 0.365; by the unrefined rule 0.046, no warning) and the warning
    asks for more iterations, not for a refinement it had."""
    path = tmp_path / "soft.toml"
    path.write_text(
        '[mesh]\ngenerator = "beam"\nresolution = [12, 2, 2]\n[material]\nyoung = 1500\n'
    )
    scene = Scene.from_toml(path)
    full = solve_scene(scene, "full", tmp_path / "full").u
    with pytest.warns(UserWarning, match=re.escape("refined by 2 iterations, it needs more")):
        refined = solve_scene(scene.with_overrides(refine=2), "nnwarp", tmp_path / "r")
    error = np.linalg.norm(refined.u - full) / np.linalg.norm(full)
    assert error > 0.04 and refined.estimate > error
    # every start was refined (none reached the retry's 0.01) and the method says so
    assert refined.method.startswith("nnwarp, refined from nnwarp (also refined, estimated: ")


@pytest.mark.parametrize(
    ("scene_text", "method", "text"),
    [
        ("", "linear", "refines an NNWarp pose; the method is 'linear'"),
        ("", "full", "the method is 'full'"),
    ],
)
def test_solve_refuses_a_refinement_it_would_ignore(
    tmp_path: Path, scene_text: str, method: str | None, text: str
) -> None:
    """--refine with another method: it was ignored."""
    path = tmp_path / "s.toml"
    path.write_text(scene_text)
    scene = Scene.from_toml(path).with_overrides(refine=3)
    with pytest.raises(ParameterError, match=re.escape(text)) as info:
        solve_scene(scene, method, tmp_path / "out")
    assert str(path) in str(info.value) and not (tmp_path / "out").exists()


def test_solve_refines_and_estimates_a_substructured_pose(tmp_path: Path) -> None:
    """``[mesh] domains`` with ``--refine``: the substructured pose is refined by
    full-space NNWarp's refinement (it was ignored, then refused), and every
    substructured pose gets the error estimate (it had none)."""
    text = '[mesh]\ngenerator = "T"\nresolution = [8, 2, 2]\n[material]\nyoung = 3e3\n'
    (tmp_path / "whole.toml").write_text(text)
    (tmp_path / "t.toml").write_text(
        text.replace("[material]", 'domains = "generator"\n[material]')
    )
    scene = Scene.from_toml(tmp_path / "t.toml")
    full = solve_scene(Scene.from_toml(tmp_path / "whole.toml"), "full", tmp_path / "f").u
    plain = solve_scene(scene, "nnwarp", tmp_path / "p")
    refined = solve_scene(scene.with_overrides(refine=10), "nnwarp", tmp_path / "r")
    assert plain.method == "nnwarp (substructured)" and plain.estimate > 0
    assert refined.method.startswith("nnwarp (substructured), refined from ")

    def error(u: np.ndarray) -> float:
        return float(np.linalg.norm(u - full) / np.linalg.norm(full))

    assert error(refined.u) < 0.2 * error(plain.u)
    assert refined.estimate < plain.estimate


@pytest.mark.parametrize("method", ["nnwarp", "auto"])
def test_solve_refines_with_a_method_option_over_the_files_other_method(
    tmp_path: Path, capsys, method: str
) -> None:
    """``solve SCENE --method nnwarp|auto --refine K`` on a scene whose ``[method] name``
    is linear was refused ("[method] refine refines NNWarp's steps; the method is
    'linear'"): the refinement was set on the file's method, not the option's."""
    path = tmp_path / "lin.toml"
    path.write_text(
        '[mesh]\ngenerator = "beam"\nresolution = [8, 2, 2]\n[material]\nyoung = 2e3\n'
        '[method]\nname = "linear"\n'
    )
    out = tmp_path / "r.json"
    args = ["solve", str(path), "--method", method, "--refine", "3", "--quiet"]
    assert main([*args, "--out", str(tmp_path / "r"), "--json", str(out)]) == 0, capsys.readouterr()
    assert "refined" in json.loads(out.read_text())["method"]
    wrong = ["solve", str(path), "--method", "full", "--refine", "3", "--out", str(tmp_path / "f")]
    assert main(wrong) == 2
    said = capsys.readouterr().err
    assert "--refine, --method:" in said and "the method is 'full'" in said

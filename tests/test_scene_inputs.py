"""Scene keys that were accepted and then ignored, or refused with an error that named
neither the file nor the key (found by a defect hunt of scenes and substructuring)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nnwarp.errors import ParameterError
from nnwarp.scene import Scene


def _scene(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "s.toml"
    path.write_text(text)
    return path


END = '[[constraints]]\nwhere = "x < -2.999"\ncomponents = "x"\n'


@pytest.mark.parametrize(
    "motion, words",
    [
        # a y displacement beside a rotation was dropped without a word (the end never moved)
        (
            "displacement = [0.0, 0.5, 0.0]\n"
            "rotation = { axis = [1, 0, 0], degrees = 90, center = [-3, 0, 0] }\n",
            "displacement moves y, which components = 'x' does not hold",
        ),
        (  # a rotation about x moves no x: held x alone, the motion moved nothing
            "rotation = { axis = [1, 0, 0], degrees = 90, center = [-3, 0, 0] }\n",
            "leaves the held components 'x' where they are",
        ),
    ],
)
def test_a_motion_that_moves_none_of_its_held_components_is_refused(tmp_path, motion, words):
    path = _scene(tmp_path, "[mesh]\nresolution = [6, 1, 1]\n" + END + motion)
    with pytest.raises(ParameterError, match=words) as err:
        Scene.from_toml(path)
    assert str(err.value).startswith(f"{path}: [[constraints]] #1")


def test_a_rotation_that_moves_a_held_component_is_taken(tmp_path):
    text = '[mesh]\nresolution = [6, 1, 1]\n[[constraints]]\nwhere = "x < -2.999"\n'
    text += 'components = "yz"\nrotation = { axis = [1, 0, 0], degrees = 90 }\n'
    scene = Scene.from_toml(_scene(tmp_path, text))
    assert Scene.from_dict(scene.to_dict(), scene.source) == scene


@pytest.mark.parametrize("key", ["young", "density"])
def test_an_integer_past_64_bits_is_named_not_a_numpy_traceback(tmp_path, key):
    path = _scene(tmp_path, f"[material]\n{key} = 1{'0' * 400}\n")
    with pytest.raises(ParameterError, match=rf"\[material\] {key} must be a finite number"):
        Scene.from_toml(path)
    big = Scene.from_toml(_scene(tmp_path, "[material]\nyoung = 100000000000000000000\n"))
    assert big.material.young == 1e20


@pytest.mark.parametrize(
    "text, words",
    [
        ("[integrator]\ndt = 1e-13\n", r"\[integrator\] dt must be a number in \[1e-12, 1e12\]"),
        (
            '[mesh]\ngenerator = "T"\nresolution = [2, 1, 1]\n',
            r"\[mesh\] generator 'T', resolution \[2, 1, 1\]: a T shape's bar is one stem"
            r" width \(1\) thick along x, less than one grid cell \(3\): use resolution\[0\] >= 4",
        ),
        (
            '[[forces]]\ntype = "point"\nnodes = [3]\nk = 5\nforce = [0, 0, 1]\n',
            "k counts the nodes nearest near",
        ),
    ],
)
def test_bad_values_name_the_file_and_the_key(tmp_path, text, words):
    from nnwarp.scene import build_simulator

    path = _scene(tmp_path, text)
    with pytest.raises(ParameterError, match=words) as err:
        build_simulator(Scene.from_toml(path))
    assert str(err.value).startswith(str(path))


def test_generator_domains_on_the_quarter_annulus_are_refused_by_key(tmp_path):
    from nnwarp.scene import scene_domains, scene_setup

    text = '[mesh]\ngenerator = "quarter-annulus"\nresolution = [2, 3, 1]\n'
    text += 'anchors = "y < 1e-9"\ndomains = "generator"\n[method]\nname = "nnwarp"\n'
    path = _scene(tmp_path, text)
    scene = Scene.from_toml(path)
    setup = scene_setup(scene)
    with pytest.raises(ParameterError, match=r"\[mesh\] domains = 'generator' needs a beam"):
        scene_domains(scene, setup.mesh, setup.anchors)


def test_solve_auto_takes_the_scenes_worker_count(tmp_path, monkeypatch):
    from nnwarp.evaluate import choice
    from nnwarp.solve import solve_scene

    seen = []
    real = choice.choose_static
    monkeypatch.setattr(choice, "choose_static", lambda *a, **k: seen.append(k) or real(*a, **k))
    text = '[mesh]\ngenerator = "T"\nresolution = [6, 1, 1]\ndomains = "generator"\nworkers = 2\n'
    text += '[method]\nname = "nnwarp"\n[material]\nyoung = 3e4\n'
    scene = Scene.from_toml(_scene(tmp_path, text))
    result = solve_scene(scene, "auto", tmp_path / "out")
    assert seen[0]["workers"] == 2 and np.isfinite(result.u).all()


def test_on_residual_warn_needs_no_threshold_on_the_command_line_either(tmp_path):
    from nnwarp.cli import main

    args = ["simulate", "--mesh", "beam", "--frames", "1"]
    assert main([*args, "--on-residual", "warn", "--out", str(tmp_path / "a"), "--quiet"]) == 0
    assert main([*args, "--on-residual", "stop", "--out", str(tmp_path / "b"), "--quiet"]) == 2


BEAM = "[mesh]\nresolution = [6, 2, 2]\n"
PULL_Y = '[[constraints]]\nwhere = "x < -2.999"\ncomponents = "y"\ndisplacement = [0, 0.2, 0]\n'
TURN = (
    '[[constraints]]\nwhere = "x < -2.999"\ncomponents = "yz"\n'
    "rotation = { axis = [1, 0, 0], degrees = 90, center = [-3, 0, 0] }\n"
)


@pytest.mark.parametrize(
    "text, words",
    [
        (  # the anchored +x end moved by 0.3: it moved, though [mesh] anchors says 0
            BEAM + 'anchors = "x > 2.999"\n[[constraints]]\nwhere = "x > 2.999"\n'
            "displacement = [0.3, 0.0, 0.0]\n",
            "[[constraints]] #1 moves 9 DOF(s) that [mesh] anchors holds at zero (first: the x",
        ),
        (  # the -x end's y held by #2 and moved by #1: it moved 0.2
            BEAM + PULL_Y + '[[constraints]]\nwhere = "x < -2.999"\ncomponents = "y"\n',
            "[[constraints]] #1 moves 9 DOF(s) that [[constraints]] #2 holds at zero (first: the y",
        ),
        (  # the +x end, anchored by default on a generated beam
            BEAM + '[[constraints]]\nwhere = "x > 2.999"\ndisplacement = [0.3, 0.0, 0.0]\n',
            "that [mesh] anchors (not given: the generated beam's +x end) holds at zero",
        ),
        (  # a quarter turn about x moves the y of nodes that #1 holds in y
            BEAM + '[[constraints]]\nwhere = "y < -0.499"\ncomponents = "y"\n' + TURN,
            "[[constraints]] #2 moves 3 DOF(s) that [[constraints]] #1 holds at zero",
        ),
    ],
    ids=["anchored", "held-by-another", "default-anchors", "turned"],
)
def test_a_dof_both_held_and_moved_is_refused_naming_both_tables(tmp_path, text, words):
    """Anchored or held DOFs that a [[constraints]] entry also moved were taken, and
    the motion won: the anchored end's ux = 0.3, the held y = 0.2."""
    from nnwarp.scene import scene_setup

    path = _scene(tmp_path, text)
    with pytest.raises(ParameterError) as err:
        scene_setup(Scene.from_toml(path))
    assert str(err.value).startswith(f"{path}: [[constraints]] #")
    assert words in str(err.value)


@pytest.mark.parametrize(
    "text, moving",
    [
        (  # u_z = 0 everywhere (plane strain), and a pull in x that holds the end's z at 0
            '[[constraints]]\nwhere = "z > -1"\ncomponents = "z"\n[[constraints]]\n'
            'where = "x < -2.999"\ndisplacement = [-0.3, 0.0, 0.0]\n',
            27,
        ),
        # an end held in x and turned about x in y and z: the turn moves no x
        ('[[constraints]]\nwhere = "x < -2.999"\ncomponents = "x"\n' + TURN, 18),
    ],
    ids=["plane-strain-pull", "turn-about-held-x"],
)
def test_a_dof_held_at_zero_that_a_motion_keeps_at_zero_is_taken(tmp_path, text, moving):
    from nnwarp.scene import scene_setup

    path = _scene(tmp_path, BEAM + 'anchors = "x > 2.999"\n' + text)
    assert len(scene_setup(Scene.from_toml(path)).body.moving) == moving


COUPLE = (
    '[mesh]\nresolution = [6, 2, 2]\n[[forces]]\ntype = "point"\nnear = [-3, 0.5, 0.5]\n'
    'force = [0, 0, 1]\n[[forces]]\ntype = "point"\nnear = [-3, -0.5, -0.5]\n'
    "force = [0, 0, -1]\n"
)


@pytest.mark.parametrize(
    "text",
    [
        COUPLE,  # (the features took gravity's direction, -y)
        # a pressure on the whole surface: its sum, 5e-18 of its size, was the direction
        '[mesh]\nresolution = [6, 2, 2]\n[[forces]]\ntype = "pressure"\nwhere = "x > -9"\n'
        "pressure = 5.0\n",
    ],
    ids=["couple", "closed-pressure"],
)
def test_nnwarp_under_forces_that_cancel_is_refused_like_a_zero_gravity(tmp_path, text):
    """NNWarp's features take the first body force's direction, else the summed forces';
    a couple summed to [0, 0, 0] and the features took gravity's, which the scene does
    not have, with no word."""
    from nnwarp.scene import check_anchored, scene_setup

    path = _scene(tmp_path, text)
    scene = Scene.from_toml(path)
    setup = scene_setup(scene)
    assert setup.summed_forces() is None
    with pytest.raises(ParameterError) as err:
        check_anchored(scene, setup)
    assert str(err.value).startswith(f"{path}: [[forces]]: NNWarp's features (method 'nnwarp')")
    assert "its loads' forces sum to zero; add a directional entry" in str(err.value)
    check_anchored(scene, setup, method="linear")  # the other methods need no direction
    zero = '[[forces]]\ntype = "directional"\ndirection = [0, -1, 0]\nmagnitude = 0.0\n'
    given = scene_setup(Scene.from_toml(_scene(tmp_path, text + zero)))
    assert given.feature_field().direction == (0.0, -1.0, 0.0)


def test_a_material_without_a_shipped_net_names_the_file_and_the_key(tmp_path):
    """``[material] model = "linear"`` under NNWarp's shipped net was refused as
    "linear: no shipped net for this material", naming neither the file nor a key."""
    from nnwarp.errors import NetFileError
    from nnwarp.scene import scene_net

    path = _scene(tmp_path, '[material]\nmodel = "linear"\n')
    with pytest.raises(NetFileError) as err:
        scene_net(Scene.from_toml(path))
    assert str(err.value).startswith(
        f"{path}: [material] model: 'linear' has no shipped net for [method] name = 'nnwarp'"
    )
    assert "give [method] net = FILE" in str(err.value)


@pytest.mark.parametrize(
    "option, value, words",
    [
        ("young", -5.0, "--young: [material] young must be positive, got -5.0"),
        ("frames", 0, "--frames: [output] frames must be a positive integer, got 0"),
        ("dt", 0.0, "--dt: [integrator] dt must be positive, got 0.0"),
        ("poisson", 0.6, "--poisson: [material] nu (Poisson's ratio) must lie in (-1, 0.5)"),
    ],
)
def test_a_bad_command_line_value_is_named_as_the_option(tmp_path, option, value, words):
    """``--young -5`` was refused as ``s.toml: [material] young must be positive``: a
    value the file does not have."""
    scene = Scene.from_toml(_scene(tmp_path, "[material]\nyoung = 5e3\n"))
    with pytest.raises(ParameterError) as err:
        scene.with_overrides(**{option: value})
    assert str(err.value).startswith(words)
    assert "s.toml" not in str(err.value)


def test_a_method_option_drops_the_files_nnwarp_only_keys_with_a_warning(tmp_path):
    """``--method full`` on a scene with ``[method] refine = 2`` was refused
    ("[method] refine refines NNWarp's steps; the method is 'full'"): the option could
    not be used without editing the file."""
    text = '[method]\nname = "nnwarp"\nrefine = 2\ndynamics_fix = "warp-energy"\n'
    path = _scene(tmp_path, text)
    scene = Scene.from_toml(path)
    with pytest.warns(UserWarning) as caught:
        full = scene.with_overrides(method="full")
    assert len(caught) == 1
    assert str(caught[0].message) == (
        f"{path}: --method full: dropped the file's NNWarp-only [method] refine = 2,"
        " dynamics_fix = 'warp-energy'"
    )
    assert (full.method.name, full.method.refine, full.method.dynamics_fix) == ("full", 0, "auto")
    # an NNWarp-only value given with it is the command line's own conflict
    with pytest.raises(ParameterError) as err:
        scene.with_overrides(method="full", refine=3)
    assert str(err.value).startswith("--method, --refine: ")
    # a file key the method cannot take and --method does not drop names both
    stop = Scene.from_toml(_scene(tmp_path, text + 'max_residual = 0.1\non_residual = "refine"\n'))
    with pytest.raises(ParameterError) as err:
        stop.with_overrides(method="full")
    assert str(err.value).startswith(f"--method: {path}: [method] on_residual = 'refine' needs")

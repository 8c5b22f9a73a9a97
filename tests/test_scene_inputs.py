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

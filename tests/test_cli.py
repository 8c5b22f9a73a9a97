"""The commands of the user's path (simulate, render, view) at a small size, and the
defaults in every command's --help."""

from __future__ import annotations

import argparse
import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import meshio
import numpy as np
import pytest

from nnwarp.cli import build_parser, main

SCENE = """
[mesh]
generator = "beam"
resolution = [6, 1, 1]
anchors = "x > 2.9"

[method]
name = "nnwarp"

[integrator]
dt = 0.02

[[forces]]
type = "gravity"

[[forces]]
type = "point"
near = [-3.0, 0.5, 0.5]
force = [0.0, 0.0, -0.01]

[output]
folder = "run"
frames = 3
"""


def nnwarp(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "nnwarp.cli", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_simulate_scene_then_render(tmp_path, monkeypatch, capsys):
    (tmp_path / "scene.toml").write_text(SCENE)
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "scene.toml", "--quiet"]) == 0, capsys.readouterr().err
    pvd = tmp_path / "run" / "frame.pvd"  # relative to the scene file
    frames = sorted((tmp_path / "run").glob("frame_*.vtu"))
    assert pvd.is_file() and len(frames) == 3
    last = meshio.read(frames[-1])
    u = last.points - meshio.read(frames[0]).points
    assert np.isfinite(last.point_data["residual"]).all() and np.abs(u).max() > 0
    if importlib.util.find_spec("pyvista") is None:
        pytest.skip("pyvista not installed: render not tested")
    assert main(["render", str(pvd), "--out", "last.png"]) == 0, capsys.readouterr().err
    assert (tmp_path / "last.png").stat().st_size > 1000


def test_simulate_options_override_and_gif(tmp_path, monkeypatch, capsys):
    if importlib.util.find_spec("pyvista") is None or importlib.util.find_spec("imageio") is None:
        pytest.skip("pyvista/imageio not installed")
    monkeypatch.chdir(tmp_path)
    args = ["simulate", "--mesh", "beam", "--method", "linear", "--frames", "2", "--gif"]
    assert main([*args, "--out", "lin", "--quiet"]) == 0, capsys.readouterr().err
    assert (tmp_path / "lin" / "frame.gif").is_file()
    assert len(list((tmp_path / "lin").glob("frame_*.vtu"))) == 2
    assert "wrote" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[material]\nyoung = -1\n", r"\[material\] young must be positive"),
        ("[materiel]\n", "unknown key 'materiel'"),
        ("[output]\nframez = 3\n", r"\[output\] unknown key 'framez'"),
        ('[[forces]]\ntype = "wind"\n', r"\[\[forces\]\] #1 type must be one of"),
        (  # it said "type must be one of ..., got None"
            '[[forces]]\nkind = "gravity"\n',
            r"\[\[forces\]\] #1 needs type = one of gravity, .*; it has 'kind'",
        ),
        ('[method]\nname = "magic"\n', r"\[method\] name must be one of"),
        ("[mesh\n", "not a valid TOML scene"),
    ],
)
def test_bad_scene_names_file_and_key(tmp_path, capsys, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert main(["simulate", str(path), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "bad.toml" in err and re.search(message, err), err


def test_render_rejects_other_formats(tmp_path, capsys):
    (tmp_path / "scene.toml").write_text(SCENE.replace("frames = 3", "frames = 1"))
    assert main(["simulate", str(tmp_path / "scene.toml"), "--quiet"]) == 0
    assert main(["render", str(tmp_path / "run" / "frame.pvd"), "--out", "x.bmp"]) == 2
    assert ".png, .gif or .mp4" in capsys.readouterr().err


def test_view_screenshot(tmp_path):
    if importlib.util.find_spec("polyscope") is None:
        pytest.skip("polyscope not installed")
    r = nnwarp("view", "beam", "--screenshot", "view.png", "--frames", "3", cwd=tmp_path)
    if r.returncode != 0 and "EGL" in r.stderr:
        pytest.skip(f"no EGL here: {r.stderr.strip()[-200:]}")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "view.png").stat().st_size > 1000


def _commands(
    parser: argparse.ArgumentParser, prefix: tuple[str, ...] = ()
) -> list[tuple[tuple[str, ...], argparse.ArgumentParser]]:
    out = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                out.append(((*prefix, name), sub))
                out += _commands(sub, (*prefix, name))
    return out


def test_every_help_lists_the_defaults():
    commands = _commands(build_parser())
    names = {" ".join(c) for c, _ in commands}
    assert {"simulate", "render", "view", "demo", "train"} <= names
    for cmd, sub in commands:
        fmt = sub._get_formatter()
        assert isinstance(fmt, argparse.ArgumentDefaultsHelpFormatter), cmd
        options = [a for a in sub._actions if a.option_strings and a.dest != "help"]
        assert "(default: " in sub.format_help() or not options, cmd
        for action in sub._actions:
            if not action.option_strings or action.dest == "help":
                continue
            if isinstance(action, argparse._StoreTrueAction | argparse._StoreFalseAction):
                continue  # an on/off flag
            # argparse shows no help, so no default, for an option without help text
            assert action.help, (cmd, action.dest)
            shown = fmt._expand_help(action)  # as --help prints it
            assert "default" in shown, (cmd, action.dest)
            # no "(default 24,4,4) (default: None)": the text's own default, then argparse's
            assert shown.count("default") == 1, (cmd, action.dest, shown)


def test_help_in_a_subprocess(tmp_path):
    r = nnwarp("simulate", "--help", cwd=tmp_path)
    assert r.returncode == 0
    text = " ".join(r.stdout.split())
    assert "--young YOUNG Young's modulus, Pa (default: 5000.0)" in text
    assert "(default: out/scene)" in text


TETRAHEDRALIZE = ["mesh", "tetrahedralize", "s.obj", "o.vtu"]
SMALL_COMPARE = ["compare", "beam", "--resolution", "6,1,1", "--methods", "linear", "--frames", "1"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["compare", "beam", "--magnitude", "3", "--static"], "--magnitude scales the --direction"),
        (["compare", "beam", "--direction", "1,0,0", "--magnitude", "nan"], "--magnitude must be"),
        (["compare", "beam", "--gravity", "0,0,0", "--static"], "no load"),
        (["compare", "beam", "--resolution", "2.5,1,1", "--static"], "whole numbers"),
        (
            ["compare", "nnwarp-authors/dummybar.1", "--resolution", "6,1,1", "--static"],
            "--resolution is for a generated beam",
        ),
        (["simulate", "--on-residual", "stop", "--frames", "2"], "give --max-residual"),
        (
            ["compare", "beam", "--direction", "0,0,-1", "--gravity", "0,-9.81,0", "--static"],
            "--direction is a body force instead of gravity: give --direction or --gravity",
        ),
        (["compare", "beam", "--static", "--frames", "50"], "--frames is the length of a run"),
        (["compare", "beam", "--timing-frames", "5"], "--timing-frames is --static's"),
        (  # solved to inf, then "force_scale must be finite and >= 0, got inf"
            [*SMALL_COMPARE, "--gravity", "0,-1e300,0"],
            "--gravity must be at most 1e+30 m/s^2 in length",
        ),
        ([*SMALL_COMPARE, "--density", "1e300"], "--density must be at most 1e+30 kg/m^3"),
        (  # density g overflowed to inf
            [*SMALL_COMPARE, "--density", "1e200", "--gravity", "0,-1e200,0"],
            "--gravity must be at most 1e+30 m/s^2 in length",
        ),
        (  # "force_scale must be finite and >= 0, got inf"
            [*SMALL_COMPARE, "--direction", "0,-1,0", "--magnitude", "1e300"],
            "--magnitude must be at most 1e+60 N/m^3",
        ),
        (  # checked as the scene's key (it was already refused)
            ["simulate", "--density", "1e300", "--frames", "1"],
            "[material] density must be at most 1e+30 kg/m^3",
        ),
        (
            ["data", "generate", "--out", "ds", "--dask-scheduler", "tcp://h:1", "--workers", "2"],
            "--workers counts local processes: with --dask-scheduler",
        ),
        (
            [*TETRAHEDRALIZE, "--mesher", "ftetwild", "--max-volume", "1"],
            "--max-volume is TetGen's: not with --mesher ftetwild",
        ),
        (
            [*TETRAHEDRALIZE, "--mesher", "ftetwild", "--min-ratio", "1.1"],
            "--min-ratio is TetGen's: not with --mesher ftetwild",
        ),
        (["bench", "--models", "beam,beam"], "--models names 'beam' twice"),  # timed twice
    ],
)
def test_options_that_would_be_ignored_or_cut_are_refused(args, message, capsys):
    assert main(args) == 2
    assert message in capsys.readouterr().err


def test_a_negative_first_component_needs_no_equals_sign(tmp_path, capsys):
    """``--gravity -9.81,0,0`` (argparse alone took the value for an option); and JSON
    has no Infinity: a non-finite figure is written as null."""
    from nnwarp.cli import _negative_lists
    from nnwarp.files import json_safe

    assert _negative_lists(["compare", "--gravity", "-9.81,0,0", "-x"]) == [
        "compare",
        "--gravity=-9.81,0,0",
        "-x",
    ]
    assert _negative_lists(["--rayleigh", "-.5,1", "--young", "-3"]) == [
        "--rayleigh=-.5,1",
        "--young",
        "-3",
    ]
    args = ["compare", "beam", "--resolution", "6,1,1", "--gravity", "-9.81,0,0"]
    assert main([*args, "--static", "--methods", "linear", "--json", str(tmp_path / "c.json")]) == 0
    assert json_safe({"a": [float("inf"), 1.0, (float("nan"),)], "b": "x"}) == {
        "a": [None, 1.0, [None]],
        "b": "x",
    }


def test_shipped_mesh_names_work_in_every_command(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # no such file here: the shipped mesh of that name
    assert main(["mesh", "info", "nnwarp-authors/dummybar.1"]) == 0
    assert '"nodes": 967' in capsys.readouterr().out
    args = ["simulate", "--mesh", "nnwarp-authors/dummybar.1", "--frames", "1", "--quiet"]
    assert main([*args, "--out", "run"]) == 0, capsys.readouterr().err
    assert (tmp_path / "run" / "frame.pvd").is_file()


def test_command_line_paths_are_taken_from_the_working_directory(tmp_path, monkeypatch, capsys):
    """``--anchors nofile.txt`` said it was looked for in the scene's folder, ``--mesh
    nope.1`` named no shipped mesh "/abs/nope.1", and ``--domains d.txt`` was taken from
    the scene's folder; a scene file's own paths stay relative to it."""
    from nnwarp.scene import Scene

    (tmp_path / "scenes").mkdir()
    (tmp_path / "scenes" / "s.toml").write_text(SCENE)
    monkeypatch.chdir(tmp_path)
    args = ["simulate", "scenes/s.toml", "--frames", "1", "--out", "run", "--quiet"]
    assert main([*args, "--anchors", "nofile.txt"]) == 2
    err = capsys.readouterr().err
    assert f"--anchors: no anchor file {tmp_path / 'nofile.txt'} (a relative path is taken" in err
    assert "from the working directory), nor a shipped mesh's file, and not a condition" in err, err
    assert main([*args, "--mesh", "nope.1"]) == 2
    err = capsys.readouterr().err
    assert (
        f"--mesh: no mesh file {tmp_path / 'nope.1'} (a relative path is looked for in the" in err
    )
    assert "working directory), nor a shipped mesh named 'nope.1'" in err, err
    scene = Scene.from_toml("scenes/s.toml").with_overrides(domains="d.txt")
    assert scene.mesh.domains == str(tmp_path / "d.txt")
    assert scene.resolve(scene.output.folder) == str(Path("scenes") / "run")  # the file's


def test_an_override_names_a_shipped_net_or_a_file(tmp_path, monkeypatch):
    """``Scene.with_overrides(net=...)`` takes a shipped net's name as the scene file
    does (it was made a path in the working directory and refused: "no network file
    .../neo-hookean-family ... and no shipped net of that name"), and a file from the
    working directory."""
    from nnwarp.nn.nets import load_shipped_net
    from nnwarp.scene import Scene, scene_net

    monkeypatch.chdir(tmp_path)
    (tmp_path / "s.toml").write_text('[mesh]\ngenerator = "beam"\nresolution = [6, 1, 1]\n')
    scene = Scene.from_toml(tmp_path / "s.toml")
    family = scene_net(scene.with_overrides(net="neo-hookean-family"))
    want = load_shipped_net("neo-hookean-family")
    assert all(np.array_equal(a, b) for a, b in zip(family.weights, want.weights, strict=True))
    assert scene.with_overrides(net="mine.npz").method.net == str(tmp_path / "mine.npz")


def test_a_net_for_a_method_without_one_is_refused():
    from nnwarp.errors import ParameterError
    from nnwarp.scene import Scene

    with pytest.raises(ParameterError, match=r"\[method\] net is NNWarp's network"):
        Scene.from_dict({"method": {"name": "linear", "net": "foo.npz"}})
    assert Scene.from_dict({"method": {"name": "nnwarp", "net": "foo.npz"}}).method.net


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["view", "beam", "--frames", "-2"], "expected an integer >= 1"),
        (["view", "beam", "--pull", "nan"], "--pull: expected a finite number"),
        (["bench", "--models", ""], "--models names no model"),
    ],
)
def test_small_options_are_checked(args, message, capsys):
    if args[0] == "view":  # argparse's own error: exit status 2
        with pytest.raises(SystemExit, match="2"):
            main(args)
    else:
        assert main(args) == 2
    assert message in capsys.readouterr().err


def test_an_interrupted_simulate_still_writes_its_json(tmp_path, monkeypatch, capsys):
    import json

    import nnwarp.scene as scene_module

    real = scene_module.run_simulation

    def two_then_ctrl_c(sim, forces, frames, **kwargs):  # noqa: ANN001, ANN003
        real(sim, forces, 2, **kwargs)
        raise KeyboardInterrupt

    monkeypatch.setattr(scene_module, "run_simulation", two_then_ctrl_c)
    out = tmp_path / "run.json"
    args = ["simulate", "--frames", "5", "--out", str(tmp_path / "run"), "--quiet"]
    assert main([*args, "--json", str(out)]) == 130
    figures = json.loads(out.read_text())
    assert figures["frames"] == 2 and figures["stopped"] == "interrupted after 2 frame(s)"
    assert "interrupted; finished work is kept" in capsys.readouterr().err


def test_an_interrupted_simulate_still_makes_its_gif_and_exports(tmp_path, monkeypatch, capsys):
    """SIGTERM after 2 of 5 frames: the GIF and the --export files of those frames, each
    said to be partial, besides the VTU frames (both were skipped)."""
    if importlib.util.find_spec("pyvista") is None or importlib.util.find_spec("imageio") is None:
        pytest.skip("pyvista/imageio not installed")
    import nnwarp.scene as scene_module
    from nnwarp.errors import Terminated

    real = scene_module.run_simulation

    def two_then_sigterm(sim, forces, frames, **kwargs):  # noqa: ANN001, ANN003
        real(sim, forces, 2, **kwargs)
        raise Terminated

    monkeypatch.setattr(scene_module, "run_simulation", two_then_sigterm)
    run = tmp_path / "run"
    args = ["simulate", "--frames", "5", "--out", str(run), "--quiet", "--gif"]
    assert main([*args, "--export", "obj,gltf"]) == 143
    said = capsys.readouterr().out
    assert f"wrote {run / 'frame.gif'} (partial: 2 of 5 frames)" in said
    assert f"wrote {run / 'frame_*.obj'} (partial: 2 of 5 frames)" in said
    assert f"wrote {run / 'frame.glb'} (partial: 2 of 5 frames)" in said
    assert (run / "frame.gif").stat().st_size > 1000 and (run / "frame.glb").is_file()
    assert len(list(run.glob("frame_*.obj"))) == len(list(run.glob("frame_*.vtu"))) == 2


@pytest.mark.parametrize("missing", ["pyvista", "imageio"])
def test_a_gif_without_its_renderer_is_refused_before_the_first_frame(
    tmp_path, monkeypatch, capsys, missing
):
    """gif = true with pyvista (or imageio) missing: refused up front, naming the scene
    key and the install command; no frame is stepped (the run used to fail after its
    last frame, without its --json)."""
    import nnwarp.scene as scene_module

    monkeypatch.setitem(sys.modules, missing, None)  # `import pyvista` raises ImportError
    stepped = []
    monkeypatch.setattr(scene_module, "run_simulation", lambda *a, **k: stepped.append(1))
    scene = tmp_path / "s.toml"
    scene.write_text(SCENE + "gif = true\n")  # its [output] table is last
    run = tmp_path / "run"
    args = ["simulate", str(scene), "--out", str(run), "--quiet", "--json", str(tmp_path / "j")]
    assert main(args) == 2
    (err,) = capsys.readouterr().err.splitlines()
    assert err.startswith(f"nnwarp: error: {scene}: [output] gif = true (--gif): ")
    assert missing in err and "pip install 'nnwarp[render]'" in err
    assert not stepped and not run.exists()


def test_an_interrupted_simulate_whose_gif_fails_still_keeps_its_frames(
    tmp_path, monkeypatch, capsys
):
    """The GIF of an interrupted run failing (pyvista missing) is a warning: the exit
    status and the --json figures stay the interrupt's."""
    import json

    import nnwarp.render.offscreen as offscreen
    import nnwarp.scene as scene_module

    real = scene_module.run_simulation

    def two_then_ctrl_c(sim, forces, frames, **kwargs):  # noqa: ANN001, ANN003
        real(sim, forces, 2, **kwargs)
        raise KeyboardInterrupt

    def no_pyvista(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        raise ModuleNotFoundError("No module named 'pyvista'", name="pyvista")

    monkeypatch.setattr(scene_module, "run_simulation", two_then_ctrl_c)
    monkeypatch.setattr(offscreen, "render_gif", no_pyvista)
    run, out = tmp_path / "run", tmp_path / "run.json"
    args = ["simulate", "--frames", "5", "--out", str(run), "--quiet", "--gif"]
    with pytest.warns(UserWarning, match=r"frame.gif: not made \(No module named 'pyvista'\)"):
        assert main([*args, "--json", str(out)]) == 130
    assert json.loads(out.read_text())["frames"] == 2 and not (run / "frame.gif").exists()
    assert "interrupted; finished work is kept" in capsys.readouterr().err


def test_evaluate_checks_a_net_against_its_own_material(monkeypatch, capsys):
    """Full FEM was Neo-Hookean for every net (a corotational net's figures were off)."""
    import nnwarp.evaluate.accuracy as accuracy

    seen = {}

    def record(net, material=None, **kwargs):  # noqa: ANN001, ANN003
        seen["material"] = material.name
        return {}

    monkeypatch.setattr(accuracy, "run_evaluation", record)
    monkeypatch.setattr(accuracy, "markdown_table", lambda results: "")
    for name in ("corotational", "stvk", "neo-hookean"):
        assert main(["evaluate", "--material", name, "--quick", "--quiet"]) == 0
        assert seen["material"] == name


def test_train_refuses_a_dataset_given_twice_and_says_where_an_interrupt_left_its_epochs(
    tmp_path, monkeypatch, capsys
):
    import nnwarp.data.dataset as dataset_module
    import nnwarp.data.training as training

    (tmp_path / "ds").mkdir()
    args = ["train", str(tmp_path / "ds"), str(tmp_path / "ds") + "/", "--out", "n.npz"]
    assert main(args) == 2
    assert "is given twice" in capsys.readouterr().err

    class Stub:
        material = "neo-hookean"

    seen = {}

    def interrupted(*args, resume, **kwargs):  # noqa: ANN002, ANN003
        seen["resume"] = resume
        raise KeyboardInterrupt

    monkeypatch.setattr(dataset_module, "Dataset", lambda *a, **k: Stub())
    monkeypatch.setattr(training, "train_dataset", interrupted)
    train = ["train", str(tmp_path / "ds"), "--out", str(tmp_path / "n.npz")]
    assert main(train) == 130
    assert "no epoch had finished: nothing was written" in capsys.readouterr().err
    assert seen["resume"] is True
    (tmp_path / "n.checkpoint.npz").write_bytes(b"")
    assert main([*train, "--restart"]) == 130
    assert seen["resume"] is False
    err = capsys.readouterr().err
    assert f"epochs are in {tmp_path / 'n.checkpoint.npz'}: run the same command to resume" in err


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["mesh", "domains", "T", "--resolution", "6,2,2", "--threshold", "0.2"], "give --auto"),
        (["compare", "T", "--resolution", "6,2,2", "--workers", "2"], "give --domains"),
    ],
)
def test_options_of_another_mode_are_refused(args, message, capsys):
    assert main(args) == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize(
    "mode",
    [["--frames", "2"], ["--static", "--timing-frames", "1"], ["--static", "--net", "auto"]],
    ids=["run", "static", "static-auto"],
)
def test_two_workers_on_one_domain_name_the_option_before_any_method_runs(tmp_path, capsys, mode):
    """The other methods ran first, then it stopped with "two workers need at least two
    domains", naming neither --workers nor --domains."""
    from nnwarp.mesh.io import write_domains
    from nnwarp.mesh.load import load_mesh

    mesh, _ = load_mesh("beam", resolution=(6, 1, 1))
    path = tmp_path / "one.domains.txt"
    write_domains(path, np.zeros(mesh.n_tets, dtype=np.int64))
    args = ["compare", "beam", "--resolution", "6,1,1", "--methods", "linear", "--quiet"]
    assert main([*args, "--domains", str(path), "--workers", "2", *mode]) == 2
    out, err = capsys.readouterr()
    assert (
        f"--workers 2 steps the substructured row's domains split over two processes, and"
        f" --domains {path} gives 1 domain; give --workers 1 or domains with at least two"
    ) in err, err
    assert "| linear |" not in out and "Stopped by an error" not in out, out


def test_a_shipped_net_is_named_in_every_net_option_and_in_a_scene(tmp_path, monkeypatch, capsys):
    """``--net neo-hookean-family`` was "no such network file"; a file of that name wins."""
    import nnwarp.evaluate.accuracy as accuracy
    from nnwarp.errors import NetFileError
    from nnwarp.nn.netfile import save_net
    from nnwarp.nn.nets import load_net_by_name_or_path, load_shipped_net

    monkeypatch.chdir(tmp_path)
    family = load_net_by_name_or_path("neo-hookean-family", expect_material="neo-hookean")
    assert family.layer_sizes == load_shipped_net("neo-hookean-family").layer_sizes
    save_net(tmp_path / "neo-hookean-family", load_shipped_net("stvk"))  # a file: it wins
    assert load_net_by_name_or_path("neo-hookean-family").metadata["material"] == "stvk"
    with pytest.raises(NetFileError, match="nor the name of a shipped net .*neo-hookean-T"):
        load_net_by_name_or_path("no-such-net")

    run = ["--frames", "1", "--quiet", "--mesh", "beam"]
    assert main(["simulate", "--net", "neo-hookean-T", *run, "--out", "a"]) == 0
    scene = tmp_path / "s.toml"
    scene.write_text(SCENE.replace('name = "nnwarp"', 'name = "nnwarp"\nnet = "neo-hookean-T"'))
    assert main(["simulate", str(scene), "--quiet"]) == 0, capsys.readouterr().err
    args = ["compare", "beam", "--static", "--methods", "linear,nnwarp", "--resolution", "6,1,1"]
    assert main([*args, "--net", "neo-hookean-T", "--timing-frames", "1", "--quiet"]) == 0
    assert "| NNWarp |" in capsys.readouterr().out

    seen = {}

    def record(net, **kwargs):  # noqa: ANN001, ANN003
        seen["sizes"] = net.layer_sizes
        return {}

    monkeypatch.setattr(accuracy, "run_evaluation", record)
    monkeypatch.setattr(accuracy, "markdown_table", lambda results: "")
    assert main(["evaluate", "--net", "neo-hookean-T", "--quick"]) == 0, capsys.readouterr().err
    assert seen["sizes"] == load_shipped_net("neo-hookean-T").layer_sizes


def test_evaluate_refuses_a_material_its_net_is_not_for_and_names_a_missing_test_split(
    tmp_path, monkeypatch, capsys
):
    import nnwarp.evaluate.accuracy as accuracy

    monkeypatch.setattr(accuracy, "run_evaluation", lambda net, **kwargs: {"summary": []})
    monkeypatch.setattr(accuracy, "markdown_table", lambda results: "")
    assert main(["evaluate", "--quick", "--net", "neo-hookean-T", "--material", "stvk"]) == 2
    err = capsys.readouterr().err
    assert "--material stvk picks the shipped net, and --net neo-hookean-T is a net for" in err
    args = ["evaluate", "--quick", "--net", "neo-hookean-T", "--material", "neo-hookean"]
    assert main(args) == 0, capsys.readouterr().err  # the net's own material: harmless
    assert main([*args, "--dataset", str(tmp_path)]) == 0
    assert f"no 'beam test split' row: {tmp_path} has no test split" in capsys.readouterr().out


def test_output_into_a_closed_pipe_ends_quietly(tmp_path):
    """``nnwarp mesh info ... | head -1`` ended in a BrokenPipeError traceback."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "nnwarp.cli", "mesh", "info", "nnwarp-authors/dummybar.1"],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    proc.stdout.close()  # the reader is gone before the first line is written
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 1
    assert "BrokenPipeError" not in err and "Traceback" not in err, err


def test_warnings_read_nnwarp_warning_without_source_lines(tmp_path, monkeypatch, capsys):
    """They printed ``/.../cli.py:179: UserWarning: ...`` and the code line after it."""
    import warnings

    (tmp_path / "m.node").write_text("5 3 0 0\n0 0 0 0\n1 1 0 0\n2 0 1 0\n3 0 0 1\n4 5 5 5\n")
    (tmp_path / "m.ele").write_text("1 4 0\n0 0 1 2 3\n")
    formatwarning = warnings.formatwarning

    def show(message, category, filename, lineno, file=None, line=None):  # noqa: ANN001
        sys.stderr.write(warnings.formatwarning(message, category, filename, lineno, line))

    with warnings.catch_warnings():  # shown as outside pytest, which records them
        warnings.simplefilter("always")
        monkeypatch.setattr(warnings, "showwarning", show)
        assert main(["mesh", "info", str(tmp_path / "m.node")]) == 0
    err = capsys.readouterr().err
    assert err.startswith(f"nnwarp: warning: {tmp_path / 'm'}: dropped 1 node(s) that"), err
    assert "UserWarning" not in err and ".py:" not in err and len(err.splitlines()) == 1
    assert warnings.formatwarning is formatwarning  # put back: library users keep theirs


def test_messages_name_the_real_cause(tmp_path, monkeypatch, capsys):
    """--device cpu and colliders said "contact runs ... on the CPU only"; a mesh given as
    the scene was "not a valid TOML scene"; a bad net's blow-up blamed the load only."""
    import dataclasses

    from nnwarp.nn.netfile import save_net
    from nnwarp.nn.nets import load_shipped_net

    scenes = Path(__file__).resolve().parents[1] / "examples" / "scenes"
    args = ["simulate", str(scenes / "beam_on_plane.toml"), "--device", "cpu", "--quiet"]
    assert main([*args, "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err
    assert "contact runs with the numpy step only, and --device cpu runs NNWarp's torch" in err

    assert main(["simulate", str(tmp_path / "bunny.vtu")]) == 2
    assert f"a mesh file, not a scene (.toml); give it as --mesh {tmp_path}" in (
        capsys.readouterr().err
    )

    net = load_shipped_net("neo-hookean")  # outputs 1e4 times too large
    W = (*net.weights[:-1], net.weights[-1] * 1e4)
    save_net(tmp_path / "bad.npz", dataclasses.replace(net, weights=W, y_std=net.y_std * 1e4))
    monkeypatch.chdir(tmp_path)
    run = ["simulate", "--net", "bad.npz", "--frames", "3", "--out", "b", "--quiet"]
    assert main(run) == 1
    err = capsys.readouterr().err
    assert "nnwarp: stopped early" in err
    assert f"the net {tmp_path / 'bad.npz'} may be the cause too" in err, err


def test_bench_help_states_the_warm_up_the_bench_runs():
    from nnwarp.evaluate.bench import WARMUP_FRAMES

    bench = dict(_commands(build_parser()))[("bench",)]
    frames = next(a for a in bench._actions if a.dest == "frames")
    assert f"after {WARMUP_FRAMES} warm-up frames" in frames.help


def test_an_empty_export_list_is_a_usage_error(capsys):
    """``--export ''`` ran the simulation and exported nothing."""
    with pytest.raises(SystemExit) as exit_:
        main(["simulate", "--export", "", "--frames", "1"])
    assert exit_.value.code == 2
    assert "'' names no format: give obj, gltf or obj,gltf" in capsys.readouterr().err


def test_a_gif_that_fails_after_a_whole_run_keeps_the_json(tmp_path, monkeypatch, capsys):
    """A GIF failure after a whole run was raised (PIL's OverflowError for frames more
    than 655 s apart): the --json and the exports were lost. It is a warning now."""
    import json

    import nnwarp.render.offscreen as offscreen

    def broken(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        raise OverflowError("int too big to convert")

    monkeypatch.setattr(offscreen, "render_gif", broken)
    run, out = tmp_path / "run", tmp_path / "run.json"
    args = ["simulate", "--frames", "3", "--out", str(run), "--quiet", "--gif"]
    with pytest.warns(UserWarning, match=r"frame.gif: not made \(int too big to convert\)"):
        assert main([*args, "--json", str(out)]) == 0
    assert json.loads(out.read_text())["frames"] == 3


def test_a_gif_slower_than_a_gif_holds_is_drawn_at_the_slowest_rate(tmp_path):
    """A GIF frame's delay is a 16-bit count of centiseconds: at 1e-3 fps PIL raised
    OverflowError; the GIF is drawn at 1/655.35 fps with a warning."""
    pytest.importorskip("pyvista")
    from nnwarp.mesh.generate import box_beam
    from nnwarp.render.offscreen import render_gif

    mesh = box_beam(resolution=(4, 1, 1))
    frames = [np.zeros((mesh.n_nodes, 3)), 0.1 * np.ones((mesh.n_nodes, 3))]
    with pytest.warns(UserWarning, match="a GIF frame lasts at most 655.35 s"):
        path = render_gif(mesh, frames, tmp_path / "slow.gif", fps=1e-3, window_size=(64, 48))
    assert path.stat().st_size > 0

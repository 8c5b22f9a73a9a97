"""Command-line defects found by a hunt: options taken and ignored, names checked late,
outputs of a suffix the writers did not take, a view without a display, a refused net's
checkpoint, a data set's default anchors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nnwarp.cli import main
from nnwarp.errors import ParameterError, RenderError


def test_options_that_would_be_ignored_are_refused(tmp_path, capsys) -> None:
    """render --fps with a .png and view --frames without --screenshot ran, ignored."""
    frames = tmp_path / "beam.pvd"
    frames.write_text("<VTKFile/>")
    assert main(["render", str(frames), "--out", str(tmp_path / "a.png"), "--fps", "5"]) == 2
    assert "--fps is the rate of a .gif or .mp4" in capsys.readouterr().err
    assert main(["render", str(frames), "--out", str(tmp_path / "a.gif"), "--fps", "-1"]) == 2
    assert "--fps must be a positive number" in capsys.readouterr().err
    assert main(["view", "beam", "--frames", "5"]) == 2
    assert "--frames counts the steps before --screenshot" in capsys.readouterr().err


def test_a_screenshot_of_a_format_polyscope_cannot_write_is_refused(tmp_path, capsys) -> None:
    """polyscope logged the unknown format; an empty file replaced the target, 'wrote'."""
    from nnwarp.render.viewer import check_screenshot

    target = tmp_path / "shot.txt"
    target.write_text("kept")
    assert main(["view", "beam", "--screenshot", str(target)]) == 2
    assert "a screenshot must end in .png or .jpg or .jpeg" in capsys.readouterr().err
    assert target.read_text() == "kept"
    check_screenshot(tmp_path / "shot.PNG")  # any case


def test_a_window_without_a_display_is_refused_before_polyscope(monkeypatch) -> None:
    """Its failed init left an atexit hook that printed a traceback after the error."""
    from nnwarp.render import viewer

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)

    class Untouched:
        def __getattr__(self, name):
            raise AssertionError(f"polyscope's {name} was called")

    with pytest.raises(RenderError, match="no display"):
        viewer._init(Untouched(), headless=False)


def test_bench_checks_every_model_name_first(capsys) -> None:
    """A typo last was found once the models before it were timed."""
    assert main(["bench", "--models", "beam,dragn", "--frames", "1"]) == 2
    assert "--models: unknown 'dragn'" in capsys.readouterr().err
    assert main(["bench", "--models", "beam", "--frames", "0"]) == 2
    assert "--frames must be >= 1" in capsys.readouterr().err
    assert main(["bench", "--models", "beam", "--workers", "1", "--no-substructured"]) == 2
    assert "--workers counts the substructured runs' processes" in capsys.readouterr().err


def test_an_upper_case_image_suffix_is_written(tmp_path) -> None:
    """pyvista took the temporary's '.PNG' for an unknown format: a traceback."""
    pytest.importorskip("pyvista")
    from nnwarp.mesh.generate import box_beam
    from nnwarp.render.series import render_series
    from nnwarp.sim.recording import FrameWriter

    mesh = box_beam(resolution=(4, 1, 1))
    writer = FrameWriter(mesh, tmp_path / "run", name="beam")
    writer.write(0.0, np.zeros((mesh.n_nodes, 3)))
    out = render_series(writer.pvd_path, tmp_path / "BEAM.PNG")
    assert Path(out).stat().st_size > 0


def test_a_dataset_without_validation_names_its_folder(tmp_path) -> None:
    from nnwarp.data.dataset import GenerationConfig
    from nnwarp.data.poses import PoseConfig
    from nnwarp.data.runner import generate_dataset
    from nnwarp.data.training import train_dataset

    folder = tmp_path / "one-field"
    config = GenerationConfig(poses=1, pose=PoseConfig(steps=2), fields_per_shard=1, seed=4)
    with pytest.warns(UserWarning, match="gets no validation split"):
        generate_dataset(config, folder, progress=False)
    with pytest.raises(ParameterError, match=rf"^{folder}: no validation split"):
        train_dataset(folder, tmp_path / "n.npz", progress=False, plot=False)


def test_an_interrupted_extrapolation_shows_its_finished_rows() -> None:
    """It printed no table (docs/cli.md says every interrupted study prints its rows)."""
    from nnwarp.evaluate.extrapolation import METHODS, partial_table

    errors = {f"err_{m}": 0.01 * (k + 1) for k, m in enumerate(METHODS)}
    row = {"fraction": 0.25, "max_disp": 0.5, "outside_fraction": 0.0, **errors}
    text = partial_table({"magnitude": {"rows": [row]}, "direction": {"rows": []}})
    assert text.splitlines()[0] == "### Magnitude sweep (the rows finished)"
    assert text.splitlines()[-1].startswith("| 25% | 0.50 | 1.0% |")
    turned = {**row, "angle": 1.2, "in_coverage": False}
    text = partial_table({"magnitude": {"rows": [row]}, "direction": {"rows": [turned]}})
    assert text.splitlines()[-1].startswith("| 1.20 | no | 0.50 |")


def test_bench_checks_the_domains_file_and_refuses_an_ignored_workers_first(tmp_path, capsys):
    """With ``--authors DIR`` the substructured run's domains file is checked before any
    model is timed (it was found missing after the dragon's whole timing, and no JSON was
    written); ``--workers`` for models none of which has domains is refused, not ignored."""
    from nnwarp.mesh.shipped import mesh_path

    shipped = mesh_path("nnwarp-authors")
    for file in shipped.iterdir():  # the dragon's mesh and anchors, without its domains
        if file.name.startswith("dragon") and "domains" not in file.name:
            (tmp_path / file.name).symlink_to(file)
    code = main(["bench", "--models", "dragon", "--authors", str(tmp_path), "--frames", "1"])
    assert code == 2
    assert f"--authors {tmp_path}: no dragon4.domains.txt there" in capsys.readouterr().err
    args = ["bench", "--models", "dragon", "--authors", str(tmp_path), "--no-substructured"]
    assert main([*args, "--frames", "1", "--workers", "1"]) == 2  # (the check before)
    assert main(["bench", "--models", "beam", "--workers", "1", "--frames", "1"]) == 2
    assert "none of 'beam' has domains" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["compare.md", "full-0123abcd4567ef89abcdef01.npz"])
def test_compare_refuses_a_json_that_its_out_folder_writes(tmp_path, capsys, name) -> None:
    """``--json OUT/compare.md`` (or a kept reference's name) was replaced by the JSON
    unsaid; the next comparison then solved full FEM again."""
    out = tmp_path / "cc"
    args = ["compare", "beam", "--resolution", "6,1,1", "--frames", "2", "--methods", "linear"]
    assert main([*args, "--out", str(out), "--json", str(out / name)]) == 2
    assert f"compare writes {name} in --out itself" in capsys.readouterr().err


def test_a_flags_only_simulate_names_its_options_not_scene_keys(capsys) -> None:
    """Without a scene file, errors found while the run's scene was built named keys the
    user never wrote ("[method] net: ...", "[material] model: ...") and the internal
    device name 'torch-cpu'."""
    assert main(["simulate", "--material", "linear", "--frames", "1", "--quiet"]) == 2
    said = capsys.readouterr().err
    assert said.startswith("nnwarp: error: --material: 'linear' has no shipped net for --method")
    args = ["simulate", "--mesh", "T", "--domains", "generator", "--device", "cpu"]
    assert main([*args, "--frames", "1", "--quiet"]) == 2
    said = capsys.readouterr().err
    assert said.startswith("nnwarp: error: --domains:") and "torch-cpu" not in said

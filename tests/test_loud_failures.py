"""Bad runs fail loudly: a diverged training, a net of another material, bad output
places, blow-ups and leftovers, each through the command line in a subprocess."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from nnwarp.data.dataset import GenerationConfig
from nnwarp.data.poses import PoseConfig
from nnwarp.data.runner import generate_dataset

NETS = Path(__file__).resolve().parents[1] / "src" / "nnwarp" / "nn" / "nets"


def nnwarp(
    *args: str, cwd: Path | None = None, timeout: float = 300
) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "nnwarp.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
    )


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("data")
    config = GenerationConfig(poses=8, pose=PoseConfig(steps=2), fields_per_shard=2, seed=3)
    generate_dataset(config, out, progress=False)
    return out


def test_a_diverged_training_is_not_written_unless_forced(dataset, tmp_path, capsys):
    from nnwarp.cli import main

    net = tmp_path / "net.npz"
    args = ["train", str(dataset), "--out", str(net), "--lr", "1e6", "--epochs", "3", "--quiet"]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert "not below the zero net's" in err and "--force" in err
    assert "Traceback" not in err and not net.exists()
    # its checkpoint is kept: --force writes that net, not one retrained from epoch 1
    checkpoint = tmp_path / "net.checkpoint.npz"
    assert checkpoint.exists() and "is kept" in err
    assert main([*args, "--force"]) == 0
    assert not checkpoint.exists()
    from nnwarp.nn.netfile import load_net

    meta = load_net(net).metadata
    assert meta["final_val_mse_physical"] >= meta["zero_val_mse_physical"]


def test_simulate_refuses_a_net_of_another_material(tmp_path):
    done = nnwarp(
        "simulate",
        "--net",
        str(NETS / "stvk.npz"),
        "--material",
        "neo-hookean",
        "--frames",
        "1",
        "--out",
        str(tmp_path / "run"),
        "--quiet",
    )
    assert done.returncode == 2
    assert "network is for material 'stvk', not 'neo-hookean'" in done.stderr
    assert not (tmp_path / "run" / "frame.pvd").exists()


def test_a_bad_out_is_refused_before_any_work(dataset, tmp_path, capsys):
    """An --out that is an existing file, lies under a file, or (for a file) is a folder:
    a one-line error naming it, exit 2, before any work (train does not train first)."""
    from nnwarp.cli import main
    from nnwarp.mesh.generate import box_beam
    from nnwarp.mesh.io import write_mesh

    afile = tmp_path / "afile"
    afile.write_text("not a folder")
    mesh = tmp_path / "m.vtu"
    write_mesh(box_beam(resolution=(2, 1, 1)), mesh)
    folder = tmp_path / "folder.vtu"
    folder.mkdir()
    generate = ["data", "generate", "--poses", "4", "--steps", "2", "--quiet", "--out"]
    cases = [
        (["simulate", "--frames", "1", "--quiet", "--out", str(afile)], "existing file"),
        (["simulate", "--frames", "1", "--quiet", "--out", str(afile / "a")], "existing file"),
        ([*generate, str(afile)], "is an existing file, not a folder"),
        ([*generate, str(afile / "a")], "is an existing file, not a folder"),
        (["mesh", "convert", str(mesh), str(afile / "x.vtu")], "folder"),
        (["mesh", "convert", str(mesh), str(folder)], "is a folder; give a mesh file"),
        (["train", str(dataset), "--quiet", "--out", str(afile / "net.npz")], "existing file"),
        (["train", str(dataset), "--quiet", "--out", str(folder)], "is a folder"),
    ]
    if Path("/proc/self").is_dir():  # a place nobody can write, root included
        cases.append((["simulate", "--quiet", "--out", "/proc/nnwarp-out"], "cannot write"))
        cases.append((["train", str(dataset), "--out", "/proc/net.npz"], "cannot write"))
    for argv, message in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("nnwarp: error:") and message in err, (argv, err)
    assert afile.read_text() == "not a folder" and not list(folder.iterdir())


def test_bad_workers_dask_address_and_huge_resolution_are_clear_errors(tmp_path, capsys):
    from nnwarp.cli import main

    generate = ["data", "generate", "--poses", "4", "--steps", "2", "--quiet"]
    for workers in ("0", "-3"):
        assert main([*generate, "--out", str(tmp_path / "d"), "--workers", workers]) == 2
        assert f"--workers must be a positive number of processes, got {workers}" in (
            capsys.readouterr().err
        )
    assert main([*generate, "--out", str(tmp_path / "d"), "--dask-scheduler", "nonsense"]) == 2
    assert "--dask-scheduler 'nonsense': cannot connect" in capsys.readouterr().err
    scene = tmp_path / "big.toml"
    scene.write_text("[mesh]\nresolution = [100000, 1000, 1000]\n[output]\nframes = 1\n")
    assert main(["simulate", str(scene), "--quiet", "--out", str(tmp_path / "r")]) == 2
    assert "at most 2,000,000 cells are generated" in capsys.readouterr().err


def test_simulate_stops_a_blow_up_and_keeps_the_frames(tmp_path):
    """An absurd load on the beam: exit 1 with the node and frame, the frames before kept."""
    (tmp_path / "blow.toml").write_text(
        '[method]\nname = "linear"\n[mesh]\nresolution = [12, 2, 2]\n'
        '[[forces]]\ntype = "directional"\ndirection = [0.0, -1.0, 0.0]\nmagnitude = 1e5\n'
        '[output]\nframes = 30\nfolder = "run"\n'
    )
    done = nnwarp("simulate", "blow.toml", "--quiet", cwd=tmp_path)
    assert done.returncode == 1, done.stderr
    assert "nnwarp: stopped early: frame 3: displacement of node" in done.stderr
    assert "more than 10 x the model's size" in done.stderr
    assert "(3 frame(s) written before it)" in done.stderr
    assert "(3 frames," in done.stdout
    assert sorted(p.name for p in (tmp_path / "run").glob("frame_*.vtu")) == [
        f"frame_{k:05d}.vtu" for k in range(3)
    ]


def test_a_shorter_rerun_leaves_no_stale_frames(tmp_path):
    run = tmp_path / "run"
    for frames in ("4", "2"):
        done = nnwarp("simulate", "--frames", frames, "--out", str(run), "--quiet")
        assert done.returncode == 0, done.stderr
        (run / "notes.txt").write_text("mine")
        if frames == "4":  # the first run's GIF and glTF: gone after a rerun without them
            (run / "frame.glb").write_bytes(b"glTF")
            (run / "frame.gif").write_bytes(b"GIF")
    assert sorted(p.name for p in run.iterdir()) == [
        "frame.pvd",
        "frame_00000.vtu",
        "frame_00001.vtu",
        "notes.txt",
    ]

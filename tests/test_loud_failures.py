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
        [sys.executable, "-m", "nnwarp.cli", *args],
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


def test_a_diverged_training_is_not_written_unless_forced(dataset, tmp_path):
    net = tmp_path / "net.npz"
    done = nnwarp("train", str(dataset), "--out", str(net), "--lr", "1e6", "--quiet")
    assert done.returncode == 1, done.stderr
    assert "not below the zero net's" in done.stderr and "--force" in done.stderr
    assert "Traceback" not in done.stderr and not net.exists()
    done = nnwarp("train", str(dataset), "--out", str(net), "--lr", "1e6", "--force", "--quiet")
    assert done.returncode == 0, done.stderr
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

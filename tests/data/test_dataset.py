"""Dataset generation: determinism across executors, resume after a kill, splits, safety."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np
import pytest

from nnwarp.data.dataset import Dataset, GenerationConfig, canonical_json, encode_shard
from nnwarp.data.poses import PoseConfig
from nnwarp.data.runner import generate_dataset
from nnwarp.errors import DatasetError, ParameterError

SMALL = GenerationConfig(poses=8, pose=PoseConfig(steps=2), fields_per_shard=1, seed=3)


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("local")
    manifest = generate_dataset(SMALL, out, workers=1, progress=False)
    return out, manifest


def test_manifest_lists_every_shard_with_checksums(local_run):
    out, manifest = local_run
    assert len(manifest["shards"]) == SMALL.n_fields == 4
    assert manifest["totals"]["poses"] == sum(s["n_poses"] for s in manifest["shards"])
    for s in manifest["shards"]:
        assert len(s["sha256"]) == 64 and (out / s["file"]).is_file()
    assert json.loads((out / "manifest.json").read_text()) == manifest


def test_split_is_by_field_and_covers_every_field(local_run):
    _, manifest = local_run
    splits = manifest["splits"]
    ids = sorted(splits["train"] + splits["val"] + splits["test"])
    assert ids == list(range(SMALL.n_fields))
    assert len(set(splits["train"]) & set(splits["val"])) == 0
    assert splits["val"] and splits["test"] and splits["train"]


def test_arrays_hold_the_split_fields_and_features_are_in_range(local_run):
    out, manifest = local_run
    data = Dataset(out)
    x, y = data.arrays("train")
    assert x.shape[1] == 7 and y.shape == (len(x), 3) and len(x) > 0
    assert np.all((x[:, 3] >= 0) & (x[:, 3] <= 1 + 1e-6))  # geodesic
    assert np.all((x[:, 4] >= -1e-6) & (x[:, 4] <= 1 + 1e-6))  # potential
    circular = x[:, 5] == -1
    assert np.all((x[~circular, 5] >= 0) & (x[~circular, 5] <= 1 + 1e-6))  # digression
    lo, hi = SMALL.poisson_range
    assert np.all((x[:, 6] >= lo - 1e-6) & (x[:, 6] <= hi + 1e-6))
    assert np.all(x[:, :3] >= 0) and np.all(x[:, 2] <= np.pi + 1e-6)
    n_val = len(data.arrays("val")[0])
    n_test = len(data.arrays("test")[0])
    assert len(x) + n_val + n_test == manifest["totals"]["pairs"]


def test_process_pool_gives_the_same_manifest(local_run, tmp_path):
    _, manifest = local_run
    assert generate_dataset(SMALL, tmp_path, workers=2, progress=False) == manifest


@pytest.mark.slow  # over 8 s on 2 cores; `make test-all` runs it
def test_dask_local_cluster_gives_the_same_manifest(local_run, tmp_path):
    distributed = pytest.importorskip("distributed")
    _, manifest = local_run
    with distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:
        got = generate_dataset(
            SMALL, tmp_path, dask_scheduler=cluster.scheduler_address, progress=False
        )
    assert got == manifest


def test_killed_run_resumes_to_the_uninterrupted_manifest(local_run, tmp_path):
    _, manifest = local_run
    out = tmp_path / "ds"
    cmd = [
        sys.executable,
        "-m",
        "nnwarp.cli",
        "data",
        "generate",
        "--quiet",
        "--poses",
        "8",
        "--steps",
        "2",
        "--fields-per-shard",
        "1",
        "--seed",
        "3",
        "--out",
        str(out),
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while not (out / "shard_00000.json").exists() and time.time() < deadline:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (out / "manifest.json").exists(), "run finished before it could be killed"
    # a half-written shard from the kill is a temporary file that resume discards
    (out / ".shard_00003.npz.abc.tmp").write_bytes(b"partial")
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert json.loads((out / "manifest.json").read_text()) == manifest
    assert not list(out.glob(".*.tmp"))


def test_a_numpy_integer_seed_is_kept_as_an_int_the_manifest_can_hold() -> None:
    """``GenerationConfig(seed=np.int64(3))`` was accepted, then ``generate_dataset``
    failed in ``canonical_json`` (TypeError: Object of type int64 is not JSON
    serializable) after making the --out folder."""
    config = replace(SMALL, seed=np.int64(3))
    assert type(config.seed) is int
    assert canonical_json(config.as_dict()) == canonical_json(SMALL.as_dict())


def test_other_configuration_in_the_same_folder_is_refused(local_run):
    out, _ = local_run
    other = GenerationConfig(poses=8, pose=PoseConfig(steps=2), fields_per_shard=1, seed=4)
    with pytest.raises(DatasetError, match="another configuration") as err:
        generate_dataset(other, out, progress=False)
    # the keys that differ are named (it said "another configuration" alone)
    assert "(seed 3 there, 4 now)" in str(err.value)


def test_corrupt_shard_and_object_arrays_are_rejected(local_run, tmp_path):
    out, manifest = local_run
    bad = tmp_path / "bad"
    bad.mkdir()
    for f in out.iterdir():
        (bad / f.name).write_bytes(f.read_bytes())
    name = manifest["shards"][0]["file"]
    data = bytearray((bad / name).read_bytes())
    data[len(data) // 2] ^= 0xFF
    (bad / name).write_bytes(bytes(data))
    with pytest.raises(DatasetError, match="checksum"):
        for split in ("train", "val", "test"):
            Dataset(bad).arrays(split)
    evil = tmp_path / "evil.npz"
    np.savez(evil, features=np.array([object()], dtype=object))
    from nnwarp.data.dataset import read_shard

    with pytest.raises(DatasetError, match="object arrays|malformed"):
        read_shard(evil)
    with pytest.raises(DatasetError, match="lacks"):
        encode_shard({"features": np.zeros((1, 7))})


def test_no_manifest_is_a_clear_error(tmp_path):
    with pytest.raises(DatasetError, match="no manifest"):
        Dataset(tmp_path)


def test_small_forces_give_small_corrections():
    """In the linear regime the nonlinear pose equals the linear one: targets vanish."""
    from nnwarp.data.fields import FieldSpec
    from nnwarp.data.poses import field_poses
    from nnwarp.mesh.anchors import anchors_where
    from nnwarp.mesh.generate import box_beam

    mesh = box_beam(size=(6.0, 1.0, 1.0), resolution=(12, 2, 2))
    anchors = anchors_where(mesh, "x > 2.9")
    spec = FieldSpec("directional", (0.0, 1.0, 0.0), (3.0, 0.0, 0.0), 0.3)
    small = field_poses(
        mesh, anchors, spec, PoseConfig(steps=2, max_displacement=0.002), keep_poses=True
    )
    large = field_poses(
        mesh, anchors, spec, PoseConfig(steps=2, max_displacement=0.2), keep_poses=True
    )
    r = mesh.bounding_sphere[1]
    rel = [r * np.abs(p.targets).max() / np.abs(p.linear[-1]).max() for p in (small, large)]
    # the correction relative to the displacement grows ~ linearly with the displacement
    assert rel[0] < 0.01
    assert rel[1] / rel[0] > 20


def test_fixed_point_poses_follow_an_axial_pull_that_the_lagged_ramp_throws_off():
    """Pulled along its axis, the beam's lagged ramp leaves the branch from rest in a few
    magnitudes; the fixed-point poses solve a = K^-1 R(a)^T f and stretch smoothly."""
    from nnwarp.data.fields import FieldSpec
    from nnwarp.data.poses import field_poses
    from nnwarp.mesh.anchors import anchors_where
    from nnwarp.mesh.generate import box_beam
    from nnwarp.nn.rotation import rotate_nodal
    from nnwarp.nn.warp import WarpFrame
    from nnwarp.sim.linear import LinearSimulator

    mesh = box_beam(size=(6.0, 1.0, 1.0), resolution=(12, 2, 2))
    anchors = anchors_where(mesh, "x > 2.9")
    spec = FieldSpec("directional", (-1.0, 0.0, 0.0), (3.0, 0.0, 0.0), 0.3)
    frame = WarpFrame(mesh, anchors)
    r = frame.radius
    lagged = field_poses(mesh, anchors, spec, PoseConfig(), frame, keep_poses=True)
    fixed = field_poses(
        mesh, anchors, spec, PoseConfig(max_displacement=1.0, linear="fixed-point"), frame, True
    )
    peak = [np.linalg.norm(p.linear, axis=2).max(axis=1) / r for p in (lagged, fixed)]
    assert lagged.n_poses <= 6 and peak[0].max() > 5 * np.sort(peak[0])[-2]  # thrown off
    assert fixed.n_poses >= 8 and np.all(np.diff(peak[1]) > 0)
    assert np.diff(peak[1]).max() < 2.5 * np.diff(peak[1]).min()  # smooth stretching
    lin = LinearSimulator(mesh, anchors, PoseConfig().young, 0.3, 1.0)
    body_forces = spec.field(fixed.magnitudes[-1]).nodal_forces(mesh.X, mesh.node_volumes)
    a = fixed.linear[-1]
    again = lin.static_solve(rotate_nodal(frame.rotations(a), body_forces, transpose=True))
    assert np.linalg.norm(again - a) < 1e-6 * np.linalg.norm(a)
    x = fixed.features[fixed.features[:, 0] > 0.1]
    assert np.median(x[:, 1] / x[:, 0]) < 0.3  # rotates little for its displacement


def test_linear_pose_option_keeps_older_configurations():
    from nnwarp.data.poses import PoseConfig as Pose

    old = GenerationConfig().as_dict()
    assert "linear" not in old["pose"]  # datasets made before the option keep their checksums
    assert GenerationConfig.from_dict(old) == GenerationConfig()
    new = GenerationConfig(pose=Pose(linear="fixed-point"), directions="tension")
    assert GenerationConfig.from_dict(new.as_dict()) == new
    with pytest.raises(ParameterError, match="linear"):
        Pose(linear="exact")


def test_cli_generates_tension_fields_at_their_fixed_points(tmp_path, capsys):
    from nnwarp.cli import main

    out = tmp_path / "ds"
    argv = ["data", "generate", "--quiet", "--poses", "4", "--steps", "2", "--out", str(out)]
    argv += ["--directions", "tension", "--linear-pose", "fixed-point", "--circular-fraction", "0"]
    assert main(argv) == 0, capsys.readouterr().err
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["config"]["directions"] == "tension"
    assert manifest["config"]["pose"]["linear"] == "fixed-point"
    assert all(f["direction"][0] < -0.85 for f in manifest["fields"])  # away from x > 2.9


FAULT = GenerationConfig(poses=16, pose=PoseConfig(steps=2), fields_per_shard=1, seed=5)


def _alive_in_session(sid: int) -> list[str]:
    """Command lines of the live (not zombie) processes of a session."""
    alive = []
    for stat in os.listdir("/proc"):
        if not stat.isdigit():
            continue
        try:
            with open(f"/proc/{stat}/stat") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
            with open(f"/proc/{stat}/cmdline", "rb") as fh:
                cmd = fh.read().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if int(fields[3]) == sid and fields[0] != "Z":
            alive.append(f"{stat}: {cmd}")
    return alive


@pytest.mark.slow
@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs /proc to list processes")
def test_killed_and_terminated_pool_runs_leave_no_process_and_resume_exactly(tmp_path):
    """SIGKILL and SIGTERM of a 2-worker `data generate`: within 5 s no process of it is
    left, SIGTERM says so, and the resumed dataset is byte-identical to an uninterrupted
    one."""
    ref = tmp_path / "ref"
    generate_dataset(FAULT, ref, workers=1, progress=False)
    out = tmp_path / "ds"
    cmd = [sys.executable, "-m", "nnwarp.cli", "data", "generate", "--quiet", "--out", str(out)]
    cmd += ["--poses", "16", "--steps", "2", "--fields-per-shard", "1", "--seed", "5"]
    cmd += ["--workers", "2"]
    for sig, code in ((signal.SIGKILL, -signal.SIGKILL), (signal.SIGTERM, 143)):
        before = set(out.glob("shard_*.json"))
        log = tmp_path / f"stderr-{sig.name}.txt"
        with open(log, "wb") as fh:  # a file: leaked workers would hold a pipe open
            proc = subprocess.Popen(
                cmd, stdout=subprocess.DEVNULL, stderr=fh, start_new_session=True
            )
        deadline = time.time() + 120
        while set(out.glob("shard_*.json")) <= before and time.time() < deadline:
            time.sleep(0.05)
        time.sleep(0.2)  # the workers are busy with the next shards
        proc.send_signal(sig)
        proc.wait(timeout=30)
        err = log.read_bytes()
        assert proc.returncode == code, err
        assert not (out / "manifest.json").exists(), "run finished before it could be stopped"
        if sig == signal.SIGTERM:
            assert b"terminated (SIGTERM); finished work is kept" in err
        wait = time.time() + 5
        while _alive_in_session(proc.pid) and time.time() < wait:
            time.sleep(0.1)
        left = _alive_in_session(proc.pid)
        if left:
            os.killpg(proc.pid, signal.SIGKILL)  # the run's own process group
        assert not left, f"still running 5 s after {sig.name}: {left}"
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    names = sorted(p.name for p in ref.glob("shard_*")) + ["manifest.json"]
    assert sorted(p.name for p in out.glob("shard_*")) == names[:-1]
    for name in names:
        assert (out / name).read_bytes() == (ref / name).read_bytes(), name


def test_resume_after_the_mesh_file_changed_is_refused(tmp_path):
    """The resume record holds the mesh's checksum, not only its path: shards of the old
    mesh are never mixed with the new one's."""
    from nnwarp.mesh.generate import box_beam
    from nnwarp.mesh.io import write_mesh

    beam = box_beam(resolution=(12, 2, 2))
    path = tmp_path / "beam.vtu"
    write_mesh(beam, path)
    config = GenerationConfig(
        mesh=str(path), poses=4, pose=PoseConfig(steps=2), fields_per_shard=1, seed=1
    )
    out = tmp_path / "ds"
    generate_dataset(config, out, progress=False)
    (out / "manifest.json").unlink()
    (out / "shard_00001.npz").unlink()
    write_mesh(beam.with_positions(beam.X * 1.01), path)
    with pytest.raises(DatasetError, match="holds shards of another mesh"):
        generate_dataset(config, out, progress=False)
    assert not (out / "manifest.json").exists() and not (out / "shard_00001.npz").exists()
    write_mesh(beam, path)  # the original mesh again: resumes
    generate_dataset(config, out, progress=False)
    assert (out / "manifest.json").is_file()


def test_resume_deletes_only_its_own_temporary_files(local_run):
    out, manifest = local_run
    mine = out / ".shard_00001.json.k3j_x9ab.tmp"
    theirs = out / ".draft.tmp"
    mine.write_text("half-written")
    theirs.write_text("someone's draft")
    try:
        assert generate_dataset(SMALL, out, progress=False) == manifest
        assert not mine.exists() and theirs.read_text() == "someone's draft"
    finally:
        theirs.unlink(missing_ok=True)


def test_small_field_counts_still_get_a_validation_split(tmp_path):
    from nnwarp.data.dataset import split_fields

    two = split_fields(2, 0, 0.1, 0.1)
    assert len(two["train"]) == 1 and len(two["val"]) == 1 and two["test"] == []
    for n in range(3, 12):
        s = split_fields(n, 0, 0.1, 0.1)
        assert s["train"] and s["val"] and s["test"]
    one = GenerationConfig(poses=2, pose=PoseConfig(steps=2), fields_per_shard=1)
    with pytest.warns(UserWarning, match="1 force field: the dataset gets no validation"):
        generate_dataset(one, tmp_path, progress=False)


def test_sphere_directions_cover_every_octant_and_octant_is_the_papers():
    from nnwarp.data.fields import sample_fields

    c = np.zeros(3)
    octant = sample_fields(200, np.random.default_rng(0), c, circular_fraction=0.0)
    assert all(min(s.direction) >= 0.0 for s in octant)  # e = [sin b cos a, cos b, sin b sin a]
    sphere = sample_fields(200, np.random.default_rng(0), c, directions="sphere")
    d = np.array([s.direction for s in sphere])
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    assert len({tuple(np.sign(v)) for v in d}) == 8
    with pytest.raises(ParameterError, match="directions"):
        GenerationConfig(directions="up")


def test_tension_directions_pull_away_from_the_anchors_within_the_cone():
    from nnwarp.data.fields import TENSION_CONE, away_from_anchors, sample_fields
    from nnwarp.data.runner import field_specs, load_training_mesh

    config = GenerationConfig(poses=60, directions="tension", circular_fraction=0.0)
    mesh, anchors = load_training_mesh(config)  # the box beam anchored at x > 2.9
    away = away_from_anchors(mesh.X, anchors)
    np.testing.assert_allclose(away, [-1.0, 0.0, 0.0], atol=1e-9)
    specs = field_specs(config, mesh, anchors)
    d = np.array([s.direction for s in specs])
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    cos = d @ away
    assert cos.min() >= np.cos(TENSION_CONE) - 1e-12 and cos.max() <= 1.0
    assert np.ptp(d[:, 1]) > 0.3 and np.ptp(d[:, 2]) > 0.3  # oblique, on every side
    assert [s.direction for s in field_specs(config, mesh, anchors)] == [tuple(v) for v in d]
    with pytest.raises(ParameterError, match="away from the anchors"):
        sample_fields(3, np.random.default_rng(0), np.zeros(3), directions="tension")
    middle = np.flatnonzero(np.abs(mesh.X[:, 0]) < 0.3)  # held at a band: no "away"
    with pytest.raises(ParameterError, match="centroid"):
        away_from_anchors(mesh.X, middle)


def test_training_pools_several_datasets(local_run, tmp_path):
    from nnwarp.data.training import train_dataset
    from nnwarp.nn.train import TrainConfig

    out, _ = local_run
    other = tmp_path / "other"
    generate_dataset(replace(SMALL, seed=4), other, workers=1, progress=False)
    config = TrainConfig(epochs=1)
    one, _ = train_dataset(out, tmp_path / "one.npz", config, False, False, force=True)
    two, _ = train_dataset(other, tmp_path / "two.npz", config, False, False, force=True)
    both, _ = train_dataset([out, other], tmp_path / "both.npz", config, False, False, force=True)
    poses = [m.metadata["dataset_poses"] for m in (one, two)]
    assert both.metadata["dataset_poses"] == sum(poses)
    assert both.metadata["dataset_checksum"] == [m.metadata["dataset_checksum"] for m in (one, two)]
    assert isinstance(both.metadata["training_mesh"], list)
    assert (tmp_path / "both.npz").exists()
    assert not (tmp_path / "both.checkpoint.npz").exists()  # removed once the net is written

    copy = shutil.copytree(out, tmp_path / "copy")  # the same poses under another name
    with pytest.raises(ParameterError, match="holds the same poses as .* \\(a copy\\)"):
        train_dataset([out, copy], tmp_path / "twice.npz", config, False, False)


def test_cli_summary_says_how_many_poses_came_out_and_why(tmp_path, capsys):
    """Lagged ramps pulled away from the anchors are thrown past the cap within a few
    magnitudes (measured: 2 and 3 of up to 4 poses): the summary says how many of the
    poses asked for came out and why, from the per-field counts and stops the shards
    record."""
    from nnwarp.cli import main

    out = tmp_path / "ds"
    argv = ["data", "generate", "--quiet", "--poses", "8", "--steps", "4", "--out", str(out)]
    argv += ["--directions", "tension", "--circular-fraction", "0"]
    assert main(argv) == 0, capsys.readouterr().err
    line = capsys.readouterr().out.strip()
    data = Dataset(out)
    shards = data.manifest["shards"]
    counts = [n for s in shards for n in s["field_poses"]]
    stops = [r for s in shards for r in s["field_stops"]]
    for s in shards:  # the recorded counts are the shard's poses
        pose_field = data.shard(s["file"])["pose_field"]
        assert [int(np.sum(pose_field == f)) for f in s["fields"]] == s["field_poses"]
    got = data.manifest["totals"]["poses"]
    assert sum(counts) == got < 8 and stops == ["cap", "cap"]
    assert line == (
        f"{out}: {got} of the 8 poses asked for, {data.manifest['totals']['pairs']} pairs in 1"
        " shards: 2 force fields of up to 4 poses (--steps); 2 passed the --max-displacement"
        f" cap 2 and ended {8 - got} poses early"
    )


def test_generation_summary_names_newton_failures_rounding_and_old_shards():
    from nnwarp.cli import _generation_summary

    def manifest(poses: int, counts: list[int], stops: list[str] | None) -> dict:
        shard = {"field_poses": counts, "field_stops": stops} if stops else {}
        return {
            "config": {"poses": poses, "pose": {"steps": 4, "max_displacement": 2.0}},
            "fields": [{}] * len(counts),
            "shards": [shard],
            "totals": {"poses": sum(counts), "pairs": 10 * sum(counts)},
        }

    assert _generation_summary("d", manifest(8, [4, 4], ["steps", "cap"])) == (
        "d: 8 poses, 80 pairs in 1 shards"
    )
    assert _generation_summary("d", manifest(7, [4, 4], ["steps", "steps"])) == (
        "d: 8 poses (7 asked), 80 pairs in 1 shards: 2 force fields of up to 4 poses (--steps)"
    )
    assert _generation_summary("d", manifest(12, [4, 1, 3], ["cap", "newton", "cap"])).endswith(
        "3 force fields of up to 4 poses (--steps); 1 passed the --max-displacement cap 2 and"
        " ended 1 poses early; 1 failed to converge (Newton) and ended 3 poses early"
    )
    assert _generation_summary("d", manifest(8, [4, 2], None)) == (
        "d: 6 of the 8 poses asked for, 60 pairs in 1 shards: 2 force fields of up to 4 poses"
        " (--steps), 2 poses short of that"
    )

"""Running dataset generation: in-process, on a local process pool, or on Dask.

Each task generates one shard (a group of force fields) from plain arrays and returns
plain arrays, so the same task runs in this process, in a `ProcessPoolExecutor`, or on a
Dask distributed cluster (`--dask-scheduler ADDRESS`) whose workers need no access to
the mesh files. Only this process writes files, each atomically; finished shards are
skipped when a run is resumed.

Determinism: fields are drawn up front from the seed, every task limits BLAS to one
thread (so the floating-point order does not depend on where it runs), and the manifest
is built from shard checksums in shard order.

Interruption: local pool workers die with this process whatever ends it (on Linux the
kernel kills them when it dies, `PR_SET_PDEATHSIG`; everywhere a watchdog thread in each
worker exits when its parent is gone), and they ignore Ctrl-C, which this process
handles: on Ctrl-C (or SIGTERM, which the command line turns into `Terminated`) the
shards already finished are written, the pool is killed at once, and the interrupt is
raised again. A shard task that fails on a worker (it raises, or its pool process or Dask
worker dies) stops the run the same way, as a `DatasetError` naming the shard, its fields
and the cause. A resumed run computes only the missing shards.
"""

from __future__ import annotations

import ctypes
import importlib.metadata
import math
import os
import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from nnwarp.data.dataset import (
    DATASET_FILES,
    FORMAT_VERSION,
    Dataset,
    GenerationConfig,
    canonical_json,
    encode_shard,
    sha256_bytes,
    sha256_file,
    split_fields,
    write_json_atomic,
)
from nnwarp.data.fields import FieldSpec, away_from_anchors, sample_fields
from nnwarp.data.poses import PoseConfig, field_poses
from nnwarp.errors import DatasetError, ParameterError
from nnwarp.files import (
    atomic_write_bytes,
    check_output_folder,
    prepare_output_folder,
    stale_temporaries,
)
from nnwarp.mesh.anchors import anchors_from_file, anchors_where
from nnwarp.mesh.generate import box_beam
from nnwarp.mesh.io import on_disk, read_mesh
from nnwarp.mesh.shipped import find_mesh
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.nn.warp import WarpFrame

REPO_ROOT = Path(__file__).resolve().parents[3]
"""The source checkout (for an editable install): old datasets name meshes from it."""


def load_training_mesh(config: GenerationConfig) -> tuple[TetMesh, np.ndarray]:
    """The mesh and anchor nodes named by a configuration (paths from the working
    directory; `load_dataset_mesh` finds a finished dataset's from anywhere)."""

    if config.mesh == "beam":
        mesh = box_beam(size=(6.0, 1.0, 1.0), resolution=(24, 4, 4), name="beam")
    else:
        mesh = read_mesh(config.mesh)
    if Path(config.anchors).is_file():
        anchors = anchors_from_file(config.anchors, mesh)
    else:
        anchors = anchors_where(mesh, config.anchors)
    return mesh, anchors


def mesh_files(config: GenerationConfig) -> dict[str, str | None]:
    """The absolute paths of the configuration's mesh file and anchor file, as the
    manifest's ``mesh_files`` records them so that the dataset's mesh is found from any
    working directory: ``{"mesh": path or None (the generated beam), "anchors": path or
    None (a predicate)}``."""
    mesh = None if config.mesh == "beam" else str(Path(config.mesh).resolve())
    anchors = str(Path(config.anchors).resolve()) if Path(config.anchors).is_file() else None
    return {"mesh": mesh, "anchors": anchors}


def _is_mesh(path: Path) -> bool:
    """Whether a mesh file (or its .gz twin, or a TetGen basename's .node) is at path."""
    return on_disk(path).is_file() or on_disk(Path(f"{path}.node")).is_file()


def _unique(paths: list[Path]) -> list[Path]:
    out: list[Path] = []
    for p in paths:
        if p.absolute() not in (q.absolute() for q in out):
            out.append(p)
    return out


def _mesh_candidates(recorded: str, stored: str | None, folder: Path) -> list[Path]:
    """Where a dataset's mesh may be, most likely first: the absolute path recorded at
    generation, the configuration's path as given (from the working directory, the
    source checkout, the dataset folder and the folder above it), then the shipped mesh
    of the path's trailing name (e.g. ``nnwarp-authors/dummybar.1``)."""
    given = Path(recorded)
    paths = [Path(stored)] if stored else []
    paths.append(given)
    if not given.is_absolute():
        paths += [REPO_ROOT / given, folder / given, folder.parent / given]
    parts = [q for q in given.parts if q not in ("/", "..", ".")]
    for i in range(len(parts)):
        shipped = find_mesh(Path(*parts[i:]))
        if shipped is not None:
            paths.append(shipped)
    return _unique([p for p in paths if _is_mesh(p)])


def _dataset_anchors(
    data: Dataset, mesh: TetMesh, mesh_file: Path, stored: str | None
) -> np.ndarray:
    """The anchors of a dataset's configuration on its mesh: the anchor file (found as
    its mesh is) or the predicate."""
    text = data.config.anchors
    given = Path(text)
    files = [Path(stored)] if stored else []
    files.append(given)
    if not given.is_absolute():
        files += [REPO_ROOT / given, data.folder / given, data.folder.parent / given]
    files.append(mesh_file.parent / given.name)  # beside the mesh, as shipped
    for f in files:
        if on_disk(f).is_file():
            return anchors_from_file(f, mesh)
    if stored:
        raise DatasetError(
            f"{data.folder}: the dataset's anchor file {text!r} (recorded as {stored}) is"
            " not found; put it back there"
        )
    try:
        return anchors_where(mesh, text)
    except ParameterError as exc:
        raise DatasetError(f"{data.folder}: the dataset's anchors {text!r}: {exc}") from None


def load_dataset_mesh(dataset: Dataset | Path | str) -> tuple[TetMesh, np.ndarray, str]:
    """The mesh and anchors a finished dataset was generated on, found from any working
    directory.

    The mesh is looked for at the absolute path the manifest records (``mesh_files``),
    then at the configuration's path from the working directory, the source checkout,
    the dataset folder and the folder above it, then as a shipped mesh of the path's
    trailing name (`nnwarp.mesh.shipped.find_mesh`); the first whose mesh and anchors
    have the manifest's checksum is taken. The generated beam (``"beam"``) is made again.

    Parameters
    ----------
    dataset : the dataset, or its folder.

    Returns
    -------
    mesh (named "beam"), anchors (k,) node indices, and the mesh file (or "generated box
    beam 24x4x4").

    Raises
    ------
    DatasetError
        If the mesh (or its anchor file) is found nowhere, or only meshes that differ
        from the one the dataset was generated on; the message names the dataset and
        the mesh path it records.
    """
    data = dataset if isinstance(dataset, Dataset) else Dataset(dataset, verify=False)
    config = data.config
    want = (data.manifest.get("mesh") or {}).get("sha256")
    if config.mesh == "beam":
        mesh, anchors = load_training_mesh(config)
        return mesh, anchors, "generated box beam 24x4x4"
    stored = data.manifest.get("mesh_files") or {}
    candidates = _mesh_candidates(config.mesh, stored.get("mesh"), data.folder)
    if not candidates:
        if stored.get("mesh"):
            where, fix = f" (recorded as {stored['mesh']})", "put the mesh back there"
        else:
            where, fix = "", "run nnwarp from the folder the dataset was generated in"
        raise DatasetError(
            f"{data.folder}: the dataset's mesh {config.mesh!r}{where} is not found (also"
            f" looked from the working directory, the dataset folder and the shipped"
            f" meshes); {fix}"
        )
    for path in candidates:
        mesh = read_mesh(path, name="beam")
        anchors = _dataset_anchors(data, mesh, path, stored.get("anchors"))
        if want is None or _mesh_checksum(mesh, anchors) == want:
            return mesh, anchors, str(path)
    raise DatasetError(
        f"{data.folder}: the dataset's mesh {config.mesh!r} with anchors"
        f" {config.anchors!r} differs from the one it was generated on (checksum"
        f" {str(want)[:12]}...): found {', '.join(map(str, candidates))}, but not that"
        " mesh; put the original mesh back there"
    )


def field_specs(config: GenerationConfig, mesh: TetMesh, anchors: np.ndarray) -> list[FieldSpec]:
    """The configuration's force fields, drawn from its seed."""
    rng = np.random.default_rng([config.seed, 0])
    away = away_from_anchors(mesh.X, anchors) if config.directions == "tension" else None
    return sample_fields(
        config.n_fields,
        rng,
        mesh.X[anchors].mean(axis=0),
        config.poisson_range,
        config.circular_fraction,
        config.directions,
        away,
    )


def shard_task(payload: dict) -> dict[str, np.ndarray]:
    """Generate one shard from plain data (runs in any process or Dask worker).

    Parameters
    ----------
    payload : {"X": (n,3), "tets": (m,4), "anchors": (k,), "fields": [(index, spec
        dict)], "pose": PoseConfig dict}.

    Returns
    -------
    The shard's arrays (see `nnwarp.data.dataset`), and per field ``field_poses`` (its
    number of poses) and ``field_stops`` (why its ramp ended, `FieldPoses.stop_reason`),
    which the shard's JSON records and its `.npz` does not.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        mesh = TetMesh(payload["X"], payload["tets"], name="training")
        anchors = np.asarray(payload["anchors"])
        frame = WarpFrame(mesh, anchors)
        config = PoseConfig(**payload["pose"])
        parts: dict[str, list[np.ndarray]] = {
            k: []
            for k in (
                "features",
                "targets",
                "field",
                "pose",
                "node",
                "pose_field",
                "pose_index",
                "pose_magnitude",
                "pose_newton_iterations",
            )
        }
        counts, stops = [], []
        for index, spec in payload["fields"]:
            fp = field_poses(mesh, anchors, FieldSpec(**spec), config, frame)
            counts.append(fp.n_poses)
            stops.append(fp.stop_reason)
            parts["features"].append(fp.features)
            parts["targets"].append(fp.targets)
            parts["field"].append(np.full(len(fp.pose), index, dtype=np.int32))
            parts["pose"].append(fp.pose)
            parts["node"].append(fp.node)
            parts["pose_field"].append(np.full(fp.n_poses, index, dtype=np.int32))
            parts["pose_index"].append(np.arange(fp.n_poses, dtype=np.int32))
            parts["pose_magnitude"].append(fp.magnitudes)
            parts["pose_newton_iterations"].append(fp.newton_iterations)
    arrays = {k: np.concatenate(v) for k, v in parts.items()}
    return {**arrays, "field_poses": np.array(counts), "field_stops": np.array(stops)}


def _versions() -> dict[str, str]:
    out = {}
    for pkg in ("nnwarp", "numpy", "scipy", "scikit-sparse"):
        try:
            out[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            out[pkg] = "absent"
    return out


def _mesh_checksum(mesh: TetMesh, anchors: np.ndarray) -> str:
    return sha256_bytes(
        mesh.X.tobytes() + mesh.tets.tobytes() + np.asarray(anchors, np.int64).tobytes()
    )


def _resume_record(config: GenerationConfig, checksum: str) -> dict:
    """What ``config.json`` holds: the configuration and the checksum of the mesh and
    anchors it names (a path alone would not notice the file changing)."""
    return {"config": config.as_dict(), "mesh_sha256": checksum}


def _check_resume(path: Path, config: GenerationConfig, checksum: str) -> None:
    """Refuse to resume into a folder made from another configuration or mesh.

    A folder with a configuration but no shard and no manifest (a run that failed or
    was stopped before its first shard) holds nothing to keep, and is started afresh.
    """
    import json

    folder = path.parent
    if not any(folder.glob("shard_*")) and not (folder / "manifest.json").exists():
        return
    try:
        old = json.loads(path.read_bytes())
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{path}: cannot read the dataset's configuration ({exc})") from None
    if not isinstance(old, dict) or "mesh_sha256" not in old:
        raise DatasetError(
            f"{path}: no mesh checksum (a dataset folder of an older nnwarp, or not one);"
            " its shards cannot be checked against the mesh: choose a new --out folder"
        )
    now = json.loads(canonical_json(config.as_dict()))
    if old.get("config") != now:
        before = old.get("config") if isinstance(old.get("config"), dict) else {}
        keys = sorted(k for k in set(before) | set(now) if before.get(k) != now.get(k))
        shown = ", ".join(f"{k} {before.get(k)!r} there, {now.get(k)!r} now" for k in keys[:4])
        raise DatasetError(
            f"{folder} holds a dataset of another configuration ({shown}); choose a new"
            " --out folder, or give the folder's settings to resume it"
        )
    if old["mesh_sha256"] != checksum:
        raise DatasetError(
            f"{folder} holds shards of another mesh: mesh {config.mesh!r} with anchors"
            f" {config.anchors!r} has checksum {checksum[:12]}... now, but"
            f" {str(old['mesh_sha256'])[:12]}... when the folder was started (the file"
            " changed?); choose a new --out folder, or delete this one to start afresh"
        )


def _shard_done(folder: Path, index: int) -> bool:
    shard = folder / f"shard_{index:05d}.npz"
    side = folder / f"shard_{index:05d}.json"
    if not (shard.is_file() and side.is_file()):
        return False
    try:
        import json

        info = json.loads(side.read_text())
    except ValueError:
        return False
    return info.get("sha256") == sha256_file(shard)


PARENT_POLL_S = 0.5
"""How often a pool worker checks that the process that started it is alive."""

_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _die_with_parent(parent: int) -> None:
    """Pool worker initializer: die when the parent process does, ignore Ctrl-C.

    Parameters
    ----------
    parent : process id of the process that made the pool.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL))
        except (OSError, AttributeError):  # pragma: no cover - no prctl: the watchdog stays
            pass
    if os.getppid() != parent:  # the parent died before prctl took effect
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()


def _kill_pool(pool: ProcessPoolExecutor) -> None:
    """Kill a pool's workers now and drop its queued tasks (no waiting for them)."""
    # The worker handles are private; Python 3.14's ProcessPoolExecutor.kill_workers
    # does the same.
    procs = list((getattr(pool, "_processes", None) or {}).values())
    for proc in procs:
        if proc.is_alive():
            proc.kill()
    for proc in procs:
        proc.join(timeout=5)
    pool.shutdown(wait=False, cancel_futures=True)


def _connect_dask(address: str):  # noqa: ANN202 - a distributed.Client
    """A Dask client of the scheduler at ``address``; a clear error when it cannot connect."""
    try:
        from distributed import Client
    except ImportError:
        raise DatasetError(
            "--dask-scheduler needs the 'distributed' package (pip install distributed)"
        ) from None
    try:
        return Client(address, timeout="10s")
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        raise DatasetError(
            f"--dask-scheduler {address!r}: cannot connect to a Dask scheduler there"
            f" ({type(exc).__name__}: {exc}); give an address like tcp://HOST:8786"
        ) from None


SALVAGE_TIMEOUT_S = 30.0
"""How long a stopping run waits for a finished Dask result to be fetched from its worker."""


class _WorkerFailed(Exception):
    """A shard task that failed where it ran (a worker died, or the task raised)."""

    def __init__(self, shard: int, cause: BaseException) -> None:
        super().__init__(shard, cause)
        self.shard = shard
        self.cause = cause


def _worker_error(failed: _WorkerFailed, payloads: dict[int, dict], kept: int) -> DatasetError:
    """The one-line error of a failed shard task: the shard, its fields and the cause."""
    cause = failed.cause
    name = type(cause).__name__
    if isinstance(cause, BrokenProcessPool):
        why = f"a process of the pool died ({name}; killed, e.g. out of memory?)"
    elif name == "KilledWorker":  # distributed's, when every worker that ran it died
        why = f"the Dask workers that ran it died ({name}; killed, e.g. out of memory?)"
    else:
        why = " ".join(f"{name}: {cause}".split())  # a remote traceback's lines, on one
    fields = [index for index, _ in payloads[failed.shard]["fields"]]
    return DatasetError(
        f"shard {failed.shard} (fields {fields}) failed on a worker: {why}; the finished"
        f" shards are kept ({kept} from this run), run the command again to resume"
    )


def _result(fut, shard: int) -> dict[str, np.ndarray]:  # noqa: ANN001 - either future
    """A finished task's arrays; a task that failed where it ran is a `_WorkerFailed`."""
    try:
        return fut.result()
    except Exception as exc:
        raise _WorkerFailed(shard, exc) from exc


def _finished_well(fut) -> bool:  # noqa: ANN001 - either future
    """Whether a concurrent.futures or Dask future holds a result (not an error)."""
    if not fut.done() or fut.cancelled():
        return False
    status = getattr(fut, "status", None)  # a Dask future's
    return status == "finished" if status is not None else fut.exception() is None


def _consume(
    futures: dict,
    completed: Iterable,
    payloads: dict[int, dict],
    finished: Callable[[int, dict[str, np.ndarray]], None],
) -> None:
    """Pass each future's result (shard index ``futures[fut]``) to ``finished`` as
    ``completed`` (concurrent.futures' or Dask's ``as_completed``) yields it.

    When a task fails or the run is interrupted, the other futures that have finished
    well are passed first (so a resumed run does not compute them again); a failed task
    is then raised as a `DatasetError`.
    """
    kept: set = set()
    try:
        for fut in completed:
            finished(futures[fut], _result(fut, futures[fut]))
            kept.add(fut)
    except BaseException as exc:
        for fut, i in futures.items():
            if fut not in kept and _finished_well(fut):
                try:
                    arrays = fut.result(timeout=SALVAGE_TIMEOUT_S)
                except Exception:  # (not fetched from its worker: resuming computes it)
                    continue
                finished(i, arrays)
                kept.add(fut)
        if isinstance(exc, _WorkerFailed):
            raise _worker_error(exc, payloads, len(kept)) from exc.cause
        raise


def _run_tasks(
    payloads: dict[int, dict],
    workers: int,
    dask_scheduler: str | None,
    finished: Callable[[int, dict[str, np.ndarray]], None],
) -> None:
    """Run every payload's `shard_task`, calling ``finished(index, arrays)`` in this
    process for each result as it arrives.

    When a task fails or the run is interrupted, the results that have arrived are
    passed to ``finished`` before it stops; a failed task (a worker died, or the task
    raised) is a `DatasetError` that names its shard, fields and cause.
    """
    if dask_scheduler:
        from distributed import as_completed as dask_completed

        with _connect_dask(dask_scheduler) as client:
            futures = {client.submit(shard_task, p, pure=False): i for i, p in payloads.items()}
            _consume(futures, dask_completed(list(futures)), payloads, finished)
    elif workers > 1:
        pool = ProcessPoolExecutor(
            max_workers=workers,
            mp_context=get_context("spawn"),
            initializer=_die_with_parent,
            initargs=(os.getpid(),),
        )
        futures = {pool.submit(shard_task, p): i for i, p in payloads.items()}
        try:
            _consume(futures, as_completed(futures), payloads, finished)
        except BaseException:
            _kill_pool(pool)  # stop the rest now
            raise
        pool.shutdown()
    else:
        for i, p in payloads.items():
            finished(i, shard_task(p))


def generate_dataset(
    config: GenerationConfig,
    out: Path | str,
    workers: int = 1,
    dask_scheduler: str | None = None,
    progress: bool = True,
) -> dict:
    """Generate (or resume) a dataset folder and return its manifest.

    Parameters
    ----------
    config : what to generate.
    out : dataset folder; an existing folder must hold the same configuration.
    workers : local processes, >= 1 (1 runs in this process).
    dask_scheduler : address of a Dask scheduler (e.g. "tcp://10.0.0.5:8786"); when
        given, tasks run on that cluster instead of local processes.
    progress : show a progress bar with ETA.
    """
    from tqdm import tqdm

    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ParameterError(f"--workers must be a positive number of processes, got {workers!r}")
    # Everything is checked before the folder is touched: a bad option leaves nothing
    # behind that would refuse the next run (the configuration checks itself when made).
    check_output_folder(out, "--out")
    if config.n_fields < 2 and config.val_fraction > 0:
        warnings.warn(
            f"--poses {config.poses} with --steps {config.pose.steps} is 1 force field:"
            " the dataset gets no validation split, and `nnwarp train` refuses it; give"
            f" --poses {2 * config.pose.steps} or more for one",
            stacklevel=2,
        )
    mesh, anchors = load_training_mesh(config)
    checksum = _mesh_checksum(mesh, anchors)
    specs = field_specs(config, mesh, anchors)
    folder = prepare_output_folder(out, "--out")
    cfg_path = folder / "config.json"
    if cfg_path.exists():
        _check_resume(cfg_path, config, checksum)
    elif any(folder.glob("shard_*")) or (folder / "manifest.json").exists():
        # (its shards were taken as this run's whatever their configuration: a copy
        # without config.json resumed under --seed 4 kept seed 3's poses, unsaid)
        raise DatasetError(
            f"{folder} holds shards but no config.json, so they cannot be checked against"
            " this configuration; choose a new --out folder, or delete the shards to start"
            " afresh"
        )
    atomic_write_bytes(cfg_path, canonical_json(_resume_record(config, checksum)))
    for stale in stale_temporaries(folder, DATASET_FILES):  # half-written by a killed run
        stale.unlink(missing_ok=True)

    k = config.fields_per_shard
    n_shards = math.ceil(len(specs) / k)
    groups = {s: list(range(s * k, min(len(specs), (s + 1) * k))) for s in range(n_shards)}
    todo = [s for s in range(n_shards) if not _shard_done(folder, s)]
    payloads = {
        s: {
            "X": np.asarray(mesh.X),
            "tets": np.asarray(mesh.tets),
            "anchors": anchors,
            "fields": [(i, specs[i].as_dict()) for i in groups[s]],
            "pose": config.pose.as_dict(),
        }
        for s in todo
    }
    total_fields = sum(len(groups[s]) for s in todo)
    t0 = time.perf_counter()
    with tqdm(total=total_fields, unit="field", disable=not progress, desc="poses") as bar:

        def finished(s: int, arrays: dict[str, np.ndarray]) -> None:
            data = encode_shard(arrays)
            atomic_write_bytes(folder / f"shard_{s:05d}.npz", data)
            info = {
                "file": f"shard_{s:05d}.npz",
                "sha256": sha256_bytes(data),
                "fields": groups[s],
                "n_pairs": int(len(arrays["features"])),
                "n_poses": int(len(arrays["pose_field"])),
                "field_poses": [int(n) for n in arrays["field_poses"]],
                "field_stops": [str(r) for r in arrays["field_stops"]],
            }
            write_json_atomic(folder / f"shard_{s:05d}.json", info)
            bar.update(len(groups[s]))

        _run_tasks(payloads, workers, dask_scheduler, finished)
    seconds = time.perf_counter() - t0

    import json

    shards = [json.loads((folder / f"shard_{s:05d}.json").read_text()) for s in range(n_shards)]
    manifest = {
        "format_version": FORMAT_VERSION,
        "config": config.as_dict(),
        "mesh": {
            "nodes": mesh.n_nodes,
            "tets": mesh.n_tets,
            "anchors": int(len(anchors)),
            "sha256": checksum,
        },
        "mesh_files": mesh_files(config),
        "versions": _versions(),
        "fields": [s.as_dict() for s in specs],
        "splits": split_fields(len(specs), config.seed, config.val_fraction, config.test_fraction),
        "shards": shards,
        "totals": {
            "poses": sum(s["n_poses"] for s in shards),
            "pairs": sum(s["n_pairs"] for s in shards),
        },
    }
    manifest = json.loads(canonical_json(manifest))  # as read back: lists, not tuples
    write_json_atomic(folder / "manifest.json", manifest)
    # Timing is kept out of the manifest, so resumed and uninterrupted runs agree.
    write_json_atomic(
        folder / "timing.json", {"seconds_this_run": seconds, "shards_this_run": len(todo)}
    )
    return manifest

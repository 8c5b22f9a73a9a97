"""A shard task that fails on a worker (it raises, or its process dies) is one clear
error naming the shard, its fields and the cause, and the finished shards are kept."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

import nnwarp.data.runner as runner
from nnwarp.errors import DatasetError


class _DieWhenUnpickled:
    """A payload value that ends the worker process that unpickles it (as an OOM kill)."""

    def __reduce__(self) -> tuple:
        return os._exit, (9,)


def test_a_pool_task_that_raises_is_one_error_naming_shard_fields_and_cause() -> None:
    """It was a raw traceback of the worker's exception (here KeyError: 'X')."""
    payloads = {0: {"fields": [(0, {}), (1, {})]}, 1: {"fields": [(2, {})]}}  # no "X"
    with pytest.raises(DatasetError) as err:
        runner._run_tasks(payloads, 2, None, lambda i, arrays: None)
    message = str(err.value)
    assert "failed on a worker: KeyError: 'X'" in message
    assert "shard 0 (fields [0, 1])" in message or "shard 1 (fields [2])" in message
    assert "the finished shards are kept (0 from this run), run the command again" in message
    assert "\n" not in message


def test_a_pool_worker_that_dies_is_one_error_saying_a_process_died() -> None:
    """It was a raw traceback ending in BrokenProcessPool: A process in the process pool
    was terminated abruptly while the future was running or pending."""
    payloads = {1: {"fields": [(2, {})], "X": _DieWhenUnpickled()}}
    with pytest.raises(
        DatasetError,
        match=r"shard 1 \(fields \[2\]\) failed on a worker: a"
        r" process of the pool died \(BrokenProcessPool; killed",
    ):
        runner._run_tasks(payloads, 2, None, lambda i, arrays: None)


def _slow_task(payload: dict) -> dict[str, np.ndarray]:
    """Shard 0 returns at once, shard 1 fails at 0.3 s, shard 2 returns at 0.8 s."""
    index = payload["fields"][0][0]
    if index == 1:
        time.sleep(0.3)
        raise RuntimeError("simulated failure\ninside the worker")
    time.sleep(0.8 * (index == 2))
    return {"index": np.array([index])}


def test_a_dask_task_that_fails_keeps_the_shards_finished_before_it(monkeypatch) -> None:
    """Dask raised the worker's RuntimeError raw, and shard 2, finished while shard 0
    was being written, was dropped (computed again on resume)."""
    distributed = pytest.importorskip("distributed")
    monkeypatch.setattr(runner, "shard_task", _slow_task)  # the workers are threads here
    written: list[int] = []

    def finished(i: int, arrays: dict[str, np.ndarray]) -> None:
        assert arrays["index"][0] == i
        written.append(i)
        time.sleep(2.0 * (i == 0))  # shards 1 and 2 end meanwhile

    payloads = {i: {"fields": [(i, {})]} for i in range(3)}
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=3, processes=False, dashboard_address=None
    ) as cluster:
        with pytest.raises(DatasetError) as err:
            runner._run_tasks(payloads, 1, cluster.scheduler_address, finished)
    assert sorted(written) == [0, 2]
    assert str(err.value) == (
        "shard 1 (fields [1]) failed on a worker: RuntimeError: simulated failure inside"
        " the worker; the finished shards are kept (2 from this run), run the command"
        " again to resume"
    )

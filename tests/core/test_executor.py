"""The local executor: one pool of spawned workers for every batch until it is closed."""

from __future__ import annotations

import os
import time
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

import pytest

from workbench.core.executor import LocalExecutor


def _pid(task: int, shared: Any = None) -> dict[str, Any]:
    return {"task": task, "pid": os.getpid(), "shared": shared}


def _die(task: int) -> dict[str, Any]:
    if task == 1:
        os._exit(3)  # a worker lost mid-batch (out of memory, killed)
    return {"task": task, "pid": os.getpid()}


def _mark(task: tuple[str, int]) -> dict[str, Any]:
    folder, i = task
    time.sleep(0.05)
    (Path(folder) / str(i)).touch()
    return {"task": i}


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_batches_share_one_pool_until_close() -> None:
    with LocalExecutor(2) as ex:
        first = list(ex.map_unordered(_pid, [0, 1, 2, 3]))
        second = list(ex.map_unordered(_pid, [4, 5, 6], shared="s"))
        pids = {r["pid"] for r in first + second}
        assert sorted(r["task"] for r in first) == [0, 1, 2, 3]
        assert sorted(r["task"] for r in second) == [4, 5, 6] and {r["shared"] for r in second} == {"s"}
        assert os.getpid() not in pids and len(pids) <= 2  # the same two workers served both batches
        assert {r["pid"] for r in second} <= {r["pid"] for r in first}
    assert not any(_alive(p) for p in pids)  # closed with the block: no worker outlives it
    # one worker, or one task: the calling process, no pool
    assert [r["pid"] for r in LocalExecutor(1).map_unordered(_pid, [0, 1])] == [os.getpid()] * 2
    assert [r["pid"] for r in LocalExecutor(2).map_unordered(_pid, [0])] == [os.getpid()]


def test_a_lost_worker_fails_its_batch_and_the_next_batch_gets_a_fresh_pool() -> None:
    with LocalExecutor(2) as ex:
        with pytest.raises(BrokenProcessPool):
            list(ex.map_unordered(_die, [0, 1, 2, 3]))
        again = list(ex.map_unordered(_pid, [7, 8]))
    assert sorted(r["task"] for r in again) == [7, 8]


def test_a_caller_that_stops_early_leaves_no_queued_work(tmp_path: Path) -> None:
    with LocalExecutor(2) as ex:
        it = ex.map_unordered(_mark, [(str(tmp_path), i) for i in range(40)])
        next(it)
        it.close()  # the rest are cancelled, not run behind the next batch
        assert sorted(r["task"] for r in ex.map_unordered(_mark, [(str(tmp_path), 100), (str(tmp_path), 101)])) == [
            100,
            101,
        ]
    ran = [p for p in tmp_path.iterdir() if int(p.name) < 40]
    assert 1 <= len(ran) <= 8  # those running or already handed to a worker when the caller stopped

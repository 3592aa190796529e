"""One executor interface for sweeps and batch ingest: a local process pool, or a Ray cluster.

Tasks are top-level functions of one picklable argument that return a dict; results arrive in
completion order. Each task must be idempotent (write its output atomically, skip finished work),
so that a killed batch resumes where it stopped.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any, Protocol, TypeVar

from workbench.core.errors import WorkbenchError

T = TypeVar("T")


class Executor(Protocol):
    def map_unordered(self, fn: Callable[[Any], dict[str, Any]], tasks: list[Any]) -> Iterator[dict[str, Any]]: ...


class LocalExecutor:
    """A process pool (or the calling process, for one worker).

    Workers are spawned, not forked: a fork of a process whose polars or torch thread pools are
    running can deadlock in the child (seen here: a data set read that never returned).
    """

    def __init__(self, workers: int) -> None:
        self.workers = max(1, workers)

    def map_unordered(self, fn: Callable[[Any], dict[str, Any]], tasks: list[Any]) -> Iterator[dict[str, Any]]:
        if self.workers == 1 or len(tasks) <= 1:
            for t in tasks:
                yield fn(t)
            return
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=min(self.workers, len(tasks)), mp_context=ctx) as pool:
            futures = [pool.submit(fn, t) for t in tasks]
            for fut in as_completed(futures):
                yield fut.result()


class RayExecutor:
    """The same tasks on a Ray cluster (``address``), or on a local Ray started here."""

    def __init__(self, workers: int, address: str | None = None) -> None:
        try:
            import ray  # noqa: PLC0415 - optional extra
        except ImportError as err:
            raise WorkbenchError("--executor ray needs the 'ray' extra: pip install 'tracked-workbench[ray]'") from err
        self.ray = ray
        if not ray.is_initialized():
            root = str(Path(__file__).resolve().parents[2])
            env = {"env_vars": {"PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")])}}
            if address:
                ray.init(address=address, runtime_env=env, log_to_driver=False)
            else:
                ray.init(num_cpus=max(1, workers), runtime_env=env, log_to_driver=False, include_dashboard=False)

    def map_unordered(self, fn: Callable[[Any], dict[str, Any]], tasks: list[Any]) -> Iterator[dict[str, Any]]:
        remote = self.ray.remote(fn)
        pending = [remote.remote(t) for t in tasks]
        while pending:
            done, pending = self.ray.wait(pending, num_returns=1)
            yield self.ray.get(done[0])


def make_executor(kind: str, workers: int, address: str | None = None) -> Executor:
    if kind == "local":
        return LocalExecutor(workers)
    if kind == "ray":
        return RayExecutor(workers, address)
    raise WorkbenchError(f"unknown executor {kind!r}; use local or ray")

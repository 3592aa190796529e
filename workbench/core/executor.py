"""One executor interface for sweeps, batch ingest and evaluations: a local process pool, or a Ray
cluster that shares no disk with the driver.

Tasks are top-level functions of one picklable argument that return a dict; results arrive in
completion order. Tasks carry what they need (source bytes, checkpoint bytes) and return what
they made (MCAP bytes): the driver alone writes into the campaign, atomically, so a worker never
needs the driver's disk and a campaign never holds a partial run.

Ray: the project travels to the workers in ``runtime_env`` (its working directory, without the
virtual environment and the campaigns), never through a PYTHONPATH of the driver's checkout.
Without ``--address`` a fresh local Ray starts here (``address="local"``: a cluster left running
on this machine is not joined by accident); with it, that cluster is joined. A task whose worker
dies (a node lost, out of memory) is retried up to ``RETRIES`` times; then its result is a
``Failed`` dict with the reason, and the batch goes on.
"""

from __future__ import annotations

import multiprocessing
import signal
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any, Protocol, TypeVar

from workbench.core.errors import WorkbenchError

T = TypeVar("T")
RETRIES = 3
# What a worker does not need of the project (and what would be too big to ship).
EXCLUDES = [
    ".venv",
    ".git",
    "demo_out",
    "camp",
    "**/__pycache__",
    "*.mcap",
    "*.rrd",
    "*.parquet",
    "**/.mypy_cache",
    "**/.ruff_cache",
]


def failed(index: int, reason: str) -> dict[str, Any]:
    """The result of a task that could not be done (after its retries)."""
    return {"_failed": True, "_index": index, "error": reason}


class Executor(Protocol):
    def map_unordered(
        self, fn: Callable[..., dict[str, Any]], tasks: list[Any], shared: Any = None
    ) -> Iterator[dict[str, Any]]: ...

    def close(self) -> None: ...

    def __enter__(self) -> Executor: ...

    def __exit__(self, *exc: object) -> None: ...


def _with_shared(job: tuple[Callable[..., dict[str, Any]], Any, Any]) -> dict[str, Any]:
    fn, task, shared = job
    return fn(task, shared)


def _worker_signals() -> None:
    """A pool worker ignores Ctrl-C: the driver handles it and stops the workers."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class LocalExecutor:
    """A process pool (or the calling process, for one worker).

    Workers are spawned, not forked: a fork of a process whose polars or torch thread pools are
    running can deadlock in the child (seen here: a data set read that never returned). The pool
    starts at the first batch and serves every later one until ``close`` (or the end of a
    ``with`` block): a spawned worker pays the imports (torch, pybullet: 2-4 s here) once, not
    once per batch, which DAgger's rollouts and selections between trainings would otherwise pay
    every round.
    """

    def __init__(self, workers: int) -> None:
        self.workers = max(1, workers)
        self._pool: ProcessPoolExecutor | None = None

    def map_unordered(
        self, fn: Callable[..., dict[str, Any]], tasks: list[Any], shared: Any = None
    ) -> Iterator[dict[str, Any]]:
        """``fn(task)`` for every task (``fn(task, shared)`` when ``shared`` is given)."""
        if self.workers == 1 or len(tasks) <= 1:
            for t in tasks:
                yield fn(t) if shared is None else fn(t, shared)
            return
        if self._pool is None:
            self._pool = ProcessPoolExecutor(
                max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"), initializer=_worker_signals
            )
        pool = self._pool
        if shared is None:
            futures = [pool.submit(fn, t) for t in tasks]
        else:
            futures = [pool.submit(_with_shared, (fn, t, shared)) for t in tasks]
        try:
            pending = set(futures)
            while pending:
                # a bounded wait: Ctrl-C reaches this thread within a second even where a native
                # library's thread took the signal (its handler runs at the next bytecode)
                done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                for fut in done:
                    yield fut.result()
        except BrokenProcessPool:
            self.close()  # a worker died: the next batch starts a fresh pool
            raise
        except KeyboardInterrupt:
            self.terminate()  # Ctrl-C: the workers stop now, not after their tasks
            raise
        finally:
            for fut in futures:  # a caller that stops early leaves no queued work behind
                fut.cancel()

    def terminate(self) -> None:
        """Stop every worker at once (an interrupt); the next batch starts a fresh pool."""
        pool, self._pool = self._pool, None
        if pool is None:
            return
        procs = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)  # first: no queued task is handed out again
        for proc in procs:
            proc.terminate()
        for proc in procs:
            proc.join(timeout=10)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __enter__(self) -> LocalExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class RayExecutor:
    """The same tasks on a Ray cluster (``address``), or on a fresh local Ray started here."""

    def __init__(self, workers: int, address: str | None = None, retries: int = RETRIES) -> None:
        try:
            import ray  # noqa: PLC0415 - optional extra
        except ImportError as err:
            raise WorkbenchError(
                " ray needs the 'ray' extra: pip install 'tracked-workbench[ray]'", param="executor"
            ) from err
        self.ray = ray
        self.retries = retries
        if not ray.is_initialized():
            root = str(Path(__file__).resolve().parents[2])
            env = {"working_dir": root, "excludes": EXCLUDES, "env_vars": {"PYTHONNOUSERSITE": "1"}}
            try:
                if address:
                    ray.init(address=address, runtime_env=env, log_to_driver=False)
                else:
                    ray.init(
                        address="local",
                        num_cpus=max(1, workers),
                        runtime_env=env,
                        log_to_driver=False,
                        include_dashboard=False,
                    )
            except (ConnectionError, ValueError, RuntimeError) as err:
                where = f"the Ray cluster at {address}" if address else "a local Ray"
                if isinstance(err, getattr(ray.exceptions, "AuthenticationError", ())):  # Ray 2.52 and later
                    raise WorkbenchError(
                        f" ray: {where} refused this driver's token: copy the head's "
                        "~/.ray/auth_token here or set RAY_AUTH_TOKEN to it (docs/scale.md)",
                        param="executor",
                    ) from None
                raise WorkbenchError(
                    f" ray: cannot start or join {where} ({str(err).splitlines()[0][:160]})", param="executor"
                ) from None

    def map_unordered(
        self, fn: Callable[..., dict[str, Any]], tasks: list[Any], shared: Any = None
    ) -> Iterator[dict[str, Any]]:
        """As ``LocalExecutor``; ``shared`` goes to the object store once, not once per task."""
        remote = self.ray.remote(max_retries=self.retries, retry_exceptions=False)(fn)
        if shared is None:
            refs = {remote.remote(t): i for i, t in enumerate(tasks)}
        else:
            ref = self.ray.put(shared)
            refs = {remote.remote(t, ref): i for i, t in enumerate(tasks)}
        pending = list(refs)
        while pending:
            done, pending = self.ray.wait(pending, num_returns=1)
            try:
                yield self.ray.get(done[0])
            except self.ray.exceptions.RayTaskError as err:  # the task itself raised: a bug or bad input
                raise err.as_instanceof_cause() from None
            except self.ray.exceptions.RayError as err:  # the worker died, after the retries
                yield failed(
                    refs[done[0]],
                    f"{type(err).__name__} after {self.retries} retries: {str(err).splitlines()[0][:200]}",
                )

    def close(self) -> None:
        """Nothing to release: the Ray session stays for the driver's later batches."""

    def __enter__(self) -> RayExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def make_executor(kind: str, workers: int, address: str | None = None) -> Executor:
    if kind == "local":
        return LocalExecutor(workers)
    if kind == "ray":
        return RayExecutor(workers, address)
    raise WorkbenchError(f"unknown executor {kind!r}; use local or ray")

"""Scale-out: a fresh local Ray sweeps the bytes of a local sweep; a Ray cluster whose worker
node cannot see the driver's disk runs a sweep and an ingest; every run arrives in the driver's
campaign, sound, byte-identical to a local run, and a killed worker costs a retry, not a run.
Every Ray test lives in this file, so that a parallel run (one file per xdist worker) never
starts two Ray clusters at once."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

ray = pytest.importorskip("ray", reason="the optional 'ray' extra is not installed")

from workbench.core.config import Config  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
RAY = Path(sys.executable).with_name("ray")


def _can_unshare() -> bool:
    if os.geteuid() != 0 or shutil.which("unshare") is None or not RAY.exists():
        return False
    return subprocess.run(["unshare", "-m", "true"], capture_output=True, check=False).returncode == 0


needs_unshare = pytest.mark.skipif(not _can_unshare(), reason="needs root and unshare -m (a private mount namespace)")


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_ray_executor_runs_the_same_tasks(tmp_path: Path, config: Config) -> None:
    """A fresh local Ray (first in this file: before the cluster below exists) gives the bytes of a
    local sweep."""
    from sims.sweep import sweep  # noqa: PLC0415

    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)  # a fresh local Ray
    try:
        rows = sweep(
            "paper-500",
            tmp_path / "ray",
            config,
            backend="kinematic",
            workers=2,
            limit=3,
            executor="ray",
            progress=False,
        ).rows
        local = sweep(
            "paper-500", tmp_path / "local", config, backend="kinematic", workers=1, limit=3, progress=False
        ).rows
    finally:
        ray.shutdown()
    strip = [{k: v for k, v in r.items() if k not in ("path", "skipped")} for r in rows]
    assert strip == [{k: v for k, v in r.items() if k not in ("path", "skipped")} for r in local]
    for r in rows:
        assert Path(r["path"]).read_bytes() == (tmp_path / "local" / "runs" / Path(r["path"]).name).read_bytes()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    """A head with no CPUs here, and a worker node in a mount namespace where the driver's
    campaign folder is an empty tmpfs."""
    hidden = tmp_path_factory.mktemp("driver")
    port = _port()
    temp = f"/tmp/rt{os.getpid()}"
    # Every node and the driver share the session's RAY_AUTH_TOKEN (tests/conftest.py), as a
    # cluster of Ray 2.61 or later must (docs/scale.md).
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    subprocess.run(
        [
            str(RAY),
            "start",
            "--head",
            "--num-cpus=0",
            f"--port={port}",
            "--include-dashboard=false",
            f"--temp-dir={temp}",
            "--disable-usage-stats",
        ],
        check=True,
        capture_output=True,
        env=env,
    )
    worker = subprocess.Popen(
        [
            "unshare",
            "-m",
            "--propagation",
            "private",
            "sh",
            "-c",
            f"mount -t tmpfs tmpfs {hidden} && exec {RAY} start --address=127.0.0.1:{port} --num-cpus=2 --block",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    address = f"127.0.0.1:{port}"
    ray.init(address=address, log_to_driver=False)
    try:
        for _ in range(120):
            if ray.cluster_resources().get("CPU", 0) >= 2:
                break
            time.sleep(0.5)
        else:
            pytest.fail("the worker node never joined")
        ray.shutdown()
        yield {"address": address, "hidden": hidden, "node_pid": worker.pid}
    finally:
        if ray.is_initialized():
            ray.shutdown()
        worker.terminate()
        subprocess.run([str(RAY), "stop", "--force"], capture_output=True, check=False)
        shutil.rmtree(temp, ignore_errors=True)


@needs_unshare
def test_a_sweep_and_an_ingest_on_workers_that_share_no_disk(cluster: dict, tmp_path: Path) -> None:
    from ingest.runner import ingest  # noqa: PLC0415
    from sims.sweep import sweep  # noqa: PLC0415
    from workbench.core import catalog  # noqa: PLC0415
    from workbench.core.doctor import doctor  # noqa: PLC0415

    camp = cluster["hidden"] / "camp"
    cfg = Config()
    try:
        res = sweep(
            "paper-500",
            camp,
            cfg,
            backend="kinematic",
            workers=2,
            limit=4,
            executor="ray",
            address=cluster["address"],
            progress=False,
        )
        rows, seen = res.rows, res.workers_seen
        ing = ingest(
            [str(ROOT / "sample_logs" / "field-1"), str(ROOT / "sample_logs" / "field-2")],
            camp,
            executor="ray",
            address=cluster["address"],
            progress=False,
        )
    finally:
        ray.shutdown()
    assert len(rows) == 4 and all(r["outcome"] != "failed" for r in rows)
    assert seen and not any(w["saw_campaign"] for w in seen)  # the workers could not see it
    assert not any(w["code"].startswith(str(ROOT)) for w in seen)  # the code came by runtime_env
    assert [r.status for r in ing] == ["ingested", "ingested"]
    files = sorted((camp / "runs").glob("*.mcap"))
    assert len(files) == 6 and all(doctor(f).ok for f in files)
    cat = catalog.read(camp)
    assert sorted(cat["run_id"].to_list()) == sorted(f.stem for f in files)
    local = sweep("paper-500", tmp_path / "local", cfg, backend="kinematic", workers=1, limit=4, progress=False).rows
    for r in local:
        assert Path(r["path"]).read_bytes() == (camp / "runs" / Path(r["path"]).name).read_bytes()
    assert ing[0].reports[0]["source_file"] != "" and "rt" not in ing[0].reports[0]["source_file"]


@needs_unshare
def test_workers_write_a_uri_campaign_the_driver_keeps_the_catalogue(cluster: dict, tmp_path: Path) -> None:
    """A campaign on a share both nodes mount (file://): the runs go from the worker straight to
    it, the driver writes only the catalogue, and the bytes equal a local sweep's."""
    from sims.sweep import sweep  # noqa: PLC0415
    from workbench.core import catalog  # noqa: PLC0415
    from workbench.core.doctor import doctor  # noqa: PLC0415

    share = tmp_path / "share" / "camp"
    uri = share.as_uri()
    try:
        rows = sweep(
            "paper-500",
            uri,
            Config(),
            backend="kinematic",
            workers=2,
            limit=4,
            executor="ray",
            address=cluster["address"],
            progress=False,
        ).rows
    finally:
        ray.shutdown()
    assert len(rows) == 4 and all(r["outcome"] != "failed" and r["path"].startswith(uri) for r in rows)
    files = sorted((share / "runs").glob("*.mcap"))
    assert len(files) == 4 and all(doctor(f).ok for f in files) and not list(share.rglob("*.tmp"))
    assert sorted(catalog.read(uri)["run_id"].to_list()) == [f.stem for f in files]
    local = sweep(
        "paper-500", tmp_path / "local", Config(), backend="kinematic", workers=1, limit=4, progress=False
    ).rows
    for r in local:
        assert Path(r["path"]).read_bytes() == (share / "runs" / Path(r["path"]).name).read_bytes()


def _descendants(root: int) -> list[int]:
    """Every process below ``root`` (from /proc), nearest first."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    out, todo = [], [root]
    while todo:
        kids = children.get(todo.pop(0), [])
        out += kids
        todo += kids
    return out


@needs_unshare
def test_a_killed_worker_costs_a_retry_not_a_run(cluster: dict, tmp_path: Path) -> None:
    import threading  # noqa: PLC0415

    from sims.sweep import sweep  # noqa: PLC0415

    killed = []
    done = threading.Event()

    def kill_one() -> None:
        # until the sweep ends: on a loaded machine the first task may start a minute late. Only
        # a task of the worker node is killed (a `pkill -f` matched other processes here too)
        while not done.is_set():
            for pid in _descendants(cluster["node_pid"]):
                try:
                    title = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0]
                except OSError:
                    continue
                if title.startswith(b"ray::simulate_task"):
                    os.kill(pid, signal.SIGKILL)
                    killed.append(time.time())
                    return
            time.sleep(0.05)

    t = threading.Thread(target=kill_one)
    t.start()
    try:
        rows = sweep(
            "paper-500",
            tmp_path / "camp",
            Config(),
            backend="physics",
            workers=2,
            limit=6,
            executor="ray",
            address=cluster["address"],
            progress=False,
        ).rows
    finally:
        done.set()
        ray.shutdown()
        t.join()
    assert killed, "no worker was running a task to kill"
    assert len(rows) == 6 and all(r["outcome"] != "failed" for r in rows)
    assert len(list((tmp_path / "camp" / "runs").glob("*.mcap"))) == 6
    assert not list((tmp_path / "camp").rglob("*.tmp"))

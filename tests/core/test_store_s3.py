"""A campaign on S3 (moto's local S3 server, reached through pyarrow.fs as a real bucket would
be): a sweep writes it, the reading tools take it as it is, ingest writes into it, writers at
once lose no row of its catalogue."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from sims.sweep import sweep
from workbench.core import catalog
from workbench.core.config import Config
from workbench.core.doctor import doctor

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def s3() -> Iterator[dict[str, str]]:
    """A bucket on a local S3 server; the environment that points boto3 and pyarrow at it."""
    server = pytest.importorskip("moto.server")
    boto3 = pytest.importorskip("boto3")
    srv = server.ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    srv.start()
    host, port = srv.get_host_and_port()
    env = {
        "AWS_ACCESS_KEY_ID": "testing",
        "AWS_SECRET_ACCESS_KEY": "testing",
        "AWS_DEFAULT_REGION": "us-east-1",
        "AWS_ENDPOINT_URL": f"http://{host}:{port}",
    }
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    boto3.client("s3", endpoint_url=env["AWS_ENDPOINT_URL"]).create_bucket(Bucket="camps")
    try:
        yield env
    finally:
        srv.stop()
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def test_a_campaign_on_s3_is_swept_read_ingested_and_written_at_once(s3: dict[str, str], tmp_path: Path) -> None:
    uri = "s3://camps/day1"
    rows = sweep("paper-500", uri, Config(), backend="kinematic", workers=1, limit=3, progress=False).rows
    assert [r["path"].startswith(uri + "/runs/") for r in rows] == [True] * 3
    assert sorted(catalog.read(uri)["run_id"].to_list()) == sorted(r["run_id"] for r in rows)
    env = {**os.environ, **s3, "WORKBENCH_CACHE": str(tmp_path / "cache")}
    wb = [sys.executable, "-m", "workbench.cli"]

    def cli(*argv: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([*wb, *argv], capture_output=True, text=True, check=False, env=env, timeout=300)

    first = sorted(r["path"] for r in rows)[0]
    doc = cli("doctor", first, "--json")
    assert doc.returncode == 0 and json.loads(doc.stdout)["path"] == first, doc.stderr
    peaks = cli("analyze", "peaks", uri, "--json")
    assert peaks.returncode == 0 and len(json.loads(peaks.stdout)["runs"]) == 3, peaks.stderr
    ing = cli("ingest", str(ROOT / "sample_logs" / "field-1"), "--campaign", uri, "--json")
    assert ing.returncode == 0, ing.stderr
    assert json.loads(ing.stdout)["runs"][0]["output"] == f"{uri}/runs/field-1-rig.mcap"
    assert doctor(f"{uri}/runs/field-1-rig.mcap").ok
    # eight writers at once (threads of two drivers, say): every row kept
    with ThreadPoolExecutor(8) as pool:
        list(
            pool.map(
                lambda k: catalog.merge(
                    uri, [{"run_id": f"w{k}-{i}", "source": "sim", "outcome": "success"} for i in range(3)]
                ),
                range(8),
            )
        )
    got = catalog.read(uri)
    assert got.height == 3 + 1 + 24
    pulled = catalog.pull(uri, tmp_path / "here", progress=False)
    assert (pulled.copied, len(pulled.problems)) == (4, 24)  # the 24 rows name no run file

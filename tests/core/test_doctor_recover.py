"""doctor finds every kind of damage; recover saves every sound message, values intact."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from workbench.core.doctor import doctor, recover
from workbench.core.errors import LogFileError
from workbench.core.logfile import LogReader, LogWriter


@pytest.fixture(scope="module")
def big(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, np.ndarray]]:
    """Two interleaved topics over many chunks, with values that identify each message."""
    p = tmp_path_factory.mktemp("doc") / "big.mcap"
    t = np.arange(6000, dtype=np.int64) * 10_000_000 + 5
    with LogWriter(p, chunk_size=32 * 1024) as w:
        w.write_columns("/imu", t, {"header.stamp": t, "linear_acceleration.x": np.arange(t.size, dtype=np.float64)})
        w.write_columns("/sonar/c", t[::5], {"header.stamp": t[::5], "range": np.arange(t.size // 5, dtype=np.float32)})
        w.add_metadata("run", {"run_id": "big"})
        w.add_attachment("scenario.json", b'{"a": 1}')
    return p, {"/imu": t, "/sonar/c": t[::5]}


def test_sound_file_is_ok(big: tuple[Path, dict[str, np.ndarray]]) -> None:
    rep = doctor(big[0])
    assert rep.ok, rep.problems
    assert rep.chunks > 10
    counts = {tp.topic: tp.count for tp in rep.topics}
    assert counts == {"/imu": 6000, "/sonar/c": 1200}
    rates = {tp.topic: round(tp.rate_hz) for tp in rep.topics}
    assert rates == {"/imu": 100, "/sonar/c": 20}
    assert rep.verdict.endswith("59.99 s")


def test_gaps_and_disorder_are_reported(tmp_path: Path) -> None:
    t = np.concatenate([np.arange(100), np.arange(200, 300)]).astype(np.int64) * 10_000_000
    p = tmp_path / "gap.mcap"
    with LogWriter(p) as w:
        w.write_columns("/imu", t, {})
    rep = doctor(p)
    assert rep.ok and rep.topics[0].gaps == 1
    assert rep.topics[0].max_gap_s == pytest.approx(1.01)


@pytest.mark.parametrize("frac", [0.02, 0.1, 0.25, 0.4, 0.5, 0.63, 0.77, 0.9, 0.97, 0.999])
def test_truncation_is_found_and_recovered(
    big: tuple[Path, dict[str, np.ndarray]], tmp_path: Path, frac: float
) -> None:
    src, times = big
    data = src.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * frac)])
    rep = doctor(cut)
    assert not rep.ok and "truncated" in rep.problems[0]
    with pytest.raises(LogFileError, match="recover"):
        LogReader(cut)
    out = tmp_path / "rec.mcap"
    rr = recover(cut, out)
    assert doctor(out).ok
    with LogReader(out) as r:
        got = {t: r.read_columns(t) for t in r.topics()}
    # What was saved is exactly a prefix of what was written, values included.
    for topic, t in times.items():
        if topic not in got:
            continue
        n = got[topic]["log_time"].size
        assert rr.saved[topic] == n
        assert got[topic]["log_time"].tolist() == t[:n].tolist()
        field = "linear_acceleration.x" if topic == "/imu" else "range"
        assert got[topic][field].tolist() == list(range(n))
    # Nothing that lay in complete chunks before the cut is lost (a chunk holds < 250 imu messages).
    expected_min = int(6000 * frac) - 400
    assert rr.saved.get("/imu", 0) >= expected_min


def test_torn_last_chunk_yields_its_first_blocks(tmp_path: Path) -> None:
    t = np.arange(3000, dtype=np.int64) * 1_000_000
    src = tmp_path / "one.mcap"
    with LogWriter(src, chunk_size=4 << 20) as w:  # everything in one chunk
        noise = np.random.default_rng(0).normal(size=(3000, 3))  # incompressible: the chunk is most of the file
        w.write_columns("/imu", t, {"linear_acceleration.x": noise[:, 0], "angular_velocity.y": noise[:, 1]})
    data = src.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    rr = recover(cut, tmp_path / "rec.mcap")
    assert 500 < rr.saved["/imu"] < 3000
    assert any("torn chunk" in n for n in rr.notes)


def test_every_flipped_bit_is_detected(big: tuple[Path, dict[str, np.ndarray]], tmp_path: Path) -> None:
    data = big[0].read_bytes()
    rng = np.random.default_rng(11)
    positions = [*rng.integers(0, len(data), 40).tolist(), len(data) - 1, len(data) - 20, 0, 9]
    for pos in positions:
        flipped = bytearray(data)
        flipped[pos] ^= 1 << int(rng.integers(0, 8))
        p = tmp_path / "flip.mcap"
        p.write_bytes(bytes(flipped))
        rep = doctor(p)
        assert not rep.ok, f"a flip at byte {pos} went unnoticed"
        if pos >= 8:
            rr = recover(p, tmp_path / "rec.mcap")
            assert doctor(tmp_path / "rec.mcap").ok
            assert rr.saved.get("/imu", 0) >= 6000 - 500


def test_recover_carries_metadata_and_attachments(big: tuple[Path, dict[str, np.ndarray]], tmp_path: Path) -> None:
    out = tmp_path / "copy.mcap"
    rr = recover(big[0], out)
    assert rr.saved == {"/imu": 6000, "/sonar/c": 1200}
    assert rr.lost == {"/imu": 0, "/sonar/c": 0}
    with LogReader(out) as r:
        assert r.metadata()["run"] == {"run_id": "big"}
        assert r.attachments()["scenario.json"] == b'{"a": 1}'


@pytest.mark.parametrize("content", [b"", b"hello world, not mcap"])
def test_recover_refuses_what_is_not_mcap(tmp_path: Path, content: bytes) -> None:
    p = tmp_path / "x.mcap"
    p.write_bytes(content)
    with pytest.raises(LogFileError):
        recover(p, tmp_path / "y.mcap")
    assert not (tmp_path / "y.mcap").exists()
    assert not doctor(p).ok

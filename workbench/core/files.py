"""Small file helpers shared by the stages: content hashes and atomic parquet writes."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any

_DIGESTS: dict[tuple[str, int, int, int], str] = {}


def sha256_of(path: str | Path) -> str:
    """Hex sha256 of a file's bytes, read in 1 MiB blocks (remembered per path, size, mtime, inode)."""
    st = os.stat(path)
    key = (str(Path(path).resolve()), st.st_size, st.st_mtime_ns, st.st_ino)
    if key in _DIGESTS:
        return _DIGESTS[key]
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    digest = h.hexdigest()
    if settled(st):
        if len(_DIGESTS) > 256:
            _DIGESTS.clear()
        _DIGESTS[key] = digest
    return digest


def settled(st: os.stat_result, age_s: float = 2.0) -> bool:
    """Whether a file was last written ``age_s`` ago or more: only then can a later rewrite not
    keep its size, inode and (coarse, per clock tick) modification time, so a memo keyed on them
    is safe."""
    import time  # noqa: PLC0415

    return time.time_ns() - st.st_mtime_ns > age_s * 1e9


def _atomic(path: str | Path, write: Any) -> Path:
    """Call ``write(tmp)`` on a temporary name beside ``path``; rename to ``path`` only on success."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp")
    try:
        write(tmp)
        os.replace(tmp, p)
    finally:
        tmp.unlink(missing_ok=True)
    return p


def write_parquet_atomic(frame: Any, path: str | Path) -> Path:
    """Write a polars frame to ``path`` through a temporary name, renamed only on success."""
    return _atomic(path, frame.write_parquet)


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` through a temporary name, renamed only on success."""
    return _atomic(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary name, renamed only on success."""
    return _atomic(path, lambda tmp: tmp.write_bytes(data))


def sha256_of_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def pack(folder: str | Path, names: tuple[str, ...] | None = None) -> bytes:
    """The files of ``folder`` (all, or those ``names``) as one uncompressed tar, for a worker
    that cannot see this disk."""
    import io  # noqa: PLC0415
    import tarfile  # noqa: PLC0415

    root = Path(folder)
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        for p in sorted(root.rglob("*")):
            rel = p.relative_to(root)
            if p.is_file() and (names is None or str(rel) in names):
                tar.add(p, arcname=str(rel))
    return buf.getvalue()


_UNPACKED: dict[str, Path] = {}


def unpack(data: bytes, dest: str | Path | None = None) -> Path:
    """Files packed by ``pack`` under ``dest`` (a fresh temporary folder by default, reused for
    the same bytes within one process); members that would leave it are refused."""
    import io  # noqa: PLC0415
    import tarfile  # noqa: PLC0415
    import tempfile  # noqa: PLC0415

    key = sha256_of_bytes(data)
    if dest is None and key in _UNPACKED and _UNPACKED[key].exists():
        return _UNPACKED[key]
    root = Path(dest) if dest is not None else Path(tempfile.mkdtemp(prefix="workbench-"))
    root.mkdir(parents=True, exist_ok=True)
    with tarfile.open(fileobj=io.BytesIO(data), mode="r") as tar:
        tar.extractall(root, filter="data")
    if dest is None:
        _UNPACKED[key] = root
    return root

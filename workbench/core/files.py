"""Small file helpers shared by the stages: content hashes and atomic parquet writes."""

from __future__ import annotations

import errno
import hashlib
import io
import os
import shutil
import stat
import tarfile
import tempfile
import time
import tomllib
from collections.abc import Iterator
from contextlib import contextmanager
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
    return time.time_ns() - st.st_mtime_ns > age_s * 1e9


@contextmanager
def atomic_file(path: str | Path) -> Iterator[Path]:
    """The one atomic writer: yields a temporary name beside ``path`` to write; renamed to
    ``path`` when the block ends without an error, removed either way."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp")
    try:
        yield tmp
        os.replace(tmp, p)
    finally:
        tmp.unlink(missing_ok=True)


@contextmanager
def atomic_folder(path: str | Path) -> Iterator[Path]:
    """:func:`atomic_file` for a folder: yields an empty temporary folder beside ``path``; on
    success it replaces ``path`` (an older one is removed), on failure it is removed."""
    out = Path(path)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        yield tmp
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _atomic(path: str | Path, write: Any) -> Path:
    """Call ``write(tmp)`` on a temporary name beside ``path``; rename to ``path`` only on success."""
    with atomic_file(path) as tmp:
        write(tmp)
    return Path(path)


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


def path_problem(path: str | Path, *, folder_ok: bool = False) -> str | None:
    """Why ``path`` is not a file to read (or, with ``folder_ok``, a folder), before any read: a
    NUL byte in the name, a symlink loop, nothing there, a named pipe (a read would wait forever),
    a device or a socket; None when it is a regular file (or folder)."""
    text = os.fspath(path)
    if "\0" in text:
        return "the path holds a NUL byte: no file can have that name"
    try:
        st = os.stat(text)
    except OSError as err:
        if err.errno == errno.ELOOP:
            return "a symlink loop (the link leads back to itself)"
        if err.errno == errno.ENAMETOOLONG:
            return "the path is longer than the system allows"
        if err.errno in (errno.ENOENT, errno.ENOTDIR):
            return "no such file or folder"
        return f"cannot be read ({err.strerror})"
    mode = st.st_mode
    if stat.S_ISREG(mode) or (folder_ok and stat.S_ISDIR(mode)):
        return None
    if stat.S_ISDIR(mode):
        return "is a folder, not a file"
    if stat.S_ISFIFO(mode):
        return "is a named pipe (FIFO), not a file: reading it would wait for a writer; copy the data to a file"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "is a device, not a file"
    if stat.S_ISSOCK(mode):
        return "is a socket, not a file"
    return "is not a regular file"


MAX_TOML_BYTES = 16 << 20  # a configuration, manifest or mapping larger than this is not one


def read_toml(path: str | Path, what: str, error: type[Exception]) -> dict[str, Any]:
    """A TOML file as a table, or one ``error`` naming the file and what is wrong: not a regular
    file, too large, not UTF-8 (with the byte offset), not TOML (with the place), nested too deep."""
    problem = path_problem(path)
    if problem is not None:
        raise error(f"{path}: cannot read the {what}: {problem}")
    try:
        size = os.stat(path).st_size
        if size > MAX_TOML_BYTES:
            raise error(f"{path}: {size} bytes is too large for a {what} (at most {MAX_TOML_BYTES >> 20} MiB)")
        data = Path(path).read_bytes()
    except OSError as err:
        raise error(f"{path}: cannot read the {what} ({err.strerror})") from err
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise error(f"{path}: the {what} is not UTF-8 text (byte {err.start}); save it as UTF-8") from err
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise error(f"{path}: not valid TOML ({err}); fix the syntax at that place") from err
    except RecursionError as err:
        raise error(f"{path}: the {what} nests arrays or tables too deep to read") from err

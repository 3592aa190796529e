"""A campaign on a URI that every node reaches (``file:///shared/camp``, ``s3://bucket/camp``,
``gs://bucket/camp``), through ``pyarrow.fs``.

Workers of a sweep write their runs straight into ``URI/runs/`` and send the driver only the
run's catalogue row and digest; the driver keeps the catalogue (``URI/catalog.d/``: each write
an object of its own, ``catalog.merge``). A write is atomic either way: on a file system (a
shared mount) the bytes go to a temporary name that is renamed on success; on an object store
an object becomes visible only when its upload completes, so it is written under its final key. Every write is read back and its sha256
compared before the run counts.

A local folder stays a plain path (the default); ``workbench campaign pull URI DIR`` copies a
URI campaign into a local folder, checking every run against the catalogue's digest. The tools
that only read (``doctor``, ``analyze``, ``view``) take a URI campaign or run as it is and read
it from such a copy in the cache (``catalog.local_copy``); those that write into a campaign
(``ingest``, ``dataset export``, ``report``) write into that copy and send what they added to
the URI when they succeed (``catalog.staged``).
"""

from __future__ import annotations

import hashlib
import os
import uuid

from workbench.core.errors import WorkbenchError

SCHEMES = ("file", "s3", "gs", "gcs", "hdfs", "abfs", "abfss")
MAX_OBJECT = 4 << 30  # a run or a catalogue larger than 4 GiB is not one of ours


class StoreError(WorkbenchError):
    """A campaign URI that cannot be reached, read or written."""


def is_uri(location: object) -> bool:
    return "://" in str(location)


def local_campaign(campaign: str | os.PathLike[str]) -> str | os.PathLike[str]:
    """``campaign`` when it is a local folder; a URI campaign is refused with what to do (a stage
    that writes into a campaign writes a URI one through its local copy, ``catalog.staged``, as
    the command line does)."""
    if is_uri(campaign):
        raise StoreError(
            f"{campaign}: a URI campaign is written through its local copy: 'with catalog.staged(URI) as DIR' "
            f"and give DIR (the workbench commands do), or copy it with 'workbench campaign pull {campaign} DIR'"
        )
    return campaign


class Store:
    """``uri`` opened once; names inside it are relative (``runs/<id>.mcap``) and never climb out."""

    def __init__(self, uri: str) -> None:
        scheme = uri.split("://", 1)[0].lower()
        if scheme not in SCHEMES:
            raise StoreError(f"{uri}: campaign URIs may be {', '.join(s + '://' for s in SCHEMES)}; or give a folder")
        import pyarrow.fs as pafs  # noqa: PLC0415

        try:
            self.fs, base = pafs.FileSystem.from_uri(uri)
        except (OSError, ValueError, TypeError) as err:  # pyarrow raises ArrowInvalid (a ValueError) or OSError
            raise StoreError(f"{uri}: cannot open the campaign ({str(err).splitlines()[0]})") from None
        self.uri = uri.rstrip("/")
        self.base = base.rstrip("/")
        self.local = isinstance(self.fs, pafs.LocalFileSystem)
        self._pafs = pafs

    def _path(self, name: str) -> str:
        parts = name.replace("\\", "/").split("/")
        if not name or name.startswith("/") or any(p in ("", ".", "..") for p in parts):
            raise StoreError(f"{self.uri}: {name!r} is not a name inside the campaign")
        return f"{self.base}/{name}"

    def url(self, name: str) -> str:
        return f"{self.uri}/{name}"

    def exists(self, name: str) -> bool:
        info = self.fs.get_file_info(self._path(name))
        return bool(info.type == self._pafs.FileType.File)

    def names(self, folder: str) -> list[str]:
        """The names of the files directly inside ``folder`` (relative to the campaign), sorted,
        without those being written."""
        sel = self._pafs.FileSelector(self._path(folder), allow_not_found=True)
        try:
            infos = self.fs.get_file_info(sel)
        except OSError as err:
            raise StoreError(f"{self.url(folder)}: cannot list it ({str(err).splitlines()[0]})") from None
        # a name starting with '.' is a file being written on a shared mount (``put``): not there yet
        return sorted(
            f"{folder}/{i.base_name}"
            for i in infos
            if i.type == self._pafs.FileType.File and not i.base_name.startswith(".")
        )

    def size(self, name: str) -> int:
        return int(self.fs.get_file_info(self._path(name)).size or 0)

    def read(self, name: str) -> bytes:
        path = self._path(name)
        try:
            size = self.size(name)
            if size > MAX_OBJECT:
                raise StoreError(f"{self.url(name)}: {size} bytes, more than the {MAX_OBJECT} a campaign file may hold")
            with self.fs.open_input_stream(path) as f:
                return bytes(f.read())
        except OSError as err:
            raise StoreError(f"{self.url(name)}: cannot read it ({str(err).splitlines()[0]})") from None

    def delete(self, name: str) -> bool:
        """Remove ``name``; False where it was gone already (another process removed it)."""
        try:
            self.fs.delete_file(self._path(name))
        except FileNotFoundError:
            return False
        except OSError as err:
            if not self.exists(name):
                return False
            raise StoreError(f"{self.url(name)}: cannot delete it ({str(err).splitlines()[0]})") from None
        return True

    def put(self, name: str, data: bytes) -> str:
        """Write ``data`` under ``name`` atomically and check it by reading it back; returns its URL."""
        path = self._path(name)
        parent = path.rsplit("/", 1)[0]
        try:
            self.fs.create_dir(parent, recursive=True)
            if self.local:  # a shared mount: temporary name, renamed on success
                tmp = f"{parent}/.{path.rsplit('/', 1)[1]}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp"
                try:
                    with self.fs.open_output_stream(tmp) as f:
                        f.write(data)
                    self.fs.move(tmp, path)
                finally:
                    if self.fs.get_file_info(tmp).type == self._pafs.FileType.File:
                        self.fs.delete_file(tmp)
            else:  # an object store: the object appears only once its upload completes
                with self.fs.open_output_stream(path) as f:
                    f.write(data)
        except OSError as err:
            raise StoreError(f"{self.url(name)}: cannot write it ({str(err).splitlines()[0]})") from None
        if hashlib.sha256(self.read(name)).digest() != hashlib.sha256(data).digest():
            raise StoreError(f"{self.url(name)}: the bytes read back differ from those written")
        return self.url(name)

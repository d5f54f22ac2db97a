"""Where an export goes: a local directory or an object-store prefix (``s3://bucket/prefix``) through fsspec.

A file is published whole or not at all. Locally it is written as ``NAME.partial``, flushed
to disk and renamed; an object store publishes an object only when its upload completes (a
killed multipart upload leaves no object), so there it is written under its own name. An
export writes its index last, so a reader that starts from the index never sees a shard
that was cut short.

S3 credentials and the endpoint come the way s3fs/botocore take them: the usual
``AWS_ACCESS_KEY_ID`` / ``AWS_SECRET_ACCESS_KEY`` variables (or ~/.aws), and for a server of
one's own (MinIO, moto) ``AWS_ENDPOINT_URL=http://host:port``.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

PARTIAL = ".partial"


def is_remote(url: str | Path) -> bool:
    """True for a URL with a protocol other than ``file://``."""
    text = str(url)
    return "://" in text and not text.startswith("file://")


class Destination:
    """A directory (local or remote) that files are published into atomically."""

    def __init__(self, url: str | Path) -> None:
        self.url = str(url).rstrip("/")
        self.remote = is_remote(self.url)
        if self.remote:
            import fsspec

            self.fs: Any = fsspec.core.url_to_fs(self.url)[0]
            self.root = self.fs._strip_protocol(self.url)
        else:
            self.fs = None
            self.root = str(Path(self.url.removeprefix("file://")))
            Path(self.root).mkdir(parents=True, exist_ok=True)

    def path(self, rel: str) -> str:
        return f"{self.root}/{rel}"

    def exists(self, rel: str) -> bool:
        return bool(self.fs.exists(self.path(rel))) if self.remote else Path(self.path(rel)).exists()

    @contextlib.contextmanager
    def publish(self, rel: str) -> Iterator[IO[bytes]]:
        """Write ``rel``: visible under its name only once written completely."""
        if self.remote:
            f = self.fs.open(self.path(rel), "wb")
            try:
                yield f
            except BaseException:
                with contextlib.suppress(Exception):
                    f.discard()  # abort the upload: closing would publish what was written so far
                raise
            f.close()
            return
        final = Path(self.path(rel))
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp = final.with_name(final.name + PARTIAL)
        try:
            with tmp.open("wb") as f:
                yield f
                f.flush()
                os.fsync(f.fileno())
            tmp.replace(final)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise

    def write_bytes(self, rel: str, data: bytes) -> None:
        with self.publish(rel) as f:
            f.write(data)

    def put(self, local: Path, rel: str) -> None:
        """Publish a local file as ``rel``."""
        with local.open("rb") as src, self.publish(rel) as dst:
            while chunk := src.read(1 << 22):
                dst.write(chunk)

    def remove(self, rel: str) -> None:
        """Delete ``rel`` if it exists (an earlier, unfinished export's leftovers)."""
        if self.remote:
            if self.fs.exists(self.path(rel)):
                self.fs.rm(self.path(rel), recursive=True)
        else:
            p = Path(self.path(rel))
            if p.is_dir():
                import shutil

                shutil.rmtree(p)
            else:
                p.unlink(missing_ok=True)


def open_read(url: str) -> IO[bytes]:
    """A binary stream of a local path or an fsspec URL."""
    if not is_remote(url):
        return Path(url.removeprefix("file://")).open("rb")
    import fsspec

    stream: IO[bytes] = fsspec.open(url, "rb").open()
    return stream


def read_text(url: str) -> str:
    with open_read(url) as f:
        return f.read().decode()

"""Content digests of input files, for provenance (design.json records each
recording's SHA-256, and the impression study checks it) and for the sweep's
case ids (a case is the same case only while its inputs' bytes are)."""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path


def file_sha256(path: str | Path) -> str | None:
    """The file's SHA-256 (hex), or None if it cannot be read. Each version
    of a file (path, modification time, size) is read once: a sweep records
    the same recordings for every case."""
    try:
        st = Path(path).stat()
    except OSError:
        return None
    return _sha256_of(str(path), st.st_mtime_ns, st.st_size)


@functools.lru_cache(maxsize=256)
def _sha256_of(path: str, mtime_ns: int, size: int) -> str | None:
    return read_sha256(path)


def read_sha256(path: str | Path) -> str | None:
    """The SHA-256 (hex) of the file's bytes as they are now, read in chunks
    (recordings can be large), or None if it is not a readable regular file
    (a FIFO would block)."""
    try:
        if not Path(path).is_file():
            return None
        with open(path, "rb") as f:
            return hashlib.file_digest(f, "sha256").hexdigest()
    except OSError:
        return None

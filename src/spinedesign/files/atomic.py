"""Atomic writing of one file: it is rendered beside its target and moved
onto it with ``os.replace``, so no reader ever sees half of it. Failures
raise OutputError with one line naming the file. (A set of outputs is one
transaction: :mod:`spinedesign.files.transaction`.)"""

from __future__ import annotations

import os
import re
import tempfile
from collections.abc import Callable
from pathlib import Path

from spinedesign.errors import OutputError


def new_file_mode(path: Path) -> int:
    """Permission bits for an output: those of the file it replaces, else 0666 less the umask."""
    try:
        return path.stat().st_mode & 0o777
    except OSError:
        return 0o666 & ~current_umask()


def current_umask() -> int:
    """The process's umask (reading it means setting it, so it is set back at once)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _cannot(path: Path, exc: OSError) -> OutputError:
    return OutputError(re.sub(r"\s+", " ", f"{path}: cannot be written ({exc.strerror or exc})").strip())


def atomic_write(path: str | os.PathLike, render: Callable[[str], None]) -> Path:
    """Call ``render(tmp)`` on a temporary file beside ``path`` (same suffix),
    then move it onto ``path``. The temporary file is removed on any failure."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise OutputError(f"{path}: folder {folder} does not exist")
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{path.name}.tmp-", suffix=path.suffix)
        os.close(fd)
    except OSError as exc:
        raise _cannot(path, exc) from None
    try:
        render(tmp)
        os.chmod(tmp, new_file_mode(path))  # mkstemp makes 0600 files
        os.replace(tmp, path)
    except OSError as exc:
        _remove(tmp)
        raise _cannot(path, exc) from None
    except BaseException:
        _remove(tmp)
        raise
    return path


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically, flushed to disk."""
    def render(tmp: str) -> None:
        with open(tmp, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
    return atomic_write(path, render)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8, newlines as given) to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def _remove(tmp: str) -> None:
    try:
        os.unlink(tmp)
    except OSError:
        pass

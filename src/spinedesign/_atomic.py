"""Atomic writing, shared by every output: a file is rendered beside its
target and moved onto it with ``os.replace``, so no reader ever sees half of
it; a folder of outputs is rendered in a scratch folder and moved in name by
name. Failures raise OutputError with one line naming the file."""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path

from .errors import OutputError


def new_file_mode(path: Path) -> int:
    """Permission bits for an output: those of the file it replaces, else 0666 less the umask."""
    try:
        return path.stat().st_mode & 0o777
    except OSError:
        mask = os.umask(0)
        os.umask(mask)
        return 0o666 & ~mask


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


def claim_outputs(out: Path, names: Iterable[str], force: bool) -> None:
    """Fail before any work if ``out`` is not a folder, or if an output
    exists and ``force`` is not set (the message names it and --force)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: exists and is not a folder")
    if not force:
        for name in names:
            if (out / name).exists():
                raise OutputError(f"{out / name}: exists; use --force to overwrite")


def scratch_folder(out: Path, tag: str) -> Path:
    """A fresh hidden folder inside ``out`` to render outputs into."""
    return Path(tempfile.mkdtemp(prefix=f".spinedesign-{tag}-", dir=out))


def move_into(scratch: Path, out: Path, names: Iterable[str]) -> list[Path]:
    """Move each rendered file or folder ``scratch/name`` onto ``out/name``
    with ``os.replace``; an existing folder is swapped out first."""
    written = []
    for name in names:
        target = out / name
        if target.is_dir():
            old = scratch_folder(out, "old")
            os.replace(target, old / name)
            os.replace(scratch / name, target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(scratch / name, target)
        written.append(target)
    return written

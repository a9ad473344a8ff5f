"""Reading input files safely: regular files only, never more than a stated
size, and messages that quote at most a short excerpt of what a file holds."""

from __future__ import annotations

import os
import stat
from pathlib import Path

from spinedesign.errors import DataError, one_line

#: Characters of a file's text that a message may quote (see :func:`excerpt`).
EXCERPT_CHARS = 24

_FILE_KINDS = ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
               (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))



def excerpt(text: object, limit: int = EXCERPT_CHARS) -> str:
    """A token of a file's text for an error message: quoted, at most
    ``limit`` characters (then "..."), non-printable characters escaped.

    Every message that quotes what a file holds goes through this, so that
    no message echoes more of a file than the offending token's start.
    """
    text = str(text)
    cut = len(text) > limit
    shown = repr(text[:limit])
    return shown + "..." if cut else shown


def size_text(n_bytes: int) -> str:
    """A byte count as "2 GiB", "16 MiB", "3.5 KiB"."""
    size = float(n_bytes)
    for unit in ("bytes", "KiB", "MiB", "GiB"):
        if size < 1024 or unit == "GiB":
            return f"{size:.3g} {unit}" if unit != "bytes" else f"{n_bytes} bytes"
        size /= 1024
    return f"{n_bytes} bytes"  # pragma: no cover


def check_regular_file(path: str | os.PathLike, what: str, max_bytes: int,
                       error: type[Exception] = DataError) -> int:
    """Refuse, by name, anything but a readable regular file of at most ``max_bytes``.

    Only ``os.stat`` is used (the file is never opened), so a FIFO cannot
    block and a device (``/dev/zero``) cannot be read without end.

    Parameters
    ----------
    path : str or os.PathLike
        The file.
    what : str
        What the file is, for messages ("file", "problem file", "catalogue
        file", ...): ``"<path>: no such <what>"``.
    max_bytes : int
        Largest size accepted.
    error : type
        The :class:`~spinedesign.errors.SpineDesignError` subclass to raise.

    Returns
    -------
    int
        The file's size in bytes.
    """
    p = Path(path)
    try:
        info = os.stat(p)
    except FileNotFoundError:
        raise error(one_line(f"{p}: no such {what}")) from None
    except NotADirectoryError:
        raise error(one_line(f"{p}: no such {what} (a part of the path is not a folder)")) from None
    except OSError as exc:
        raise error(one_line(f"{p}: cannot be read ({exc.strerror or exc})")) from None
    if not stat.S_ISREG(info.st_mode):
        kind = next((name for test, name in _FILE_KINDS if test(info.st_mode)), "not a file")
        raise error(one_line(f"{p}: not a regular file ({kind})"))
    if not os.access(p, os.R_OK):
        raise error(one_line(f"{p}: cannot be read (permission denied)"))
    if info.st_size > max_bytes:
        raise error(one_line(f"{p}: is {size_text(info.st_size)}, more than the {size_text(max_bytes)} "
                              f"a {what} may be"))
    return int(info.st_size)


def read_bounded(path: str | os.PathLike, what: str, max_bytes: int,
                 error: type[Exception] = DataError) -> bytes:
    """The bytes of a regular file (see :func:`check_regular_file`), reading at
    most ``max_bytes`` even if the file grows meanwhile (or, like the files
    of /proc, states a size of 0)."""
    check_regular_file(path, what, max_bytes, error)
    try:
        with open(path, "rb") as handle:
            data = handle.read(max_bytes + 1)
    except OSError as exc:
        raise error(one_line(f"{path}: cannot be read ({exc.strerror or exc})")) from None
    if len(data) > max_bytes:
        raise error(one_line(f"{path}: is more than the {size_text(max_bytes)} a {what} may be"))
    return data

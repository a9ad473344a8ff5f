"""One transaction per command: a folder of outputs is one consistent set.

Every command that writes renders all of its outputs into one scratch folder
and then swaps them in as a whole. Readers of the output folder see either
the previous set, untouched, or the new one, complete; never a mix, and
nothing of the new set when the command fails or is interrupted.

How the swap works
------------------
*Swap mode* (the default): the scratch folder is a sibling of the output
folder. Entries in the output folder that the command does not replace (a
user's own files, the other commands' outputs) are carried into the scratch
folder as hard links (no copy: the same files), then the two folders are
exchanged in one ``renameat2(RENAME_EXCHANGE)`` system call (Linux 3.15+),
or, when the output folder does not exist yet, the scratch folder is renamed
onto it. Either is a single atomic step.

*In-folder mode* (the fallback): when the output folder is the current
folder or contains it (swapping it would leave the user's shell in a deleted
folder), when it is a mount point, when its parent is not writable, when
hard links or the exchange are not supported, the scratch folder is made
inside the output folder and its files are moved in one by one after a
journal naming every move is written. A run killed during those moves
leaves the journal; the next run on that folder completes the moves before
it does anything else, so the set becomes the new one, complete.

Ownership
---------
Each output folder holds a manifest (``.spinedesign-manifest.json``) of the
files the tool wrote there. ``--force`` replaces only those; a file at an
output's path that the tool did not write is never replaced (one line asks to
move it away), and a user's file anywhere else in the folder (also inside
``trajectories/``) is kept. A folder without a manifest (written before
manifests existed, or copied without it) owns nothing: a file there at an
output's path is refused, with ``--force`` too.

Journals
--------
A journal is read from the output folder, which may have been shared or
downloaded: every path it names must be a plain relative path that stays
inside the folder (no absolute path, no ``..``, no symlink on the way out),
and its scratch folders must be the tool's own. A journal that breaks this is
refused in one line and left where it is for the user to inspect.

Scratch folders carry the writing process's id; the next run removes every
one whose process is gone (killed with ``kill -9``, a power cut).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import json
import logging
import os
import shutil
import stat
import tempfile
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path, PurePosixPath

from spinedesign import interrupt
from spinedesign.files.atomic import current_umask
from spinedesign.errors import OutputError

log = logging.getLogger(__name__)

MANIFEST = ".spinedesign-manifest.json"
JOURNAL = ".spinedesign-journal.json"
TAG = "spinedesign"


# --------------------------------------------------------------------------- #
# System calls
# --------------------------------------------------------------------------- #
_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _libc():
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    except OSError:
        return None


_LIBC = _libc()


def exchange(a: Path, b: Path) -> bool:
    """Swap the paths ``a`` and ``b`` atomically; False where the system or
    the file system cannot (then nothing happened)."""
    fn = getattr(_LIBC, "renameat2", None) if _LIBC is not None else None
    if fn is None:
        return False
    rc = fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    if rc == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EXDEV, errno.ENOTSUP, errno.EPERM):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False  # an old-style scratch folder, without the writer's id
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@contextmanager
def _folder_lock(folder: Path) -> Iterator[None]:
    """An exclusive lock on ``folder`` (flock on the folder itself, so no lock
    file is left behind): runs writing beside each other take turns at
    cleaning up and committing."""
    try:
        import fcntl
    except ImportError:  # not POSIX: runs are not serialised
        yield
        return
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def _fsync_tree(root: Path) -> None:
    """Flush every file and folder below ``root`` to disk, so that after a
    power cut the swapped-in set is there whole, not as empty files."""
    for here, dirs, files in os.walk(root):
        for name in files:
            path = Path(here) / name
            if path.is_symlink():
                continue
            fd = os.open(path, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        _fsync_dir(Path(here))


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


# --------------------------------------------------------------------------- #
# Scratch folders, manifests, journals
# --------------------------------------------------------------------------- #
def _scratch_prefix(out: Path, in_folder: bool) -> str:
    return f".{TAG}-" if in_folder else f".{out.name}.{TAG}-"


def _scratch_pid(name: str, prefix: str) -> int | None:
    """The writer's process id in a scratch folder's name, None for a name
    that is not a scratch folder of ours (or from before ids were added)."""
    if not name.startswith(prefix):
        return None
    parts = name[len(prefix):].split("-")
    if len(parts) >= 3 and parts[1].isdigit():
        return int(parts[1])
    return -1  # an old-style scratch folder (no id): its writer is long gone


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        try:
            path.unlink()
        except FileNotFoundError:
            pass


def read_manifest(folder: Path) -> set[str] | None:
    """The files (relative POSIX paths) that the tool wrote in ``folder``, or
    None when the folder has no manifest."""
    try:
        data = json.loads((folder / MANIFEST).read_text(encoding="utf-8"))
        return {str(p) for p in data["files"]}
    except FileNotFoundError:
        return None
    except (OSError, ValueError, KeyError, TypeError):
        log.warning("%s: unreadable manifest; the tool owns none of the folder's files", folder / MANIFEST)
        return None


def _write_json(path: Path, data: dict) -> None:
    """Write a manifest or journal atomically. Not :func:`._atomic.atomic_write_text`:
    this temporary file's name starts with the tool's prefix, so that one
    left by a killed run is removed by :func:`recover`."""
    tmp = path.with_name(path.name + f".tmp-{os.getpid()}")
    with open(tmp, "w", encoding="utf-8") as handle:
        handle.write(json.dumps(data, indent=1, sort_keys=True) + "\n")
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(tmp, path)


def _files_under(root: Path) -> list[str]:
    """Every file and symlink below ``root``, relative POSIX paths, sorted."""
    found = []
    for here, dirs, files in os.walk(root):
        rel = Path(here).relative_to(root)
        for name in files + [d for d in dirs if (Path(here) / d).is_symlink()]:
            found.append((rel / name).as_posix())
    return sorted(found)


def _top(rel: str) -> str:
    return PurePosixPath(rel).parts[0]


def recover(out: Path) -> None:
    """Finish or clean up what an interrupted run left at ``out``: complete an
    in-folder commit whose journal survives; remove scratch folders whose
    writer is gone. Called (under the folder lock) before every transaction."""
    parent = out.parent
    prefix = _scratch_prefix(out, in_folder=False)
    if parent.is_dir():
        for entry in parent.iterdir():
            pid = _scratch_pid(entry.name, prefix)
            if pid is not None and not _pid_alive(pid):
                _remove(entry)
    if not out.is_dir() or out.is_symlink():
        return
    if (out / JOURNAL).exists():
        _replay(out)
    inner = _scratch_prefix(out, in_folder=True)
    for entry in out.iterdir():
        pid = _scratch_pid(entry.name, inner)
        if pid is not None and entry.name != JOURNAL and entry.name != MANIFEST and not _pid_alive(pid):
            _remove(entry)


def _replay(out: Path) -> None:
    """Carry out (again) the moves of an in-folder commit's journal; each move
    is idempotent, so a replay after any interruption ends in the new set.
    OutputError, and nothing moved, if the journal names a path outside
    ``out`` (:func:`_checked_journal`)."""
    try:
        journal = json.loads((out / JOURNAL).read_text(encoding="utf-8"))
        new, old = journal["new"], journal["old"]
        remove, add, files = list(journal["remove"]), list(journal["add"]), list(journal["files"])
    except (OSError, ValueError, KeyError, TypeError, RecursionError):
        log.warning("%s: unreadable journal of an interrupted run; removed", out / JOURNAL)
        (out / JOURNAL).unlink(missing_ok=True)
        return
    new, old = _checked_journal(out, new, old, remove + add + files)
    added = set(add)
    for rel in remove:  # the removals all precede the additions
        target = out / rel
        if (target.exists() or target.is_symlink()) and (rel not in added or (new / rel).exists()):
            (old / rel).parent.mkdir(parents=True, exist_ok=True)
            os.replace(target, old / rel)
    for rel in add:
        if (new / rel).exists() or (new / rel).is_symlink():
            (out / rel).parent.mkdir(parents=True, exist_ok=True)
            os.replace(new / rel, out / rel)
    _write_json(out / MANIFEST, {"tool": TAG, "files": files})
    (out / JOURNAL).unlink(missing_ok=True)
    _fsync_dir(out)
    _remove(new)
    _remove(old)
    _prune_empty(out, {os.path.dirname(r) for r in remove})


def _checked_journal(out: Path, new: object, old: object, paths: list) -> tuple[Path, Path]:
    """The journal's scratch folders, after checking that every path it
    names stays inside ``out``. OutputError naming the first path that does
    not (the journal is left for the user to inspect)."""
    journal = out / JOURNAL
    for name in (new, old):
        if not (isinstance(name, str) and name.startswith(f".{TAG}-") and _plain_relative(name)
                and "/" not in name):
            raise _journal_error(journal, name, "is not one of the tool's scratch folders")
    root = out.resolve()
    for rel in paths:
        if not (isinstance(rel, str) and _plain_relative(rel)):
            raise _journal_error(journal, rel, "is not a plain relative path")
        for base in (out, out / new, out / old):
            if not _stays_inside(base / rel, root):
                raise _journal_error(journal, rel, f"leads outside {out}")
    return out / new, out / old


def _plain_relative(rel: str) -> bool:
    """A relative POSIX path of plain names: not empty, not absolute, no
    ``.`` or ``..`` part, no NUL or backslash."""
    parts = rel.split("/")
    return bool(rel) and "\0" not in rel and "\\" not in rel and not rel.startswith("/") \
        and all(part not in ("", ".", "..") for part in parts)


def _stays_inside(path: Path, root: Path) -> bool:
    """Whether ``path``'s folder, every symlink on the way resolved, lies in
    ``root`` (the entry itself may be a symlink: it is moved, not followed)."""
    try:
        real = path.parent.resolve()
    except (OSError, RuntimeError):  # a symlink loop
        return False
    return real == root or root in real.parents


def _journal_error(journal: Path, entry: object, what: str) -> OutputError:
    shown = repr(entry)[:80]
    return OutputError(f"{journal}: names {shown}, which {what}; nothing was replayed (inspect the journal, "
                       "then remove it)")


def _prune_empty(out: Path, folders: Iterable[str]) -> None:
    for rel in sorted(folders, key=len, reverse=True):
        if rel:
            try:
                (out / rel).rmdir()
            except OSError:
                pass


# --------------------------------------------------------------------------- #
# The transaction
# --------------------------------------------------------------------------- #
class OutputSet:
    """Write one set of outputs into ``out`` as one transaction.

    Use as a context manager: render every output into :attr:`scratch`, then
    call :meth:`commit`. Leaving the block without a commit (an error, an
    interrupt) removes the scratch folder and leaves ``out`` as it was.

    Parameters
    ----------
    out : Path
        The output folder (created with its parents when missing).
    names : sequence of str
        The top-level files and folders this command writes. Existing ones
        are an error unless ``force``; in a folder (``trajectories``) only the
        files the command writes count.
    force : bool
        Replace the tool's own existing outputs.
    replace_set : bool
        The command writes a whole new set: the tool's old files that it does
        not write again are dropped (``optimize``). Otherwise they are kept
        (``export urdf`` replaces robot.urdf in an optimize folder).
    """

    def __init__(self, out: Path | str, names: Sequence[str], force: bool = False,
                 replace_set: bool = False) -> None:
        self.shown = Path(out)
        self.out = Path(os.path.abspath(out))
        if self.out.is_symlink() and self.out.is_dir():
            self.out = self.out.resolve()
        self.names = tuple(names)
        self.force = force
        self.replace_set = replace_set
        self.committed = False
        self.scratch: Path
        self._in_folder = False
        self._begin()

    # -- opening --------------------------------------------------------------
    def _begin(self) -> None:
        out = self.out
        if out.exists() and not out.is_dir():
            raise OutputError(f"{self.shown}: exists and is not a folder")
        if out.is_dir() and not os.access(out, os.W_OK | os.X_OK):
            raise OutputError(f"{self.shown}: cannot be written (permission denied)")
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"{self.shown}: cannot create its folder ({exc.strerror or exc})") from None
        try:
            with _folder_lock(out.parent):
                recover(out)
                self._check_existing(self._owned())
                self._in_folder = self._needs_in_folder()
                self.scratch = self._make_scratch()
        except OSError as exc:
            raise OutputError(f"{self.shown}: cannot be written ({exc.strerror or exc})") from None

    def _needs_in_folder(self) -> bool:
        out, cwd = self.out, Path.cwd().resolve()
        if out.exists():
            real = out.resolve()
            if real == cwd or real in cwd.parents or os.path.ismount(real):
                return True
        return not os.access(out.parent, os.W_OK | os.X_OK)

    def _make_scratch(self) -> Path:
        if self._in_folder:
            folder, prefix = self.out, _scratch_prefix(self.out, in_folder=True)
            try:
                self.out.mkdir(exist_ok=True)
            except OSError as exc:
                raise OutputError(f"{self.shown}: cannot be created ({exc.strerror or exc})") from None
        else:
            folder, prefix = self.out.parent, _scratch_prefix(self.out, in_folder=False)
        try:
            return Path(tempfile.mkdtemp(prefix=f"{prefix}new-{os.getpid()}-", dir=folder))
        except OSError as exc:
            raise OutputError(f"{self.shown}: cannot be written ({exc.strerror or exc})") from None

    def _owned(self) -> set[str] | None:
        """The tool's files in ``out`` (None: no manifest, a legacy folder)."""
        return read_manifest(self.out) if self.out.is_dir() else set()

    def _is_owned(self, rel: str, owned: set[str] | None) -> bool:
        return owned is not None and rel in owned

    def _check_existing(self, owned: set[str] | None) -> None:
        """Before any work: an existing output file is an error unless it is
        the tool's own and ``force`` is set. In an output folder
        (``trajectories``) only the tool's files count here; a user's file
        there is kept, and refused only if this run writes a file of its
        name (:meth:`_check_written`)."""
        for name in self.names:
            path = self.out / name
            if path.is_dir() and not path.is_symlink():
                ours = [f"{name}/{r}" for r in _files_under(path) if self._is_owned(f"{name}/{r}", owned)]
                if ours and not self.force:
                    raise OutputError(f"{self.shown / ours[0]}: exists; use output.force to overwrite",
                                      settings=("output.force",))
            elif path.exists() or path.is_symlink():
                self._check_clash(name, owned)

    def _check_written(self, owned: set[str] | None, written: set[str]) -> None:
        """At the commit: every file written that exists already must be the
        tool's, and ``force`` set."""
        for rel in sorted(written):
            if (self.out / rel).exists() or (self.out / rel).is_symlink():
                self._check_clash(rel, owned)

    def _check_clash(self, rel: str, owned: set[str] | None) -> None:
        if not self._is_owned(rel, owned):
            why = "" if owned is not None else f" (the folder has no {MANIFEST})"
            raise OutputError(f"{self.shown / rel}: exists and was not written by spinedesign{why}; move it away")
        if not self.force:
            raise OutputError(f"{self.shown / rel}: exists; use output.force to overwrite", settings=("output.force",))

    # -- committing -----------------------------------------------------------
    def commit(self) -> list[Path]:
        """Swap the rendered outputs in as one set; returns their paths in
        ``out`` (top-level names, in the order given)."""
        written = set(_files_under(self.scratch))
        _fsync_tree(self.scratch)
        with interrupt.deferred():  # a signal during the swap takes effect after it
            with _folder_lock(self.out.parent):
                owned = self._owned()
                self._check_written(owned, written)
                keep = self._kept(owned, written)
                manifest = sorted(written | {r for r in keep if owned is not None and r in owned})
                if self._in_folder or not self._swap(keep, manifest):
                    self._in_folder = True
                    self._commit_in_folder(keep, manifest)
            self.committed = True
        return [self.shown / name for name in self.names if (self.out / name).exists()]

    def _kept(self, owned: set[str] | None, written: set[str]) -> list[str]:
        """Files now in ``out`` that stay: everything but what this run
        replaces, the tool's old files it drops, and the tool's bookkeeping."""
        if not self.out.is_dir():
            return []
        keep = []
        for rel in _files_under(self.out):
            top = _top(rel)
            if top.startswith(f".{TAG}-") or rel in written:
                continue
            if self._is_owned(rel, owned) and (self.replace_set or top in self.names):
                continue
            keep.append(rel)
        return keep

    def _swap(self, keep: list[str], manifest: list[str]) -> bool:
        """Swap mode; False (and nothing changed in ``out``) where the file
        system cannot hard-link or exchange."""
        try:
            for rel in keep:
                source, target = self.out / rel, self.scratch / rel
                target.parent.mkdir(parents=True, exist_ok=True)
                if source.is_symlink():
                    os.symlink(os.readlink(source), target)
                else:
                    os.link(source, target, follow_symlinks=False)
            self._copy_folder_modes()
            _write_json(self.scratch / MANIFEST, {"tool": TAG, "files": manifest})
            _fsync_dir(self.scratch)  # the files themselves were flushed before the lock
            if self.out.exists():
                if not exchange(self.scratch, self.out):
                    raise OSError(errno.ENOTSUP, "the folder cannot be exchanged")
            else:
                os.rename(self.scratch, self.out)
            self.committed = True
        except OSError as exc:
            if exc.errno not in (errno.EXDEV, errno.EMLINK, errno.ENOTSUP, errno.EPERM, errno.EACCES):
                raise OutputError(f"{self.shown}: cannot be written ({exc.strerror or exc})") from None
            log.info("%s: cannot swap the folder (%s); moving the files in one by one", self.shown, exc)
            self._strip_carried(keep)
            return False
        _fsync_dir(self.out.parent)
        self._rescue_late_files(keep)
        _remove(self.scratch)  # after the exchange it holds the previous set
        return True

    def _rescue_late_files(self, keep: list[str]) -> None:
        """A user's file that appeared in ``out`` after the carry-over is now
        in the swapped-out folder: move it into the new set's folder."""
        if not self.scratch.is_dir():
            return
        owned = read_manifest(self.scratch)
        carried = set(keep)
        for rel in _files_under(self.scratch):
            if rel in carried or _top(rel).startswith(f".{TAG}-") or self._is_owned(rel, owned):
                continue
            target = self.out / rel
            if not target.exists():
                target.parent.mkdir(parents=True, exist_ok=True)
                os.replace(self.scratch / rel, target)

    def _strip_carried(self, keep: list[str]) -> None:
        """Undo a partial carry-over before falling back to in-folder mode."""
        for rel in keep:
            _remove(self.scratch / rel)
        (self.scratch / MANIFEST).unlink(missing_ok=True)
        _prune_empty(self.scratch, {os.path.dirname(r) for r in keep})
        # The scratch folder must sit inside ``out`` for the one-by-one moves.
        inner = self.out / self.scratch.name.replace(f".{self.out.name}.{TAG}-", f".{TAG}-", 1)
        self.out.mkdir(exist_ok=True)
        os.replace(self.scratch, inner)
        self.scratch = inner

    def _copy_folder_modes(self) -> None:
        if self.out.is_dir():
            os.chmod(self.scratch, stat.S_IMODE(self.out.stat().st_mode))
        else:
            os.chmod(self.scratch, 0o777 & ~current_umask())

    def _commit_in_folder(self, keep: list[str], manifest_files: list[str]) -> None:
        written = _files_under(self.scratch)
        present = set(_files_under(self.out)) if self.out.is_dir() else set()
        remove = sorted(r for r in present if r not in keep and not _top(r).startswith(f".{TAG}-"))
        old = Path(tempfile.mkdtemp(prefix=f".{TAG}-old-{os.getpid()}-", dir=self.out))
        try:
            _write_json(self.out / JOURNAL, {"new": self.scratch.name, "old": old.name, "remove": remove,
                                            "add": written, "files": manifest_files})
        except OSError as exc:
            _remove(old)
            raise OutputError(f"{self.shown}: cannot be written ({exc.strerror or exc})") from None
        _fsync_dir(self.out)
        # From here on the new set is the one that stands: whatever stops the
        # moves, the next run completes them from the journal.
        self.committed = True
        _replay(self.out)

    # -- context --------------------------------------------------------------
    def __enter__(self) -> "OutputSet":
        return self

    def __exit__(self, kind, exc, tb) -> None:
        if not self.committed:
            _remove(self.scratch)
        elif self._in_folder and (self.out / JOURNAL).exists():
            try:  # the moves were stopped by an exception: finish them now
                _replay(self.out)
            except OSError:
                pass  # the next run finishes them
        if isinstance(exc, interrupt.Interrupted) and exc.outcome is None:
            exc.outcome = (f"the new outputs in {self.shown}/ were complete" if self.committed
                           else "nothing written")
        if isinstance(exc, OSError) and exc.errno in _WRITE_ERRORS and not self.committed:
            raise OutputError(f"{self.shown}: cannot be written ({exc.strerror or exc})") from None


#: Errors of writing (a full disk, a quota, a file-size limit, a read-only
#: file system, no permission), reported as one line naming the folder.
_WRITE_ERRORS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.EACCES, errno.EPERM, errno.EIO,
                 errno.ENAMETOOLONG}

"""Compiled CasADi functions, cached on disk, and a fast way to call them.

CasADi's SX virtual machine is fine for a few calls; a Gauss-Newton solve
over 10^4-10^5 frames calls the per-frame derivatives a few dozen times, so
they are generated as C, compiled once with the system's C compiler into
``$SPINEDESIGN_CACHE`` (default ``~/.cache/spinedesign``), keyed by a hash of
the generated source, and loaded with ``casadi.external``. Without a compiler
the virtual machine is used, which gives the same numbers, only slower.

The cache is verified: beside each ``NAME_KEY.so`` is ``NAME_KEY.so.sha256``
(``sha256sum`` format) with the SHA-256 of the library. Both are written
atomically, the checksum last, so a library without a matching checksum (cut
short by a full disk or a killed compile, garbled, or from before checksums
existed) is never loaded: loading a truncated library is a bus error, not an
exception. Such an entry is rebuilt with one warning; a library that still
cannot be loaded leaves the virtual machine, with one warning.

Calls go through CasADi's ``FunctionBuffer``: inputs and outputs are numpy
arrays handed over by pointer, with no copy into CasADi's DM type (that copy
alone takes longer than the evaluation).
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

#: Largest cached library that is checked (bytes); the kernels are ~0.1-5 MB.
MAX_LIBRARY_BYTES = 512 * 1024 ** 2


def cache_dir() -> Path:
    return Path(os.environ.get("SPINEDESIGN_CACHE", Path.home() / ".cache" / "spinedesign"))


def checksum_path(library: Path) -> Path:
    """Where the checksum of a cached library is kept: ``NAME_KEY.so.sha256``."""
    return library.with_name(library.name + ".sha256")


def _sha256(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def damage(library: Path) -> str | None:
    """Why the cached ``library`` cannot be trusted ("missing", "no checksum",
    "checksum mismatch", ...), or None when its checksum matches."""
    sidecar = checksum_path(library)
    try:
        if not library.is_file():
            return "missing" if not library.exists() else "not a regular file"
        if library.stat().st_size > MAX_LIBRARY_BYTES:
            return "too large"
        if not sidecar.is_file():
            return "no checksum"
        expected = sidecar.read_text(encoding="ascii", errors="replace")[:200].split()[:1]
        return None if expected == [_sha256(library)] else "checksum mismatch"
    except OSError as exc:
        return f"unreadable: {exc.strerror or exc}"


def _shown(path: Path) -> str:
    """``path`` as a message shows it, with ``~`` for the home folder."""
    try:
        return "~" + os.sep + str(path.relative_to(Path.home()))
    except ValueError:
        return str(path)


def _durable_replace(tmp: Path, target: Path) -> None:
    """Flush ``tmp`` to disk and move it onto ``target`` (same folder): a crash
    leaves the old file or the new one, never part of one."""
    fd = os.open(tmp, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, target)


def _build(compiler: str, source: Path, target: Path) -> str | None:
    """Compile ``source`` into ``target`` and write its checksum; None when
    done, else why not (for the message)."""
    partial = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    sidecar = checksum_path(target)
    partial_sum = sidecar.with_name(f".{sidecar.name}.{os.getpid()}.tmp")
    cmd = [compiler, "-O2", "-shared", "-fPIC", str(source), "-o", str(partial)]
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            return f"C compiler failed ({' '.join(proc.stderr.split())[:200]})"
        digest = _sha256(partial)  # of the bytes compiled here, whatever another run writes meanwhile
        _durable_replace(partial, target)
        partial_sum.write_text(f"{digest}  {target.name}\n", encoding="ascii")
        _durable_replace(partial_sum, sidecar)  # last: until it is there, the library is not trusted
    except OSError as exc:
        return f"cannot compile into {target.parent} ({exc.strerror or exc})"
    finally:
        for leftover in (partial, partial_sum):
            leftover.unlink(missing_ok=True)
    return None


def _load(function, target: Path):
    """``casadi.external`` of ``target``, or why it failed (one line)."""
    import casadi as ca

    try:
        return ca.external(function.name(), str(target)), None
    except (RuntimeError, OSError) as exc:
        lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
        reason = next((ln for ln in lines if "dlopen" in ln or "cannot" in ln.lower()), lines[-1] if lines else "")
        return None, reason[:200] or type(exc).__name__


def compiled(function):
    """``function`` (a CasADi SX Function) compiled to C and loaded, or the
    function itself when no C compiler works or the library cannot be loaded."""
    import casadi as ca

    compiler = shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")
    if compiler is None or os.environ.get("SPINEDESIGN_NO_COMPILE"):
        return function
    with tempfile.TemporaryDirectory() as tmp:
        name = function.name()
        source = Path(tmp) / f"{name}.c"
        gen = ca.CodeGenerator(f"{name}.c")
        gen.add(function)
        gen.generate(tmp + os.sep)
        text = source.read_bytes()
        key = hashlib.sha1(text + compiler.encode()).hexdigest()[:16]
        target = cache_dir() / f"{name}_{key}.so"
        with _locked(target):  # runs starting together (a sweep's workers) build each library once
            why = damage(target)
            if why is not None:
                return _rebuilt(function, compiler, source, target, None if why == "missing" else why)
            loaded, failure = _load(function, target)
            if loaded is not None:
                return loaded
            # The checksum matched but the library does not load (written by
            # another machine, or forged): build it here once more.
            return _rebuilt(function, compiler, source, target, f"cannot be loaded: {failure}")


@contextmanager
def _locked(target: Path) -> Iterator[None]:
    """An exclusive lock on building ``target`` (flock on a lock file beside
    it); without one (not POSIX, a read-only cache) builds are not serialised."""
    try:
        import fcntl

        target.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(target.with_name(f".{target.name}.lock"), os.O_CREAT | os.O_RDWR, 0o644)
    except (ImportError, OSError):
        yield
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def _rebuilt(function, compiler: str, source: Path, target: Path, damaged: str | None):
    """Build ``target`` afresh and load it; ``damaged``: why the entry there
    was not used (None: there was none). Falls back on ``function`` itself
    (CasADi's virtual machine) when that fails: silently without a working
    compiler, as always, else with one warning."""
    failure = _build(compiler, source, target)
    shown = _shown(target)
    if failure is not None:
        if damaged:
            log.warning("kernel cache: %s was damaged (%s) and cannot be rebuilt (%s); "
                        "using CasADi's virtual machine (slower)", shown, damaged, failure)
        else:
            log.info("%s; using CasADi's virtual machine", failure)
        return function
    loaded, why_not = _load(function, target)
    if loaded is None:
        log.warning("kernel cache: %s%s cannot be loaded (%s); using CasADi's virtual machine (slower)",
                    shown, f" was damaged ({damaged}) and rebuilt but" if damaged else "", why_not)
        return function
    if damaged == "no checksum":  # a library from before checksums, or one whose checksum was never written
        log.warning("kernel cache: %s had no checksum (from an older spinedesign, or cut short); rebuilt", shown)
    elif damaged:
        log.warning("kernel cache: %s was damaged (%s); rebuilt", shown, damaged)
    return loaded


class BufferCall:
    """Evaluate a CasADi function on numpy arrays without copies.

    Inputs must be float64 C-contiguous arrays whose size matches the
    function's (CasADi is column-major, so a row-major (T, k) array is a
    (k, T) CasADi matrix). Outputs are returned as row-major arrays of shape
    ``(n_cols, n_rows)`` of the CasADi result.
    """

    def __init__(self, function):
        self.function = function
        self.buffer, self.call = function.buffer()
        self.out = [np.zeros((function.size2_out(i), function.size1_out(i))) for i in range(function.n_out())]
        for i, o in enumerate(self.out):
            self.buffer.set_res(i, memoryview(o))
        self._keep: list[np.ndarray] = []

    def __call__(self, *args: np.ndarray) -> list[np.ndarray]:
        self._keep = [np.ascontiguousarray(a, dtype=float) for a in args]
        for i, a in enumerate(self._keep):
            self.buffer.set_arg(i, memoryview(a.reshape(-1)))
        self.call()
        return self.out

"""Running a fragile native reader where it cannot take the process down.

:func:`run_isolated` calls a function in a forked child process with a
memory limit (``RLIMIT_AS``) and a wall-clock timeout, and passes its result
back through a pipe. A child killed by a signal (a segfault in C++ code), one
that runs out of its memory budget, or one that does not finish in time
becomes an :class:`IsolationFailure` the caller turns into a one-line
message; the exception a function raises (a DataError, say) is raised again
in the parent.

The child's stdout and stderr go to /dev/null. Without ``os.fork``
(Windows) the function runs in this process, unguarded.
"""

from __future__ import annotations

import os
import pickle
import select
import signal
import struct
import time
from typing import Any, Callable

#: Exit status of a child that raised MemoryError (the limit was hit).
_EXIT_MEMORY = 3


class IsolationFailure(Exception):
    """The child did not return a result.

    ``reason`` is ``"signal"`` (killed by ``signal_number``), ``"memory"``
    (it hit the memory limit), ``"timeout"`` or ``"exit"`` (it ended without
    a result).
    """

    def __init__(self, reason: str, detail: str, signal_number: int | None = None) -> None:
        super().__init__(detail)
        self.reason = reason
        self.signal_number = signal_number


def can_isolate() -> bool:
    """Whether functions can run in a forked child here (POSIX with ``os.fork``)."""
    return hasattr(os, "fork") and os.name == "posix"


def virtual_size() -> int | None:
    """This process's virtual memory size, bytes (from /proc; None where there is no /proc)."""
    try:
        with open("/proc/self/statm", "rb") as handle:
            pages = int(handle.read().split()[0])
    except (OSError, ValueError, IndexError):
        return None
    return pages * os.sysconf("SC_PAGE_SIZE")


def signal_name(number: int) -> str:
    """"SIGSEGV" for 11, or "signal N" for an unknown number."""
    try:
        return signal.Signals(number).name
    except ValueError:
        return f"signal {number}"


def run_isolated(func: Callable[..., Any], *args: Any, memory_bytes: int | None, timeout_s: float) -> Any:
    """``func(*args)`` run in a forked child with at most ``memory_bytes`` more
    address space than this process has now, for at most ``timeout_s`` seconds.

    The result (and an exception ``func`` raises) must be picklable; the
    child writes it to an anonymous in-memory file (``memfd``, else an
    unlinked temporary file: nothing is left behind), read once the child has
    ended; a pipe the child holds open tells when that is.

    Raises
    ------
    IsolationFailure
        The child died from a signal, hit the memory limit, timed out or
        exited without a result.
    """
    if not can_isolate():
        return func(*args)
    limit = None
    if memory_bytes is not None:
        now = virtual_size()
        limit = None if now is None else now + int(memory_bytes)
    result_fd = _anonymous_file()
    try:
        read_fd, write_fd = os.pipe()
        pid = os.fork()
        if pid == 0:  # the child: never returns
            os.close(read_fd)
            _child(func, args, result_fd, limit, timeout_s)
        os.close(write_fd)
        try:
            finished = _wait_closed(read_fd, pid, time.monotonic() + timeout_s)
        except BaseException:  # Ctrl-C, say: do not leave the child running
            _kill(pid)
            os.waitpid(pid, 0)
            raise
        finally:
            os.close(read_fd)
        status = os.waitpid(pid, 0)[1]
        message = _unpack(result_fd) if finished else None
    finally:
        os.close(result_fd)
    return _outcome(finished, message, status, timeout_s)


def _anonymous_file() -> int:
    """A file descriptor of a file with no name (in memory where the system allows)."""
    if hasattr(os, "memfd_create"):
        try:
            return os.memfd_create("spinedesign-result", getattr(os, "MFD_CLOEXEC", 0))
        except OSError:
            pass
    import tempfile

    handle = tempfile.TemporaryFile()  # unlinked at once on POSIX
    fd = os.dup(handle.fileno())
    handle.close()
    return fd


def _pack(message: object) -> list:
    """``message`` pickled as [lengths, pickle, buffer, ...]: numpy arrays go out of band
    (pickle protocol 5), written straight from their memory rather than copied first."""
    buffers: list[pickle.PickleBuffer] = []
    head = pickle.dumps(message, protocol=5, buffer_callback=buffers.append)
    raws = [b.raw() for b in buffers]
    lengths = struct.pack(f"<{len(raws) + 2}Q", len(raws), len(head), *(r.nbytes for r in raws))
    return [lengths, head, *raws]


def _unpack(fd: int) -> object:
    """The message :func:`_pack` wrote to the file ``fd`` (arrays in writable buffers)."""
    size = os.fstat(fd).st_size
    if size < 16:
        return None
    n_buffers, _ = struct.unpack("<2Q", os.pread(fd, 16, 0))
    if size < 16 + 8 * n_buffers:
        return None
    lengths = struct.unpack(f"<{n_buffers + 1}Q", os.pread(fd, 8 * (n_buffers + 1), 8))
    at = 16 + 8 * n_buffers
    parts = []
    for length in lengths:
        part = bytearray(length)
        if length and os.preadv(fd, [part], at) != length:
            return None
        parts.append(part)
        at += length
    return pickle.loads(parts[0], buffers=parts[1:])


def _child(func: Callable[..., Any], args: tuple, write_fd: int, limit: int | None, timeout_s: float) -> None:
    """Run ``func`` in the forked child, write ("ok", result) or ("raise", exc) and exit."""
    code = 0
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle: it kills the child
        _silence()
        import resource

        resource.setrlimit(resource.RLIMIT_CORE, (0, 0))  # a crash must not leave a core file behind
        cpu = int(timeout_s) + 2  # ends the child even if the parent is killed before it can
        resource.setrlimit(resource.RLIMIT_CPU, (cpu, cpu + 1))
        if limit is not None:
            resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
        try:
            message: tuple = ("ok", func(*args))
        except MemoryError:
            message, code = ("memory", None), _EXIT_MEMORY
        except Exception as exc:  # noqa: BLE001 - handed to the parent, which raises it again
            message = ("raise", exc)
        try:
            parts = _pack(message)
        except MemoryError:
            parts, code = _pack(("memory", None)), _EXIT_MEMORY
        except Exception as exc:  # noqa: BLE001 - an unpicklable exception is sent as text
            parts = _pack(("raise", RuntimeError(f"{type(exc).__name__}: {exc}")))
        for part in parts:
            view = memoryview(part).cast("B")
            while view:
                view = view[os.write(write_fd, view):]
    except BaseException:  # noqa: BLE001 - nothing may escape into the parent's code
        code = code or 1
    finally:
        os._exit(code)  # no atexit handlers, no flushing of the parent's buffers


def _silence() -> None:
    """In the child: no output (a native library's chatter, a faulthandler dump on a crash) may reach
    the parent's stdout or stderr, whose one error line is the parent's to print."""
    import faulthandler

    faulthandler.disable()
    null = os.open(os.devnull, os.O_WRONLY)
    for fd in (1, 2):
        os.dup2(null, fd)
    os.close(null)


def _wait_closed(read_fd: int, pid: int, deadline: float) -> bool:
    """Whether the child closed its end of the pipe (it ended) by ``deadline``; if not, it is killed."""
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            _kill(pid)
            return False
        ready, _, _ = select.select([read_fd], [], [], left)
        if ready and not os.read(read_fd, 1):
            return True


def _kill(pid: int) -> None:
    """End the child (it may already be gone)."""
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def _outcome(finished: bool, message: object, status: int, timeout_s: float) -> Any:
    """The child's result, its exception raised again, or an IsolationFailure."""
    if not finished:
        raise IsolationFailure("timeout", f"did not finish within {timeout_s:g} s")
    if os.WIFSIGNALED(status):
        number = os.WTERMSIG(status)
        if number == getattr(signal, "SIGXCPU", None):  # the CPU limit set from the timeout
            raise IsolationFailure("timeout", f"did not finish within {timeout_s:g} s")
        raise IsolationFailure("signal", f"crashed ({signal_name(number)})", number)
    if os.WIFEXITED(status) and os.WEXITSTATUS(status) == _EXIT_MEMORY:
        raise IsolationFailure("memory", "ran out of memory")
    if not isinstance(message, tuple) or len(message) != 2:
        raise IsolationFailure("exit", f"ended without a result (exit status {os.waitstatus_to_exitcode(status)})")
    kind, value = message
    if kind == "ok":
        return value
    if kind == "memory":
        raise IsolationFailure("memory", "ran out of memory")
    raise value

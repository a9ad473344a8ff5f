"""Ctrl-C and SIGTERM: stop cleanly, at a point where nothing is half-done.

The command line installs :func:`handlers`: SIGINT and SIGTERM then raise
:class:`Interrupted` (a BaseException, so no ``except Exception`` in the
library or in a dependency swallows it) in the main thread. Code that must
not be interrupted in the middle (a compiled kernel, whose dispatcher turns
an exception raised during its call into a SystemError; the swap of an
output set) runs inside :func:`deferred`: a signal that arrives there is
held and raised when the block ends.

A signal can also arrive while Python runs a finalizer or a weakref
callback (garbage collection, at any point), where an exception is not
propagated but printed as "Exception ignored in ..." with a traceback. The
handlers therefore also install an unraisable hook that takes such an
:class:`Interrupted` silently and holds it: it is raised at the next point
where a signal may be answered (the end of a :func:`deferred` block; the
kernels are called in many short blocks).
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager

#: Exit codes of a command stopped by a signal (128 + the signal's number).
EXIT_CODES = {signal.SIGINT: 130, signal.SIGTERM: 143}


class Interrupted(BaseException):
    """The user (SIGINT) or the system (SIGTERM) stopped the command.

    ``outcome`` says what was left, for the one-line report ("nothing
    written", "12 cases kept"); set by whoever knows.
    """

    def __init__(self, signum: int, outcome: str | None = None) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum
        self.outcome = outcome

    @property
    def exit_code(self) -> int:
        return EXIT_CODES.get(self.signum, 128 + self.signum)

    def line(self) -> str:
        """The one line the command line ends with."""
        return f"spinedesign: interrupted; {self.outcome or 'nothing written'}"


_held: list[int] = []
_depth = 0


def _handler(signum: int, frame) -> None:
    if _depth > 0:
        _held.append(signum)
        return
    raise Interrupted(signum)


@contextmanager
def handlers() -> Iterator[None]:
    """Install the handlers for the block (main thread only; elsewhere a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    # A signal the caller ignores stays ignored (a background job started by
    # a script ignores Ctrl-C, as it should).
    previous = {s: h for s in EXIT_CODES if (h := signal.getsignal(s)) is not signal.SIG_IGN}
    for s in previous:
        signal.signal(s, _handler)
    hook = sys.unraisablehook

    def unraisable(info) -> None:
        if isinstance(info.exc_value, Interrupted):
            _held.append(info.exc_value.signum)  # swallowed by a finalizer: raise it at the next safe point
            return
        hook(info)

    sys.unraisablehook = unraisable
    try:
        yield
    finally:
        sys.unraisablehook = hook
        for s, h in previous.items():
            signal.signal(s, h)
        _held.clear()


@contextmanager
def deferred() -> Iterator[None]:
    """Hold SIGINT/SIGTERM during the block; raise the first one held after it."""
    global _depth
    _depth += 1
    try:
        yield
    finally:
        _depth -= 1
    if _depth == 0 and _held:
        signum = _held[0]
        _held.clear()
        raise Interrupted(signum)


@contextmanager
def ignored() -> Iterator[None]:
    """Ignore Ctrl-C for the block (main thread only): processes started in it
    inherit the ignoring, so a Ctrl-C during their start-up reaches only us."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def run(main, argv: list[str] | None = None) -> int:
    """Call ``main(argv)`` (a command line's entry point, imported inside) with
    the handlers installed before the heavy imports start: Ctrl-C during
    start-up is answered like Ctrl-C later."""
    try:
        with handlers():
            return main(argv)
    except Interrupted as exc:
        print(exc.line(), file=sys.stderr)
        return exc.exit_code
    except ImportError as exc:
        # A signal during a C extension's initialisation (matplotlib's _image,
        # say) comes back as "ImportError: initialization failed" caused by
        # our Interrupted: it is the interrupt, not a broken install.
        cause = _interrupt_in(exc)
        if cause is None:
            raise
        print(cause.line(), file=sys.stderr)
        return cause.exit_code


def _interrupt_in(exc: BaseException) -> "Interrupted | None":
    """The Interrupted that caused ``exc``, if any (its chain of causes and contexts)."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, Interrupted):
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return None


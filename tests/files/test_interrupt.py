"""A signal that lands in a finalizer is not lost and prints no traceback."""

from __future__ import annotations

import gc
import signal

import pytest

from spinedesign import interrupt


class _RaisesOnCollect:
    """Its finalizer raises what the SIGTERM handler raises, as when the
    signal arrives while the garbage collector runs a weakref callback."""

    def __del__(self):
        raise interrupt.Interrupted(signal.SIGTERM)


def test_an_interrupt_swallowed_by_a_finalizer_is_raised_at_the_next_safe_point(capsys):
    with interrupt.handlers():
        obj = _RaisesOnCollect()
        del obj
        gc.collect()
        assert capsys.readouterr().err == ""  # no "Exception ignored ... Traceback"
        with pytest.raises(interrupt.Interrupted) as caught:
            with interrupt.deferred():
                pass
        assert caught.value.signum == signal.SIGTERM and caught.value.exit_code == 143


def test_other_unraisable_errors_still_reach_the_previous_hook(monkeypatch):
    seen = []
    monkeypatch.setattr("sys.unraisablehook", lambda info: seen.append(info.exc_type))

    class Broken:
        def __del__(self):
            raise ValueError("boom")

    with interrupt.handlers():
        obj = Broken()
        del obj
        gc.collect()
        with interrupt.deferred():
            pass  # nothing held
    assert seen == [ValueError]

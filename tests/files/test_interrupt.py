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


def test_an_interrupt_inside_a_c_extensions_import_exits_as_the_interrupt(capsys):
    """SIGTERM during a C extension's initialisation surfaces as ImportError
    caused by our Interrupted (seen in CI's kill-anywhere test): it exits as
    the signal, with its one line, not a traceback."""
    def main(argv):
        try:
            raise interrupt.Interrupted(signal.SIGTERM)
        except interrupt.Interrupted as exc:
            raise ImportError("initialization failed") from exc

    assert interrupt.run(main, []) == interrupt.Interrupted(signal.SIGTERM).exit_code
    assert "Traceback" not in capsys.readouterr().err


def test_an_import_error_of_its_own_is_not_hidden():
    def main(argv):
        raise ImportError("no module named nowhere")

    with pytest.raises(ImportError):
        interrupt.run(main, [])

"""Exceptions that the CLI turns into one line and exit code 2.

Every error raised because of the user's input (files, markers, options,
constraints) is a :class:`SpineDesignError`. Its message must name the file,
marker or option and say what is wrong, in one line.

A message names a setting by its setting name, never by a command-line
flag: the problem file's dotted key (``constraints.max_joints``,
``trials.units``), or, for an option that is no problem key,
``<command or group>.<option>`` (``output.force``, ``sweep.workers``);
``FLAGS`` in :mod:`spinedesign.cli` lists every name and its flag. The
error lists the names it uses (``settings``, ``keys``) so that an interface
can show them in its own terms, see :meth:`SpineDesignError.shown`.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping


def one_line(text: object) -> str:
    """Any text (a library's exception message, say) collapsed to one line."""
    return " ".join(str(text).split())


def renamed(text: str, names: Mapping[str, str], settings: Iterable[str] = (), keys: Iterable[str] = ()) -> str:
    """``text`` with each of its ``settings`` replaced by the name ``names``
    gives it (``constraints.max_joints 9`` -> ``--max-joints 9``) and each of
    its ``keys`` followed by that name (``set plane.up`` -> ``set plane.up
    (--up)``). Only whole dotted names are replaced, longest first: not a part
    of a longer name (``sweep.constraints.min_link_mm``,
    ``constraints.joint_range_deg.0``), a flag, a word, a quoted value
    (``'search.joints'``) or a path; a name that ``names`` lacks stays as it is."""
    swap = {n: names[n] for n in settings if n in names}
    swap.update({n: f"{n} ({names[n]})" for n in keys if n in names})
    if not swap:
        return text
    alternatives = "|".join(re.escape(n) for n in sorted(swap, key=len, reverse=True))
    edge = r"\w'\"/\\\-"  # a name is not part of a word, a flag, a quoted value or a path
    return re.sub(rf"(?<![{edge}.])(?:{alternatives})(?![{edge}]|\.\w)", lambda m: swap[m[0]], text)


class SpineDesignError(Exception):
    """Base class for errors caused by the user's input.

    ``settings``: the setting names the message uses for a setting as given
    or to give (``constraints.max_joints 9: ...``, ``use output.force``); an
    interface shows each as its user gives it (the command line:
    ``--max-joints 9``). ``keys``: the problem keys the message asks to set
    (``set plane.up``); an interface may add its own way to set each
    (``set plane.up (--up)``). A key that is in neither (where a problem's
    value is wrong: ``default.toml: constraints.max_joints: ...``) is shown as
    it is.
    """

    def __init__(self, *args: object, settings: Iterable[str] = (), keys: Iterable[str] = ()) -> None:
        super().__init__(*args)
        self.settings = tuple(settings)
        self.keys = tuple(keys)

    def shown(self, names: Mapping[str, str]) -> str:
        """The message with its settings and keys named as ``names`` (setting
        name -> an interface's name for it) says; see :func:`renamed`."""
        return renamed(str(self), names, self.settings, self.keys)


class DataError(SpineDesignError):
    """A recording is missing, unreadable, truncated, corrupt or implausible."""


class MarkerError(SpineDesignError):
    """A marker name is unknown, duplicated or never observed."""


class ProblemError(SpineDesignError):
    """A problem file or option value is invalid."""


class InfeasibleError(SpineDesignError):
    """The constraints admit no structure (e.g. too many joints for the back)."""


class OutputError(SpineDesignError):
    """An output cannot be written (exists without output.force, not writable)."""


class SizingError(SpineDesignError):
    """No catalogue part meets a joint's stroke, force or speed (the design
    cannot be built as asked)."""


class SolverError(Exception):
    """A numerical solver failed. This is a bug or an ill-posed fit, not bad input."""

"""Exceptions that the CLI turns into one line and exit code 2.

Every error raised because of the user's input (files, markers, options,
constraints) is a :class:`SpineDesignError`. Its message must name the file,
marker or option and say what is wrong, in one line.
"""


class SpineDesignError(Exception):
    """Base class for errors caused by the user's input."""


class DataError(SpineDesignError):
    """A recording is missing, unreadable, truncated, corrupt or implausible."""


class MarkerError(SpineDesignError):
    """A marker name is unknown, duplicated or never observed."""


class ProblemError(SpineDesignError):
    """A problem file or option value is invalid."""


class InfeasibleError(SpineDesignError):
    """The constraints admit no structure (e.g. too many joints for the back)."""


class OutputError(SpineDesignError):
    """An output cannot be written (exists without --force, not writable)."""


class SizingError(SpineDesignError):
    """No catalogue part meets a joint's stroke, force or speed (the design
    cannot be built as asked)."""


class SolverError(Exception):
    """A numerical solver failed. This is a bug or an ill-posed fit, not bad input."""

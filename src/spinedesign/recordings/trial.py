"""The in-memory form of one recording, as every reader returns it."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from spinedesign.errors import MarkerError


@dataclass(frozen=True)
class Trial:
    """One motion-capture recording, in SI units.

    Attributes
    ----------
    name : str
        Short name, by default the file stem.
    labels : tuple[str, ...]
        Marker (or BVH joint) names, in file order, one per column of
        ``positions``, as written in the file with only leading and trailing
        whitespace removed (inner spaces and subject prefixes such as
        ``"Subj:C7"`` are kept). Labels may repeat when the file repeats them;
        a repeated label is harmless until it is asked for by name, when
        :meth:`marker` raises :class:`~spinedesign.errors.MarkerError`. A
        point with an empty label in the file gets the placeholder
        ``"(unnamed N)"``, N being its 1-based position among the file's points.
    positions : np.ndarray
        Shape (n_frames, n_markers, 3), metres, lab frame. NaN marks a missing
        sample (all three coordinates NaN together).
    rate_hz : float
        Sampling rate in Hz.
    source : Path | None
        The file it was read from.
    file_units : str
        The length unit of the file's numbers: "mm", "cm", "m", "in" or "ft",
        or ``"<number> m"`` (e.g. ``"0.0254 m"``) when the caller gave the
        scale as metres per file unit. ``positions`` are always in metres.
    up_axis : str | None
        Lab "up" as stated by the format ("+y", "+z", ...), or None if unknown.
    meta : dict
        Reader-specific extras (format name, first frame number, ...).
    """

    name: str
    labels: tuple[str, ...]
    positions: np.ndarray
    rate_hz: float
    source: Path | None = None
    file_units: str = "m"
    up_axis: str | None = None
    meta: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return int(self.positions.shape[0])

    @property
    def n_markers(self) -> int:
        return int(self.positions.shape[1])

    @property
    def time_s(self) -> np.ndarray:
        """Sample times in seconds, shape (n_frames,), starting at 0."""
        return np.arange(self.n_frames) / self.rate_hz

    def marker(self, label: str) -> np.ndarray:
        """Positions of one marker, shape (n_frames, 3), metres.

        Raises MarkerError if no marker has this label, or if several do
        (the file repeats the label, so which one is meant is ambiguous).
        """
        where = self.source or self.name
        n = self.labels.count(label)
        if n == 0:
            raise MarkerError(f"{where}: no marker {label!r}")
        if n > 1:
            raise MarkerError(f"{where}: marker label {label!r} appears {n} times in the file; "
                              "rename the copies in the capture software so each label is unique, then re-export")
        return self.positions[:, self.labels.index(label), :]

"""The in-memory form of one recording, as every reader returns it."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class Trial:
    """One motion-capture recording, in SI units.

    Attributes
    ----------
    name : str
        Short name, by default the file stem.
    labels : tuple[str, ...]
        Marker (or BVH joint) names, in file order, unique.
    positions : np.ndarray
        Shape (n_frames, n_markers, 3), metres, lab frame. NaN marks a missing
        sample (all three coordinates NaN together).
    rate_hz : float
        Sampling rate in Hz.
    source : Path | None
        The file it was read from.
    file_units : str
        The length unit found in the file ("mm", "cm", "m").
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
        """Positions of one marker, shape (n_frames, 3), metres."""
        return self.positions[:, self.labels.index(label), :]

"""The study's frames as the fits see them: sagittal marker data in metres,
each frame tagged with its trial, and groups of frames that share one
reference posture (a subject)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np


@dataclass(frozen=True)
class FitData:
    """Sagittal marker data to fit.

    Attributes
    ----------
    xy : np.ndarray
        Shape (n_frames, M, 2), metres, x forward, y up. NaN where missing.
    trial_of_frame : np.ndarray
        Shape (n_frames,), int index into ``trial_names``.
    trial_names : tuple[str, ...]
    """

    xy: np.ndarray
    trial_of_frame: np.ndarray
    trial_names: tuple[str, ...]

    @cached_property
    def observed(self) -> np.ndarray:
        """Shape (n_frames, M), True where the sample is present."""
        return ~np.isnan(self.xy).any(axis=-1)

    @cached_property
    def weights(self) -> np.ndarray:
        """``observed`` as 0.0 / 1.0, shape (n_frames, M)."""
        return self.observed.astype(float)

    @cached_property
    def patterns(self) -> tuple[np.ndarray, np.ndarray]:
        """The distinct rows of ``observed`` (n_patterns, M) and each frame's
        pattern index (n_frames,)."""
        rows, index = np.unique(self.observed, axis=0, return_inverse=True)
        return rows, index.astype(np.int64).ravel()

    @cached_property
    def xy0(self) -> np.ndarray:
        """``xy`` with missing samples set to zero, shape (n_frames, M, 2), m."""
        return np.where(np.isnan(self.xy), 0.0, self.xy)

    @property
    def n_frames(self) -> int:
        return int(self.xy.shape[0])

    @property
    def n_markers(self) -> int:
        return int(self.xy.shape[1])

    @classmethod
    def from_trials(cls, xys: list[np.ndarray], names: list[str]) -> "FitData":
        xy = np.concatenate(xys, axis=0)
        owner = np.concatenate([np.full(len(a), k) for k, a in enumerate(xys)])
        return cls(xy, owner, tuple(names))

    def subset(self, frames: np.ndarray) -> "FitData":
        return FitData(self.xy[frames], self.trial_of_frame[frames], self.trial_names)


@dataclass(frozen=True)
class Group:
    """Frames that share one reference posture: usually one subject's trials.

    Attributes
    ----------
    name : str
    data : FitData
        The group's frames, sagittal, metres.
    reference : np.ndarray
        The group's reference posture, shape (M, 2), metres: in the paper's
        model every link is a rigid copy of it.
    """

    name: str
    data: FitData
    reference: np.ndarray

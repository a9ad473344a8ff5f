"""The study's settings in SI units, converted once from the problem file's
millimetres and degrees (:class:`spinedesign.study.problem.ConstraintSpec`,
where every default is stated).

The one :class:`Constraints` object travels from the study to the solvers:
the modes' options hold it rather than copies of its values.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spinedesign.study.problem import ConstraintSpec


def _si(spec: ConstraintSpec) -> dict:
    """A problem's constraints in SI units: the one place mm and degrees are converted."""
    lo, hi = np.deg2rad(spec.joint_range_deg)
    (llo, lhi), (tlo, thi) = np.deg2rad(spec.lateral_range_deg), np.deg2rad(spec.twist_range_deg)
    return {"lateral_lo_rad": float(llo), "lateral_hi_rad": float(lhi), "twist_lo_rad": float(tlo),
            "twist_hi_rad": float(thi), "max_joints": spec.max_joints, "min_link_m": spec.min_link_mm / 1000.0, "joint_lo_rad": float(lo),
            "joint_hi_rad": float(hi), "max_depth_m": spec.max_depth_mm / 1000.0,
            "max_speed_rad_s": None if spec.max_speed_deg_s is None else float(np.deg2rad(spec.max_speed_deg_s))}


_DEFAULT = _si(ConstraintSpec())


@dataclass(frozen=True)
class Constraints:
    """Design constraints in SI units (defaults: the problem file's).

    Attributes
    ----------
    max_joints : int
        Most movable joints searched.
    min_link_m : float
        Minimum distance between consecutive joint centres, m.
    joint_lo_rad, joint_hi_rad : float
        Each joint's range, forward (flexion) positive, relative to the link below, rad.
    max_depth_m : float
        Design mode: joint centres at most this far in front of the marker line, m.
    max_speed_rad_s : float or None
        Design mode: the fastest a joint may turn, rad/s (None: no limit).
    lateral_lo_rad, lateral_hi_rad, twist_lo_rad, twist_hi_rad : float
        3D spines: each joint's lateral bend (right +) and twist (left +) range, rad.
    """

    max_joints: int = _DEFAULT["max_joints"]
    min_link_m: float = _DEFAULT["min_link_m"]
    joint_lo_rad: float = _DEFAULT["joint_lo_rad"]
    joint_hi_rad: float = _DEFAULT["joint_hi_rad"]
    max_depth_m: float = _DEFAULT["max_depth_m"]
    max_speed_rad_s: float | None = _DEFAULT["max_speed_rad_s"]
    lateral_lo_rad: float = _DEFAULT["lateral_lo_rad"]
    lateral_hi_rad: float = _DEFAULT["lateral_hi_rad"]
    twist_lo_rad: float = _DEFAULT["twist_lo_rad"]
    twist_hi_rad: float = _DEFAULT["twist_hi_rad"]

    @classmethod
    def from_spec(cls, spec: ConstraintSpec) -> "Constraints":
        return cls(**_si(spec))

    def joint_bounds(self, n_joints: int) -> tuple[np.ndarray, np.ndarray]:
        """The joint range as lower and upper bounds of ``n_joints`` angles, rad."""
        return np.full(n_joints, self.joint_lo_rad), np.full(n_joints, self.joint_hi_rad)

    def axis_range(self, axis: str) -> tuple[float, float]:
        """One axis' range, rad: ``flexion`` is the joint range."""
        if axis == "flexion":
            return self.joint_lo_rad, self.joint_hi_rad
        return getattr(self, f"{axis}_lo_rad"), getattr(self, f"{axis}_hi_rad")

    def angle_bounds(self, angle_axes: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds of angles about ``angle_axes`` (one name per angle), rad."""
        lo, hi = zip(*(self.axis_range(a) for a in angle_axes)) if angle_axes else ((), ())
        return np.array(lo, float), np.array(hi, float)

"""Planted chains: data made by a known chain plus noise, for tests and benchmarks.

A planted chain has a known structure, geometry and joint-angle trajectories.
A fit that is right must recover the structure with an error at the noise
floor: for isotropic Gaussian noise of ``sigma`` per coordinate in 2D, the RMS
marker distance of the truth is ``sigma * sqrt(2)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spinedesign.kinematics.chain import Chain, Structure, forward
from spinedesign.recordings.trial import Trial


@dataclass(frozen=True)
class PlantedData:
    """A planted chain and the noisy marker data it made.

    Attributes
    ----------
    chain : Chain
        The true chain (reference posture = its rest posture).
    q : np.ndarray
        True joint angles, shape (n_frames, n_joints), forward-positive rad.
    xy : np.ndarray
        Noisy sagittal markers, shape (n_frames, M, 2), metres.
    clean : np.ndarray
        Noise-free markers, same shape.
    trial_of_frame : np.ndarray
        Shape (n_frames,), index of the motion each frame belongs to.
    motions : tuple[str, ...]
    rate_hz : float
    noise_m : float
    """

    chain: Chain
    q: np.ndarray
    xy: np.ndarray
    clean: np.ndarray
    trial_of_frame: np.ndarray
    motions: tuple[str, ...]
    rate_hz: float
    noise_m: float

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f"M{i}" for i in range(self.xy.shape[1]))

    def trials(self, up_axis: str = "+z", yaw_deg: float = 0.0, lateral_m: float = 0.0) -> list[Trial]:
        """The data as 3D lab trials, one per motion.

        The sagittal plane is embedded with lab z up and the subject facing
        ``yaw_deg`` from +x about z; ``lateral_m`` shifts the plane sideways.
        """
        yaw = np.deg2rad(yaw_deg)
        fwd = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        side = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
        up = np.array([0.0, 0.0, 1.0])
        xyz = self.xy[..., :1] * fwd + self.xy[..., 1:] * up + lateral_m * side
        if up_axis == "+y":
            xyz = xyz[..., [0, 2, 1]] * np.array([1.0, 1.0, -1.0])
        out = []
        for k, motion in enumerate(self.motions):
            sel = self.trial_of_frame == k
            out.append(Trial(name=motion, labels=self.names, positions=xyz[sel].copy(),
                             rate_hz=self.rate_hz, file_units="m", up_axis=up_axis))
        return out


def rest_posture(n_markers: int, spacing_m: float = 0.055, curve_m: float = 0.03) -> np.ndarray:
    """A gently curved back, bottom marker at the origin, shape (M, 2), metres.

    The markers lie on an S-curve (lordosis below, kyphosis above) with
    ``spacing_m`` between neighbours along y and ``curve_m`` peak depth.
    """
    y = np.arange(n_markers) * spacing_m
    h = y[-1] if n_markers > 1 else 1.0
    x = -curve_m * np.sin(2 * np.pi * y / h) * 0.5 - 0.5 * curve_m * np.sin(np.pi * y / h)
    return np.c_[x - x[0], y]


def motion_profiles(n_joints: int, rate_hz: float, duration_s: float, rng: np.random.Generator,
                    lo_rad: float, hi_rad: float) -> list[tuple[str, np.ndarray]]:
    """Four seated motions as joint-angle trajectories within [lo, hi].

    Each starts and ends at rest (zero) with smooth minimum-jerk transitions:
    a bow (all joints flex), a back stretch (extension, small), an arm raise
    (upper joints extend slightly) and typing (small oscillations).
    """
    t = np.arange(int(round(duration_s * rate_hz))) / rate_hz
    s = np.clip((t - 0.15 * duration_s) / (0.3 * duration_s), 0, 1)
    e = np.clip((t - 0.6 * duration_s) / (0.3 * duration_s), 0, 1)
    mj = lambda x: 10 * x**3 - 15 * x**4 + 6 * x**5  # noqa: E731 - minimum-jerk ramp
    bell = mj(s) - mj(e)
    span = hi_rad - lo_rad
    share = rng.uniform(0.5, 1.0, size=n_joints)
    bow = bell[:, None] * (lo_rad + span * 0.85 * share)[None, :]
    stretch = bell[:, None] * (lo_rad * 0.9 * rng.uniform(0.6, 1.0, size=n_joints))[None, :]
    weights = np.linspace(0.2, 1.0, n_joints)
    arm = bell[:, None] * (0.35 * span * weights - 0.1 * span)[None, :]
    osc = 0.08 * span * np.sin(2 * np.pi * 1.5 * t)[:, None] * rng.uniform(0.3, 1.0, size=n_joints)
    typing = bell[:, None] * (0.25 * span * share)[None, :] + bell[:, None] * osc
    out = [("bow", bow), ("back_stretch", stretch), ("arm_raise", arm), ("typing", typing)]
    return [(name, np.clip(q, lo_rad, hi_rad)) for name, q in out]


def planted_chain(n_markers: int = 9, sites: tuple[int, ...] = (0, 3, 6), *, spacing_m: float = 0.055,
                  depth_m: float = 0.0, along: float = 0.0, noise_m: float = 0.001, rate_hz: float = 120.0,
                  duration_s: float = 5.0, n_frames: int | None = None,
                  range_deg: tuple[float, float] = (-3.0, 17.0), seed: int = 0) -> PlantedData:
    """Make data from a known chain.

    Parameters
    ----------
    n_markers : int
        Number of back markers M.
    sites : tuple[int, ...]
        Joint sites: joint a sits at marker ``sites[a]`` (moved ``depth_m``
        forward, into the body, when ``depth_m > 0``, and ``along`` of the
        way toward the next marker up).
    spacing_m, depth_m, noise_m : float
        Marker spacing, joint depth in front of the marker line and Gaussian
        noise per coordinate, metres.
    rate_hz, duration_s : float
        Sampling rate and duration of each of the four motions.
    n_frames : int | None
        If given, the motions are tiled (with fresh noise) to this many frames.
    range_deg : tuple[float, float]
        Joint-angle limits the motions stay within, degrees.
    seed : int
    """
    rng = np.random.default_rng(seed)
    rest = rest_posture(n_markers, spacing_m)
    structure = Structure.at_sites(tuple(sites), n_markers)
    lower, upper = rest[list(structure.sites)], rest[list(structure.starts)]
    centres = lower + along * (upper - lower) + np.array([depth_m, 0.0])
    chain = Chain(structure, centres, rest)
    lo, hi = np.deg2rad(range_deg)
    profiles = motion_profiles(structure.n_joints, rate_hz, duration_s, rng, lo, hi)
    names = tuple(p[0] for p in profiles)
    q = np.concatenate([p[1] for p in profiles])
    owner = np.concatenate([np.full(len(p[1]), k) for k, p in enumerate(profiles)])
    if n_frames is not None:
        reps = int(np.ceil(n_frames / len(q)))
        q, owner = np.tile(q, (reps, 1))[:n_frames], np.tile(owner, reps)[:n_frames]
    clean = forward(chain, q)
    xy = clean + rng.normal(0.0, noise_m, size=clean.shape)
    return PlantedData(chain, q, xy, clean, owner, names, rate_hz, noise_m)

"""design.json: everything about the chosen design, the best per joint
count, the problem as run, the data's provenance and the versions.

The record is the one hand-off from a fit to the robot: every manufacturing
output is made from it (:mod:`spinedesign.robot.description` reads it back),
so it carries what the exports need without the recordings. Lengths are mm
and angles degrees, named in every key.
"""

from __future__ import annotations

import platform
from importlib import metadata

import numpy as np
import pandas as pd

from spinedesign import __version__
from spinedesign.dimension.spine import SpineDesign
from spinedesign.files.digest import file_sha256
from spinedesign.kinematics.chain import Chain
from spinedesign.modes import for_problem
from spinedesign.modes.base import ModeResult
from spinedesign.robot.description import FORMAT_VERSION
from spinedesign.study.study import Study


def links_table(design: SpineDesign) -> pd.DataFrame:
    """The link-length table of the design (mm)."""
    return pd.DataFrame([{
        "link": link.index, "kind": link.name, "from": link.start, "to": link.end,
        "length_mm": round(link.length_m * 1000, 2), "markers": "+".join(link.markers),
    } for link in design.links])


def design_record(study: Study, result: ModeResult, design: SpineDesign) -> dict:
    """design.json's content for the chosen design of a search."""
    mode = for_problem(study.spec)
    return {
        "mode": mode.name,
        **_common(study, design),
        **mode.record(study, result, design),
        "plane": plane_record(study),
        "planarity": study.planarity.rows(),
        **mode.reference_record(study, result),
        "markers": list(study.marker_names),
        **_robot_block(study, *mode.robot_motion(study, result, design)),
        "problem": study.spec.record(),
        "versions": _versions(),
    }


def _common(study: Study, design: SpineDesign) -> dict:
    return {
        "format_version": FORMAT_VERSION,
        "study": study.name,
        "joints": [j.name for j in design.joints],
        "n_joints": len(design.joints),
        "rms_mm": round(design.rms_m * 1000, 4),
        "mse_m2": design.mse_m2,
        "max_mm": round(design.max_m * 1000, 3),
        "centres_mm": [np.round(j.centre_m * 1000, 2).tolist() for j in design.joints],
        "link_lengths_mm": [round(link.length_m * 1000, 2) for link in design.links if link.name == "link"],
        "links": links_table(design).to_dict(orient="records"),
        "range_needed_deg": [_ranges_deg(j.axes, j.axis_needed_rad, j.range_needed_rad) for j in design.joints],
        "range_allowed_deg": [_ranges_deg(j.axes, j.axis_allowed_rad, j.range_allowed_rad) for j in design.joints],
    }


def _ranges_deg(axes: tuple[str, ...], per_axis: tuple[tuple[float, float], ...],
                planar: tuple[float, float]) -> list[float] | dict[str, list[float]]:
    """A joint's range in degrees: [lo, hi] in a planar spine, per axis in a 3D one."""
    def deg(r: tuple[float, float]) -> list[float]:
        return [round(float(np.rad2deg(r[0])), 3), round(float(np.rad2deg(r[1])), 3)]

    return {a: deg(r) for a, r in zip(axes, per_axis)} if axes else deg(planar)


def _robot_block(study: Study, chain: Chain, origin: np.ndarray, trial_q: list[np.ndarray]) -> dict:
    """What the exports need without the recordings: the robot's geometry
    (joint centres and virtual markers in the rest posture, relative to the
    base marker), the fitted angles of every trial, the data's provenance and
    the hardware settings."""
    motion = []
    for t, q in zip(study.trials, trial_q):
        motion.append({"trial": t.name, "subject": t.subject, "motion": t.motion, "rate_hz": float(t.trial.rate_hz),
                       "n_frames": int(len(q)), "angles_deg": np.round(np.rad2deg(q), 6).tolist()})
    hardware = study.spec.hardware.model_dump(mode="json")
    if hardware.get("catalog"):
        hardware["catalog"] = str(study.spec.resolve(hardware["catalog"]).resolve())
    return {
        "origin_mm": np.round(origin * 1000, 6).tolist(),
        "robot": {"centres_mm": np.round((chain.centres - origin) * 1000, 6).tolist(),
                  "markers_mm": np.round((chain.shape - origin) * 1000, 6).tolist(),
                  "starts": list(chain.structure.starts), **_spatial_robot(study, chain)},
        "motion": motion,
        "data": [{"trial": t.name, "subject": t.subject, "file": str(t.path), "format": t.trial.meta.get("format"),
                  "sha256": file_sha256(t.path), "n_frames": int(len(t.xy)), "rate_hz": float(t.trial.rate_hz),
                  "missing_pct": round(100 * float(np.isnan(t.xy).any(axis=-1).mean()), 3)}
                 for t in study.trials],
        "hardware": hardware,
    }


def _spatial_robot(study: Study, chain) -> dict:
    """A 3D robot's axes, attached points' owners and point names ({} for a planar chain)."""
    axes = getattr(chain.structure, "axes", None)
    if axes is None:
        return {}
    attached = study.attached.names if study.attached is not None else ()
    return {"axes": [list(a) for a in axes], "owners": list(chain.structure.owners),
            "point_names": list(study.marker_names) + list(attached)}


def plane_record(study: Study) -> dict:
    """design.json's plane block: the setting, what it resolved to, the base
    and every frame with its orientation report."""
    return {"per": study.spec.plane.per, "per_resolved": dict(study.plane_per), "base": study.base.to_dict(),
            "frames": {k: f.to_dict() for k, f in study.frames.items()}}


def _versions() -> dict:
    """The versions the design was made with (read from the installed
    distributions: importing casadi only to ask would cost every command)."""
    return {"spinedesign": __version__, "python": platform.python_version(), "numpy": np.__version__,
            **{name: metadata.version(name) for name in ("scipy", "numba", "casadi")},
            "pandas": pd.__version__, "matplotlib": metadata.version("matplotlib")}

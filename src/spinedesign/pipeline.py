"""The pipeline of ``spinedesign optimize``, stage by stage: the study is
searched in its mode, the chosen structure dimensioned and checked against
its constraints, recorded as design.json, read back as the robot and sized.
The sweep runs the same stages for every case (:mod:`spinedesign.sweep.run`).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from spinedesign.dimension.spine import SpineDesign, check_design
from spinedesign.errors import DataError, SizingError
from spinedesign.modes import for_problem
from spinedesign.modes.base import ModeResult
from spinedesign.outputs.record import design_record
from spinedesign.outputs.exports import render_exports
from spinedesign.outputs.spatial_outputs import render_spatial_exports
from spinedesign.robot.description import Robot
from spinedesign.robot.designs import robot_from_dict, size_any
from spinedesign.robot.sizing import Catalog, Sizing, load_catalog
from spinedesign.robot.spatial import SpatialRobot
from spinedesign.study.problem import ProblemSpec
from spinedesign.study.study import Study

#: A chosen design whose RMS marker error exceeds this fraction of the spine's
#: length is not a fit of a spine but of wrong data; it is neither sized nor
#: written. (Measured on the shared recordings: chains fit to 0.3-3 % of the
#: spine in design mode; paper mode's rigid copies reach 5.6 % on Millard's
#: stoop lifts, where the skin stretches; a fixed base under a moving pelvis
#: gives 6-600 %.)
MAX_RMS_FRACTION = 0.10


def study_catalog(spec: ProblemSpec) -> Catalog:
    """The parts catalogue a problem names (the shipped one by default)."""
    return load_catalog(spec.resolve(spec.hardware.catalog) if spec.hardware.catalog else None)


def search_study(study: Study, progress: Callable[[int, int], None] | None = None) -> ModeResult:
    """Search the structures of a study in its mode (or fit the one given)."""
    return for_problem(study.spec).search(study, progress)


def dimension(study: Study, result: ModeResult) -> SpineDesign:
    """The chosen structure of a search as a dimensioned spine."""
    return for_problem(study.spec).dimension(study, result)


def finish(study: Study, result: ModeResult, design: SpineDesign, catalog: Catalog,
           allow_shortfall: bool) -> tuple[dict, Robot, Sizing]:
    """Check a design against its constraints, make its design.json record,
    read it back as the robot and size the robot's actuators."""
    check_design(design)
    check_plausible(study, design)
    record = design_record(study, result, design)
    robot = robot_from_dict(record, where="the fitted design")
    return record, robot, sized(robot, catalog, allow_shortfall)


def render_robot(robot: Robot | SpatialRobot, sizing, kinds: list[str] | tuple[str, ...], folder, catalog: Catalog) -> None:
    """Render the manufacturing outputs ``kinds`` of a sized robot, planar or 3D, into ``folder``."""
    if isinstance(robot, SpatialRobot):
        render_spatial_exports(robot, sizing, kinds, folder, catalog=catalog)
    else:
        render_exports(robot, sizing, kinds, folder)


def check_plausible(study: Study, design: SpineDesign) -> None:
    """DataError when the chosen design's error is a large fraction of the
    spine: the data, not the chain, are likely wrong."""
    length = float(np.linalg.norm(np.diff(study.reference, axis=0), axis=1).sum())
    if design.rms_m > MAX_RMS_FRACTION * length:
        base = study.base
        raise DataError(
            f"{study.name}: the best fit leaves {design.rms_m * 1000:.1f} mm RMS, "
            f"{design.rms_m / length:.0%} of the {length * 1000:.0f} mm spine (at most "
            f"{MAX_RMS_FRACTION:.0%} is plausible); check the base (now {base.kind}; the bottom marker travels "
            f"{base.travel_m * 1000:.0f} mm), the plane (per {', '.join(sorted(set(study.plane_per.values())))}), "
            "the units, and that the markers run bottom to top along the back")


def sized(robot: Robot | SpatialRobot, catalog: Catalog, allow_shortfall: bool) -> Sizing:
    """Size the robot's actuators; SizingError on a shortfall unless allowed
    (then the outputs carry the flags)."""
    sizing = size_any(robot, catalog)
    if not sizing.ok and not allow_shortfall:
        more = f" (and {len(sizing.shortfalls) - 1} more)" if len(sizing.shortfalls) > 1 else ""
        raise SizingError(f"{sizing.shortfalls[0]}{more}; use a hardware.catalog with stronger parts, lighten the "
                          "payload, or sizing.allow_shortfall to write the outputs flagged",
                          settings=("hardware.catalog", "sizing.allow_shortfall"))
    return sizing

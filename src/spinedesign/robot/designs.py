"""design.json to the robot, planar or 3D: a 3D design (``"dimensions": 3``)
is read by :mod:`.spatial`, every other by :mod:`.description`; each robot
is sized by its own stage."""

from __future__ import annotations

from pathlib import Path

from spinedesign.robot.description import Robot, design_from_dict, read_design_json
from spinedesign.robot.sizing import Catalog, Sizing, size_robot
from spinedesign.robot.spatial import SpatialRobot, is_spatial_design, size as size_spatial_robot
from spinedesign.robot.spatial import spatial_robot_from_dict
from spinedesign.robot.spatial_sizing import SpatialSizing


def robot_from_dict(raw: dict, where: str = "design") -> Robot | SpatialRobot:
    """The robot a design dict describes (DataError naming ``where`` and the key if it is broken)."""
    return spatial_robot_from_dict(raw, where) if is_spatial_design(raw) else design_from_dict(raw, where)


def load_robot(path: str | Path) -> Robot | SpatialRobot:
    """Read and check a design.json, planar or 3D."""
    return robot_from_dict(read_design_json(path), where=str(path))


def size_any(robot: Robot | SpatialRobot, catalog: Catalog) -> Sizing | SpatialSizing:
    """Size a robot's actuators: per joint (planar) or per joint axis (3D)."""
    if isinstance(robot, SpatialRobot):
        return size_spatial_robot(robot, catalog)
    return size_robot(robot, catalog)

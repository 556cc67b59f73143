"""Workcell: the one typed, validated description that drives training, simulation and the studio."""

from toolaware_core.workcell.checks import BUILTIN_ROBOTS, check_workcell, resolve_urdf_path
from toolaware_core.workcell.io import (
    dump_workcell,
    load_workcell,
    save_workcell,
    workcell_from_dict,
    workcell_hash,
    workcell_to_dict,
)
from toolaware_core.workcell.schema import (
    CameraConfig,
    ControlConfig,
    FixtureConfig,
    JointLimitOverride,
    LimitsConfig,
    ObstacleRandomization,
    Pose,
    RobotConfig,
    SceneObstacle,
    TargetSampling,
    ToolBox,
    ToolRanges,
    Workcell,
    WorkspaceConfig,
)

__all__ = [
    "BUILTIN_ROBOTS",
    "CameraConfig",
    "ControlConfig",
    "FixtureConfig",
    "JointLimitOverride",
    "LimitsConfig",
    "ObstacleRandomization",
    "Pose",
    "RobotConfig",
    "SceneObstacle",
    "TargetSampling",
    "ToolBox",
    "ToolRanges",
    "Workcell",
    "WorkspaceConfig",
    "check_workcell",
    "dump_workcell",
    "load_workcell",
    "resolve_urdf_path",
    "save_workcell",
    "workcell_from_dict",
    "workcell_hash",
    "workcell_to_dict",
]

"""Drivers: the RobotDriver and DepthSource protocols, and their simulated implementations."""

from toolaware_core.drivers.base import DepthSource, JointState, PointCloud, RobotDriver

__all__ = ["DepthSource", "JointState", "PointCloud", "RobotDriver"]

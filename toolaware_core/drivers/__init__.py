"""Drivers: the RobotDriver and DepthSource protocols, and their implementations.

- :mod:`~toolaware_core.drivers.sim`: the MuJoCo simulation.
- :mod:`~toolaware_core.drivers.indy`: Neuromeka Indy7 over IndyDCP3 (extra ``indy``);
  :mod:`~toolaware_core.drivers.fake_indy`: a fake controller speaking the same protocol.
- :mod:`~toolaware_core.drivers.realsense`: Intel RealSense depth (extra ``realsense``);
  :mod:`~toolaware_core.drivers.recorded`: recorded clouds replayed live.
- :mod:`~toolaware_core.drivers.calibration`: camera extrinsics from a flange marker.
- :mod:`~toolaware_core.drivers.real_loop`: the real control loop (dry run, speed scale, dead-man).

Only the protocols and errors are imported here; each driver imports its vendor package when built.
"""

from toolaware_core.drivers.base import DepthSource, JointState, PointCloud, RobotDriver
from toolaware_core.drivers.errors import (
    CameraError,
    DriverError,
    DriverNotInstalled,
    RobotConnectionError,
    RobotFaultError,
    RobotTimeoutError,
)

__all__ = [
    "CameraError",
    "DepthSource",
    "DriverError",
    "DriverNotInstalled",
    "JointState",
    "PointCloud",
    "RobotConnectionError",
    "RobotDriver",
    "RobotFaultError",
    "RobotTimeoutError",
]

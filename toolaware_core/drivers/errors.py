"""Errors of the hardware drivers: every one names the device, what failed and what would be allowed.

The real loop (:mod:`toolaware_core.drivers.real_loop`) catches :class:`DriverError`, commands a hold
and reports the error; nothing below ever leaves the arm moving on its last target silently.
"""

from __future__ import annotations

from toolaware_core.errors import ToolawareError


class DriverError(ToolawareError):
    """A robot or camera driver failed."""


class DriverNotInstalled(DriverError, ImportError):
    """The optional package a driver needs is missing; the message gives the install command."""


class RobotConnectionError(DriverError, ConnectionError):
    """The robot controller cannot be reached, or the connection dropped."""


class RobotTimeoutError(DriverError, TimeoutError):
    """The robot controller did not answer within the deadline."""


class RobotFaultError(DriverError):
    """The robot reports an error state (violation, collision, stop) or refused a command."""


class CameraError(DriverError):
    """The depth camera failed or gave a frame that does not fit the workcell camera."""

"""The exception hierarchy of Toolaware.

Every error names what was wrong, the value that was given and what is allowed, so that a person
commissioning a cell can fix the input without reading the source.
"""

from __future__ import annotations


class ToolawareError(Exception):
    """Base class of every error raised on purpose by Toolaware."""


class WorkcellError(ToolawareError, ValueError):
    """A workcell description is invalid.

    Attributes:
        field: dotted path of the offending field, e.g. ``cameras[0].resolution``.
        value: the value that was given.
        allowed: what would have been accepted.
    """

    def __init__(self, field: str, value: object, allowed: str) -> None:
        self.field = field
        self.value = value
        self.allowed = allowed
        super().__init__(f"{field}: got {value!r}; allowed: {allowed}")


class RobotModelError(ToolawareError):
    """A robot description cannot be loaded or is inconsistent."""


class KinematicsError(ToolawareError):
    """An inverse-kinematics request failed (unreachable target, bad input)."""


class BundleError(ToolawareError):
    """A model bundle is missing, corrupt, or made for another workcell."""


class ControllerFault(ToolawareError):
    """The runtime controller refused an input; the robot is commanded to hold."""

"""Errors of the job manager; each names the field, the value and what is allowed."""

from __future__ import annotations

from toolaware_core.errors import ToolawareError


class JobError(ToolawareError):
    """A job request cannot be honoured (unknown job, wrong state, bad parameter)."""


class JobParamError(JobError, ValueError):
    """A job parameter is invalid.

    Attributes:
        field: name of the parameter, e.g. ``budget_minutes``.
        value: the value that was given.
        allowed: what would have been accepted.
    """

    def __init__(self, field: str, value: object, allowed: str) -> None:
        self.field = field
        self.value = value
        self.allowed = allowed
        super().__init__(f"{field}: got {value!r}; allowed: {allowed}")


class JobNotFound(JobError, KeyError):
    """No job has the given id."""

    def __init__(self, job_id: str) -> None:
        self.job_id = job_id
        super().__init__(f"job {job_id!r} not found")

    def __str__(self) -> str:
        return f"job {self.job_id!r} not found"


class JobStateError(JobError):
    """The job is in a state that does not allow the request (e.g. cancelling a finished job)."""

"""Wrist-roll unwinding: take the flange's roll the long way round when the short way hits a joint limit.

A pose error's rotation is the shortest one (at most pi). The last joint of a 6-axis arm turns the flange
about its own axis, and its range is often wider than a full turn (the Indy7's is +-3.75 rad). When the
shortest roll would push that joint past its limit, every Jacobian-based IK stalls at the limit with the
roll error left (measured on the default workcell: 11 of 100 evaluation episodes of the nominal IK ended
that way). The same flange orientation is also reached 2 pi the other way, inside the range.

:func:`unwind_roll` changes the angular error's component about the last joint's axis, ``roll = w . a``,
to ``roll -+ 2 pi`` when ``q_last + roll`` leaves ``[lower + margin, upper - margin]`` and
``q_last + roll -+ 2 pi`` stays inside. The error then points the long way round, and the IK turns the
joint away from its limit; once the remaining roll passes pi the shortest rotation is that way too and the
correction stops by itself. When both ways end outside the range (a range under a full turn), nothing
changes. Everything else of the IK (gains, caps, damping) is unchanged.

The numpy version serves the pinocchio-based runtime IK, the torch version the batched world and the switch.
"""

from __future__ import annotations

import math

import numpy as np
import torch

TWO_PI = 2.0 * math.pi


def unwind_roll(
    w: torch.Tensor,
    axis: torch.Tensor,
    q_last: torch.Tensor,
    lower: float | torch.Tensor,
    upper: float | torch.Tensor,
    margin: float = 0.0,
    tol: float = 1e-3,
) -> torch.Tensor:
    """Angular errors (N, 3) with the roll about ``axis`` unwound (module docstring).

    Args:
        w: (N, 3) rotation error (target relative to current) in base axes [rad].
        axis: (N, 3) unit axis of the last joint in base axes (the Jacobian's angular column).
        q_last: (N,) position of the last joint [rad].
        lower, upper: its limits [rad]; margin: the IK's distance to keep from them [rad].
        tol: how far past the limit the short way must end before it is unwound [rad] (a residual
            within it is left to the IK's clamp, so a converged IK at the limit stays put).
    """
    roll = (w * axis).sum(-1)
    end = q_last + roll
    lo = lower + margin
    hi = upper - margin
    over = (end > hi + tol) & (end - TWO_PI >= lo)
    under = (end < lo - tol) & (end + TWO_PI <= hi)
    shift = (under.to(w.dtype) - over.to(w.dtype)) * TWO_PI
    return w + shift[..., None] * axis


def unwind_roll_np(
    w: np.ndarray,
    axis: np.ndarray,
    q_last: float,
    lower: float,
    upper: float,
    margin: float = 0.0,
    tol: float = 1e-3,
) -> np.ndarray:
    """:func:`unwind_roll` for one robot: ``w`` (3,), ``axis`` (3,) in base axes, the last joint's ``q_last``."""
    end = float(q_last + w @ axis)
    lo, hi = lower + margin, upper - margin
    if end > hi + tol and end - TWO_PI >= lo:
        return np.asarray(w - TWO_PI * axis)
    if end < lo - tol and end + TWO_PI <= hi:
        return np.asarray(w + TWO_PI * axis)
    return np.asarray(w)


__all__ = ["TWO_PI", "unwind_roll", "unwind_roll_np"]

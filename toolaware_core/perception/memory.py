"""The occupancy memory: what a tick's prediction leaves for the next tick's ``prev_occ`` input.

The paper's model runs closed loop: the whole predicted occupancy is the next tick's memory. Its
predictions for cells no camera sees feed back tick after tick, and the remembered obstacles smear
(docs/perception.md, session 5: most of the occluded-cell errors are cells next to an occupied one).
With ``PerceptionConfig.memory_hold`` the memory holds each cell's prediction from the last frame
that *saw* it: cells the observation grid marks seen (a return, or seen free) take this tick's
prediction, the others keep what the memory had. The model's output for a hidden cell is still its
own (it reads the held memory, the cell's neighbourhood and, with ``visibility_input``, that the cell
is hidden); only the loop changes. Session 17 measured the change (docs/perception.md).
"""

from __future__ import annotations

from typing import Any

import torch


def memory_holds(model: Any) -> bool:
    """Whether ``model`` (a PerceptionModel or a FrozenPerception) keeps the held memory."""
    cfg = getattr(model, "config", None)
    return bool(getattr(cfg, "memory_hold", False))


def next_memory(
    hold: bool, occupancy: torch.Tensor, voxels: torch.Tensor, memory: torch.Tensor
) -> torch.Tensor:
    """The next tick's memory (N, nx, ny, nz).

    Args:
        hold: the model's ``config.memory_hold``; False: ``occupancy`` itself (the closed loop).
        occupancy: this tick's predicted probabilities.
        voxels: this tick's observation grid (``UNSEEN`` = -1 where no camera saw the cell).
        memory: the memory this tick read.
    """
    if not hold:
        return occupancy
    return torch.where(voxels >= 0, occupancy, memory.to(occupancy.dtype))

"""Env blocks for the CPU: the perception's batched passes over (N, C, M) tensors are memory-bound there,
so a large batch runs faster in blocks whose tensors stay in the cache (the same function).

Measured on this project's 2-core VM (one thread, the shipped bundle, 400 envs; session 20), the model's
forward, 12 calls each, interleaved: 251-422 ms in blocks of 32, 249-363 in blocks of 64, 280-436 in
blocks of 128, 601-741 in one pass. The capsule distances alone: 137-211 ms in one pass, 45-46 ms in
blocks of 32.
"""

from __future__ import annotations

import torch

CPU_BLOCK_ENVS = 32
"""Envs per block on the CPU."""


def cpu_blocks(n: int, device: torch.device) -> list[slice] | None:
    """The blocks of a batch of ``n`` envs on ``device``: None where one pass is the way (a GPU, or at
    most :data:`CPU_BLOCK_ENVS` envs)."""
    if device.type != "cpu" or n <= CPU_BLOCK_ENVS:
        return None
    return [slice(i, min(i + CPU_BLOCK_ENVS, n)) for i in range(0, n, CPU_BLOCK_ENVS)]

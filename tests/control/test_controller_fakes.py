"""Small stand-ins for the perception model and the policy (same call signatures)."""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class FakeOut:
    latent: torch.Tensor
    occ_logits: torch.Tensor
    v_body: torch.Tensor
    v_tool: torch.Tensor


class FakePerception(torch.nn.Module):
    """Occupancy = voxels OR previous occupancy; critic values set by the test; records its inputs."""

    def __init__(self, v_body: float = 0.1, v_tool: float = 0.1, latent_dim: int = 8) -> None:
        super().__init__()
        self.v_body, self.v_tool, self.latent_dim = v_body, v_tool, latent_dim
        self.calls: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []

    def forward(self, voxels: torch.Tensor, prev_occ: torch.Tensor, proprio: torch.Tensor) -> FakeOut:
        self.calls.append((voxels.clone(), prev_occ.clone(), proprio.clone()))
        occ = torch.maximum(voxels, (prev_occ > 0.5).float())
        n = voxels.shape[0]
        return FakeOut(
            latent=torch.zeros(n, self.latent_dim),
            occ_logits=(occ * 2 - 1) * 20.0,
            v_body=torch.full((n,), self.v_body),
            v_tool=torch.full((n,), self.v_tool),
        )


class FakePolicy(torch.nn.Module):
    """A constant joint residual."""

    def __init__(self, a: list[float]) -> None:
        super().__init__()
        self.a = torch.tensor([a], dtype=torch.float32)

    def act(self, latent: torch.Tensor, proprio: torch.Tensor, deterministic: bool = True) -> torch.Tensor:
        return self.a.expand(latent.shape[0], -1)

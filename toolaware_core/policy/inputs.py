"""Optional observation inputs of the evasion policy, beyond latent, proprio and pose-error features.

Three inputs can be switched on per policy (``P3OConfig.policy_inputs``, recorded in the bundle):

- ``"ik_step"`` (nq): the step the nominal differential IK would take this tick, in the policy's
  normalized action units (``(q_ik - q) / action_scale``, clipped to [-1, 1]). It is a function of the
  proprio vector and the robot model, as the pose-error features are, so the policy observes nothing
  the paper's observation does not contain; it makes "track the target" the identity on one input, so
  the network's capacity goes to when and how to depart from it. A one-off supervised test (docs/policy.md,
  session 8) found that without it a network on the policy's observation fitted the teacher's actions
  on the training episodes but not on held-out ones (held-out error about the actions' variance).
- ``"clearance"`` (3 (C + 1)): :func:`toolaware_core.perception.clearance.perceived_clearances` of the
  frozen perception model, per capsule and tool box.
- ``"closing"`` (C + 1): :class:`toolaware_core.perception.clearance.ClosingSpeed`, the closing speed of
  the perceived obstacles toward each capsule and the tool box averaged over ``CLOSING_TAU_S`` [m/s]. One
  tick's ``memory - pred`` difference is as coarse as a cell; the perceived teacher with closing speeds
  (docs/policy.md, session 10) decides on this average, which a feed-forward policy cannot form from one
  tick. It needs the perception's state across ticks (:meth:`PerceptionMemory.track_closing`, and the
  runtime controller's own estimate).

At run time :class:`NominalStep` computes the same IK step as the training world's nominal controller
(:func:`toolaware_core.world.nominal_ik.diff_ik_step_batched` with the world's default gains).
"""

from __future__ import annotations

from typing import Any

import torch

from toolaware_core.errors import ToolawareError
from toolaware_core.perception.clearance import clearance_dim
from toolaware_core.robot.fk_torch import BatchedKinematics
from toolaware_core.workcell.schema import Workcell
from toolaware_core.world.config import WorldConfig
from toolaware_core.world.nominal_ik import NominalIKConfig, diff_ik_step_batched, nominal_ik_config

POLICY_INPUTS = ("ik_step", "clearance", "closing")
"""The optional inputs, in the order they are appended to the observation."""

CLOSING_TAU_S = 0.5
"""Averaging time of the ``closing`` input [s] (the perceived teacher's default, ``TeacherConfig``)."""


def check_inputs(names: tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """The names in canonical order; ToolawareError naming the allowed ones for an unknown or repeated name."""
    names = tuple(str(n) for n in names)
    bad = [n for n in names if n not in POLICY_INPUTS]
    if bad or len(set(names)) != len(names):
        raise ToolawareError(
            f"policy inputs: got {list(names)}; allowed: any of {list(POLICY_INPUTS)}, each once"
        )
    return tuple(n for n in POLICY_INPUTS if n in names)


def inputs_dim(names: tuple[str, ...], nq: int, num_capsules: int) -> int:
    """Length of the extra observation for these inputs."""
    dims = {"ik_step": nq, "clearance": clearance_dim(num_capsules), "closing": num_capsules + 1}
    return sum(dims[n] for n in check_inputs(names))


def input_columns(names: tuple[str, ...], nq: int, num_capsules: int) -> dict[str, slice]:
    """Where each input of ``names`` lies in the extra observation (offsets from its start)."""
    out, o = {}, 0
    for n in check_inputs(names):
        d = inputs_dim((n,), nq, num_capsules)
        out[n] = slice(o, o + d)
        o += d
    return out


def policy_inputs(
    names: tuple[str, ...],
    *,
    q: torch.Tensor,
    q_ik: torch.Tensor | None,
    action_scale: torch.Tensor,
    clearance: torch.Tensor | None,
    closing: torch.Tensor | None = None,
) -> torch.Tensor | None:
    """The extra observation (N, inputs_dim) for ``names`` (None when there are none).

    Args:
        q: (N, nq) joint positions [rad]; q_ik: (N, nq) the nominal IK's q_des (needed for ``ik_step``);
        action_scale: (nq,) the policy's residual bound [rad]; clearance: (N, 3 (C + 1)) perceived
        clearances (needed for ``clearance``); closing: (N, C + 1) closing speeds [m/s] (needed for
        ``closing``).
    """
    parts = []
    for n in names:
        if n == "ik_step":
            if q_ik is None:
                raise ToolawareError("policy input ik_step: no nominal IK step was given")
            parts.append(((q_ik - q) / action_scale).clamp(-1.0, 1.0))
        elif n == "clearance":
            if clearance is None:
                raise ToolawareError("policy input clearance: no perceived clearances were given")
            parts.append(clearance)
        elif n == "closing":
            if closing is None:
                raise ToolawareError("policy input closing: no closing-speed estimate was given")
            parts.append(closing)
        else:
            raise ToolawareError(f"policy input: got {n!r}; allowed: {list(POLICY_INPUTS)}")
    return torch.cat(parts, dim=-1) if parts else None


class _NominalStepModule(torch.nn.Module):
    """:class:`NominalStep`'s eager step as a module, to trace."""

    def __init__(self, step: NominalStep) -> None:
        super().__init__()
        self.step = step

    def forward(self, q: torch.Tensor, T_base_target: torch.Tensor) -> torch.Tensor:
        return self.step.eager(q, T_base_target)


class NominalStep:
    """The training world's nominal differential-IK step, for the ``ik_step`` input at run time.

    Args:
        workcell: the cell (its speed limits set the IK's caps, as in the training world).
        chain: its :class:`~toolaware_core.robot.chain.KinematicChain`.
        cfg: the IK's gains; default: those of the default training world (``WorldConfig``).
        freeze: also trace the step at batch 1 into a frozen graph (``perception.frozen_graph``), which
            serves calls of one robot (the runtime controller's; about half the eager time on a CPU).
    """

    def __init__(
        self, workcell: Workcell, chain: Any, cfg: NominalIKConfig | None = None, freeze: bool = False
    ) -> None:
        self.kin = BatchedKinematics(chain, device="cpu", dtype=torch.float32)
        world = WorldConfig()
        self.cfg = (
            cfg if cfg is not None else nominal_ik_config(workcell, world.ik_gain, world.ik_speed_margin)
        )
        self.dt = float(workcell.dt)
        f = torch.float32
        self.q_lower = torch.as_tensor(chain.q_lower, dtype=f)
        self.q_upper = torch.as_tensor(chain.q_upper, dtype=f)
        self.dq_max = torch.as_tensor(chain.dq_max, dtype=f)
        self.frozen: Any = None
        """The batch-1 frozen graph (``freeze``), else None."""
        if freeze:
            from toolaware_core.perception.frozen_graph import freeze as freeze_graph

            q0 = torch.as_tensor(chain.q_home, dtype=f)[None]
            T0 = self.kin.jacobian(q0)[0]
            self.frozen = freeze_graph(_NominalStepModule(self), (q0, T0))

    @torch.no_grad()
    def __call__(self, q: torch.Tensor, T_base_target: torch.Tensor) -> torch.Tensor:
        """q_des (N, nq) of the nominal IK from q (N, nq) toward T_base_target (N, 4, 4) (base frame)."""
        if self.frozen is not None and q.shape[0] == 1:
            return self.frozen(q.float(), T_base_target.float())  # type: ignore[no-any-return]
        return self.eager(q, T_base_target)

    @torch.no_grad()
    def eager(self, q: torch.Tensor, T_base_target: torch.Tensor) -> torch.Tensor:
        """The step by the torch ops themselves (any N)."""
        return diff_ik_step_batched(
            self.kin,
            q.float(),
            T_base_target.float(),
            self.dt,
            self.q_lower,
            self.q_upper,
            self.dq_max,
            self.cfg,
        )


__all__ = [
    "CLOSING_TAU_S",
    "NominalStep",
    "POLICY_INPUTS",
    "check_inputs",
    "input_columns",
    "inputs_dim",
    "policy_inputs",
]

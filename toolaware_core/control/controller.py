"""The tool-aware runtime controller (paper, System Overview).

One tick (:meth:`ToolAwareController.compute`):

1. check the inputs (finite numbers, a fresh cloud) - a fault holds the last safe command;
2. voxelize the cloud into the workspace grid;
3. run the perception model on (voxels, previous occupancy, proprioception) -> latent, occupancy,
   V_body, V_tool; the policy maps (latent, proprio) to a joint residual a;
4. the switch: V = max(V_body, V_tool) in Protective mode (the tool box counts as body), V = V_body in
   Engage mode (the tool may touch). If V < ``control.critic_threshold`` the iterative IK refines toward
   the target from the seed q + a (precision); otherwise q + a is used directly (evasion);
5. limits: the command moves at most ``joint_speed_fraction * dq_max`` per joint and ``ee_speed`` at
   the flange from the last command, and stays inside the position limits.

Mode, tool box and target may change on any tick; they enter the proprioception of that tick.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from toolaware_core.control.inputs import (
    Branch,
    ControlCommand,
    ControlInput,
    Diagnostics,
    FaultCode,
    ModeName,
)
from toolaware_core.control.kin_backend import RuntimeKinematics, runtime_kinematics
from toolaware_core.control.limits import StepLimiter
from toolaware_core.errors import BundleError, ControllerFault, ToolawareError
from toolaware_core.perception.clearance import ClosingSpeed, clearance_inputs
from toolaware_core.perception.features import (
    JOINT_HISTORY,
    MODE_ENGAGE,
    MODE_PROTECTIVE,
    proprio_dim,
    target_velocity,
)
from toolaware_core.perception.memory import memory_holds, next_memory
from toolaware_core.perception.motion import CellHistory, perceive
from toolaware_core.perception.visibility import DepthVisibility, PointsVisibility, observation_grid
from toolaware_core.perception.voxelizer import (
    Backend,
    DepthVoxelizer,
    VoxelGridSpec,
    Voxelizer,
    auto_pixel_stride,
    depth_to_points,
    voxelize_torch,
)
from toolaware_core.policy.inputs import CLOSING_TAU_S, NominalStep, policy_inputs
from toolaware_core.workcell.io import workcell_hash
from toolaware_core.workcell.schema import ToolBox, Workcell

MODES: tuple[ModeName, ...] = ("engage", "protective")


@dataclass(frozen=True)
class ControllerConfig:
    """Options of :class:`ToolAwareController`."""

    device: str = "cpu"
    """Torch device of the voxelizer (torch backend) and the networks: ``cpu`` or ``cuda``."""
    voxel_backend: Backend = "warp"
    """Voxelizer on the CPU: ``warp`` (fastest), ``numpy`` or ``torch``; on CUDA torch is used."""
    critic_threshold: float | None = None
    """Switch threshold; None takes ``workcell.control.critic_threshold`` (paper: 0.8)."""
    drop_nonfinite_points: bool = False
    """True drops NaN/inf points (some cameras mark invalid pixels so); False treats them as a fault."""
    depth_pixel_stride: int | None = None
    """Voxelize every k-th row and column of a depth image; None picks the largest k that keeps four
    rays per voxel width at the far corner of the workspace (``auto_pixel_stride``: 2 for the
    default cell's 640 x 480 camera, a quarter of the pixels; the training cameras cast fewer)."""
    freeze: bool = True
    """On the CPU, run a bundle's PerceptionModel as a traced, frozen TorchScript copy
    (``FrozenPerception``: same outputs, less dispatch overhead at batch 1)."""
    switch_guard_cost: float | None = None
    """Guard the switch (docs/policy.md, session 12): the policy also acts where the perceived teacher's
    check of the nominal IK step fails, its cost above this (0: any clearance penalty;
    :mod:`toolaware_core.policy.guard`); None: the paper's switch, the critic alone. Needs a perception
    model with the self-distance channel."""
    switch_guard_hold_s: float = 0.0
    """With ``switch_guard_cost``: once fired, the guard stays on this long [s]."""
    switch_guard_near_points: bool = False
    """With ``switch_guard_cost``: the guard also sees the cloud's obstacle returns next to the robot
    (robot and tool points removed with the robot model at the joints of the cloud's capture time, from
    the joint history: :mod:`toolaware_core.perception.near_points`); needs ``points`` in the input (a
    depth image alone gives the cells only)."""
    torch_threads: int | None = 1
    """torch.set_num_threads at construction (process-wide); None leaves it. One thread: the
    networks are small, and on a busy 2-core machine two intra-op threads made one inference take
    0.38 s instead of 2 ms (OpenMP threads spinning against each other)."""


def _load_bundle(bundle: object, workcell: Workcell) -> object:
    """A ModelBundle from a path or an object, checked against the workcell hash."""
    if isinstance(bundle, (str, Path)):
        from toolaware_core.perception.bundle import ModelBundle  # type: ignore[import-not-found]

        return ModelBundle.load(Path(bundle), workcell)
    got = getattr(bundle, "workcell_hash", None)
    want = workcell_hash(workcell)
    if got != want:
        raise BundleError(
            f"model bundle workcell_hash: got {got!r}; allowed: {want!r} (the hash of workcell "
            f"{workcell.name!r}); train a bundle for this workcell or load the matching workcell"
        )
    return bundle


def _bundle_policy(bundle: object, device: torch.device) -> Any:
    """The bundle's policy: a module as is, a policy section (plain dict) rebuilt, None when absent."""
    sec = getattr(bundle, "policy", None)
    if not sec:
        return None
    if isinstance(sec, dict):
        from toolaware_core.policy.bundle_io import load_policy

        return load_policy(bundle, device)
    return sec


def _frozen(perception: Any) -> Any:
    """A FrozenPerception of a PerceptionModel (other modules, e.g. test fakes, are returned as given)."""
    try:
        from toolaware_core.perception.model import FrozenPerception, PerceptionModel
    except ImportError:  # pragma: no cover - an older perception package
        return perception
    if not isinstance(perception, PerceptionModel):
        return perception
    return FrozenPerception(perception)


class _PolicyMean(torch.nn.Module):
    """The deterministic action of a ``Policy`` as one traceable function: ``act(latent, proprio,
    deterministic=True, extra=extra)`` is ``to_residual(mean)`` of the actor's distribution, whose mean is
    the actor MLP's output (no Normal object, no Python in the traced graph). ``extra`` (1, E) holds the
    policy's optional inputs; (1, 0) for a policy without them."""

    def __init__(self, policy: Any) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, latent: torch.Tensor, proprio: torch.Tensor, extra: torch.Tensor) -> torch.Tensor:
        p = self.policy
        return p.to_residual(p.ac.actor(p.obs(latent, proprio, extra)))  # type: ignore[no-any-return]


def _frozen_policy(policy: Any, latent_dim: int, proprio_dim: int) -> Any:
    """A traced, frozen deterministic action ``fn(latent, proprio, extra) -> a`` of a ``Policy``; None for
    other policies (test fakes), which keep ``act``."""
    try:
        from toolaware_core.policy.actor_critic import Policy
    except ImportError:  # pragma: no cover
        return None
    if not isinstance(policy, Policy):
        return None
    import copy

    from toolaware_core.perception.frozen_graph import freeze

    m = _PolicyMean(copy.deepcopy(policy).cpu().eval()).eval()
    ex = (torch.zeros(1, latent_dim), torch.zeros(1, proprio_dim), torch.zeros(1, policy.inputs_dim))
    return freeze(m, ex)


class _FusedStep(torch.nn.Module):
    """Perception (batch-1 graph) and the deterministic policy in one frozen graph: one call per
    tick, returning occupancy probabilities (1, nx, ny, nz), [V_body, V_tool] (2,) and a (1, nq).
    ``self_coefficients``: the self distance's kinematics computed outside (warp), or an empty tensor
    (the graph computes them); ``near_points`` (1, K, 3): for a critic that reads them (warp only)."""

    def __init__(self, graph: torch.nn.Module, policy_mean: torch.nn.Module, external: bool) -> None:
        super().__init__()
        self.graph = graph
        self.policy_mean = policy_mean
        self.external = external

    def forward(
        self,
        voxels: torch.Tensor,
        prev_occ: torch.Tensor,
        proprio: torch.Tensor,
        self_coefficients: torch.Tensor,
        near_points: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        k = self_coefficients if self.external else None
        z, occ, vb, vt = self.graph(voxels, prev_occ, proprio, None, k, None, near_points)
        a = self.policy_mean(z, proprio, z[:, :0])
        return torch.sigmoid(occ), torch.sigmoid(torch.cat([vb, vt])), a


class _FusedCall:
    """``(voxels, prev_occ, proprio) -> (occupancy, [V_body, V_tool], a)``: the frozen :class:`_FusedStep`
    (a :class:`~toolaware_core.perception.frozen_graph.FrozenGraph`, in the Static Runtime where it
    builds), with the self distance's kinematics in one warp launch first where warp loads (one lock
    around both)."""

    def __init__(self, fn: Any, kinematics: Any, near_rows: int = 0) -> None:
        import threading

        self._fn = fn
        self._kin = kinematics
        self._near_rows = near_rows  # rows of near points the graph takes (0: it reads none)
        from toolaware_core.perception.model import near_rows as pad_near_rows

        self._pad_near = pad_near_rows
        self._none = torch.zeros(0)
        self._lock = threading.Lock()

    def __call__(
        self,
        voxels: torch.Tensor,
        prev_occ: torch.Tensor,
        proprio: torch.Tensor,
        target_velocity: torch.Tensor | None = None,
        near_points: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``target_velocity`` (1, 3): for a path look-ahead that moves the target (warp kinematics);
        ``near_points`` (1, K, 3) world frame: for a critic that reads them (padded or cut to the graph's
        rows)."""
        if self._kin is None:
            return self._fn(voxels, prev_occ, proprio, self._none)  # type: ignore[no-any-return]
        with self._lock:
            k = self._kin(proprio, target_velocity)
            if self._near_rows:
                near = self._pad_near(near_points, 1, self._near_rows)
                return self._fn(voxels, prev_occ, proprio, k, near)  # type: ignore[no-any-return]
            return self._fn(voxels, prev_occ, proprio, k)  # type: ignore[no-any-return]


def _fused_step(perception: Any, policy: Any) -> Any:
    """The frozen :class:`_FusedStep` of a PerceptionModel that the batch-1 graph supports and a
    ``Policy`` without optional inputs, as a :class:`_FusedCall`; None otherwise (then perception and
    policy are called separately: the inputs are computed between them)."""
    try:
        from toolaware_core.perception import self_kinematics
        from toolaware_core.perception.batch1 import Batch1Graph, supports
        from toolaware_core.perception.model import FrozenPerception, PerceptionModel
        from toolaware_core.policy.actor_critic import Policy
    except ImportError:  # pragma: no cover
        return None
    if not (isinstance(perception, PerceptionModel) and supports(perception) and isinstance(policy, Policy)):
        return None
    if policy.inputs or perception.motion:  # inputs / the motion features' history come between calls
        return None
    import copy

    from toolaware_core.perception.frozen_graph import freeze

    pm = _PolicyMean(copy.deepcopy(policy).cpu().eval()).eval()
    graph = Batch1Graph(copy.deepcopy(perception).cpu().eval())
    kin = self_kinematics.SelfKinematics(graph) if graph.has_self and self_kinematics.available() else None
    if (graph.target_motion or graph.near) and kin is None:  # they enter with the warp kinematics only
        return None
    m = _FusedStep(graph, pm, kin is not None).eval()
    g = perception.grid_shape
    pr = torch.zeros(1, perception.proprio_dim)
    coef = kin(pr).clone() if kin is not None else torch.zeros(0)
    ex: tuple[torch.Tensor, ...] = (torch.zeros(1, *g), torch.zeros(1, *g), pr, coef)
    rows = FrozenPerception.NEAR_POINTS if graph.near else 0
    if rows:
        ex = (*ex, torch.rand(1, rows, 3))
    return _FusedCall(freeze(m, ex), kin, rows)


def _untrained(workcell: Workcell) -> object:
    try:
        from toolaware_core.perception.bundle import ModelBundle
    except ImportError as e:  # pragma: no cover - until issue 4 lands
        raise ToolawareError(
            "ToolAwareController needs a perception model: pass bundle=<path or ModelBundle> or "
            "perception=<module with forward(voxels, prev_occ, proprio)>"
        ) from e
    return ModelBundle.untrained(workcell)


class ToolAwareController:
    """The learned-critic switch between IK refinement and the RL policy, with limits and faults.

    Args:
        workcell: the cell (grid, limits, threshold, cloud age, tool and mode at start).
        bundle: a ModelBundle, a path to one, or None (an untrained bundle, for plumbing).
        perception: a perception model to use instead of the bundle's (forward signature of
            ``PerceptionModel``); tests pass small fakes.
        policy: a policy with ``act(latent, proprio, deterministic=True)``; None takes the bundle's,
            and without one the residual is zero (the RL branch then stops the arm).
        robot: a RobotModel (pinocchio) or KinematicChain (numpy); None loads the workcell's robot.
        config: options.

    Raises:
        BundleError: the bundle was made for another workcell (its hash differs).
    """

    name = "ours"

    def __init__(
        self,
        workcell: Workcell,
        bundle: object | str | Path | None = None,
        *,
        perception: Any = None,
        policy: Any = None,
        robot: object | None = None,
        config: ControllerConfig | None = None,
    ) -> None:
        self.cfg = config or ControllerConfig()
        if self.cfg.torch_threads is not None:
            torch.set_num_threads(self.cfg.torch_threads)
        self.workcell = workcell
        self.device = torch.device(self.cfg.device)
        if perception is None:
            b = _load_bundle(bundle, workcell) if bundle is not None else _untrained(workcell)
            perception = b.perception  # type: ignore[attr-defined]
            if policy is None:
                policy = _bundle_policy(b, self.device)
        elif bundle is not None:
            _load_bundle(bundle, workcell)
        self.perception = perception.to(self.device).eval() if hasattr(perception, "to") else perception
        self.policy = policy.to(self.device).eval() if hasattr(policy, "to") else policy
        # the policy's optional inputs (docs/policy.md): the nominal IK step and the perceived clearances
        self._inputs: tuple[str, ...] = tuple(getattr(self.policy, "inputs", ()))
        self._self_distance = getattr(self.perception, "self_distance", None)
        if ("clearance" in self._inputs or "closing" in self._inputs) and self._self_distance is None:
            raise ToolawareError(
                "the policy reads perceived clearances; the perception model has no self-distance"
            )
        self._guard: Any = None
        if self.cfg.switch_guard_cost is not None:
            from toolaware_core.perception.near_points import NearPointsConfig
            from toolaware_core.policy.guard import RuntimeGuard

            self.name = "ours-guard-near" if self.cfg.switch_guard_near_points else "ours-guard"

            if self._self_distance is None:
                raise ToolawareError(
                    "switch_guard_cost: the perception model has no self-distance channel; allowed: none"
                )
            bound = getattr(self.policy, "action_scale", None)
            if bound is None:
                raise ToolawareError("switch_guard_cost: the guard needs a policy (its action bound)")
            self._guard = RuntimeGuard(
                workcell, self.perception, bound.detach().float(), cost=self.cfg.switch_guard_cost,
                device=self.device, hold_s=self.cfg.switch_guard_hold_s,
                near_points=NearPointsConfig() if self.cfg.switch_guard_near_points else None,
            )  # fmt: skip
        self._history = CellHistory.for_model(self.perception, 1, self.device)  # the critic's motion features
        self._near: Any = None  # the near points of each cloud, for a critic that reads them
        if getattr(self.perception, "near", False):
            from toolaware_core.perception.cloud_near_points import CloudNearPoints

            self._near = CloudNearPoints(workcell, device=self.device)
        self._near_memory: Any = None  # and the memory of them, for a model with near_points_memory
        self._near_seen: Any = None
        if getattr(self.perception, "near_memory", False):
            from toolaware_core.perception.near_memory import NearPointMemory

            self._near_memory = NearPointMemory.for_model(self.perception, 1, self.device)
        # a model that reads "seen this frame" gets the observation grid (perception/visibility.py)
        self._visibility = bool(getattr(self.perception, "visibility", False))
        if self._near_memory is not None and not self._visibility:  # else the observation grid says it
            self._near_seen = PointsVisibility(VoxelGridSpec.from_workcell(workcell), list(workcell.cameras))
        self._memory_hold = memory_holds(self.perception)
        self._depth_seen: dict[str, DepthVisibility] = {}
        self._points_seen = (
            PointsVisibility(VoxelGridSpec.from_workcell(workcell), list(workcell.cameras))
            if self._visibility
            else None
        )
        self._fused: Any = None  # perception + policy in one frozen graph (CPU), else separate calls
        if self.cfg.freeze and self.device.type == "cpu":
            self._fused = _fused_step(self.perception, self.policy)
            self.perception = _frozen(self.perception)
        self._policy_fn: Any = None  # frozen deterministic action (CPU), else policy.act
        if robot is None:
            robot = _load_runtime_robot(workcell)
        self.kin: RuntimeKinematics = runtime_kinematics(robot)
        chain = self.kin.chain
        self._nominal = (
            NominalStep(workcell, chain, freeze=self.cfg.freeze and self.device.type == "cpu")
            if "ik_step" in self._inputs
            else None
        )
        self._closing = (
            ClosingSpeed(
                1, len(chain.capsules) + 1, workcell.workspace.resolution, workcell.dt, CLOSING_TAU_S,
                device=self.device,
            )
            if "closing" in self._inputs
            else None
        )  # fmt: skip
        self.nq = chain.nq
        self.dt = workcell.dt
        self.threshold = (
            self.cfg.critic_threshold
            if self.cfg.critic_threshold is not None
            else workcell.control.critic_threshold
        )
        self.limiter = StepLimiter(
            chain.q_lower,
            chain.q_upper,
            chain.dq_max * workcell.limits.joint_speed_fraction,
            self.dt,
            ee_speed=workcell.limits.ee_speed,
        )
        self.grid_shape = workcell.grid_shape
        self._cuda = self.device.type == "cuda"
        backend: Backend = "torch" if self._cuda else self.cfg.voxel_backend
        try:
            self.voxelizer = Voxelizer.for_workcell(workcell, backend)
        except ImportError:  # warp-lang not installed (the GPU box): torch on the CPU
            self.voxelizer = Voxelizer.for_workcell(workcell, "torch")
        self._depth_vox: dict[str, DepthVoxelizer] = {}
        self.tool_box: ToolBox = workcell.tool.default
        self.mode: ModeName = workcell.control.mode
        if self.cfg.freeze and self.device.type == "cpu" and self.policy is not None:
            self._policy_fn = _frozen_policy(self.policy, _latent_dim(self.perception), proprio_dim(self.nq))
        self._q_hist: np.ndarray = np.tile(chain.q_home, (JOINT_HISTORY, 1))
        self._prev_occ = torch.zeros((1, *self.grid_shape), device=self.device)
        self._last_cmd: np.ndarray | None = None
        self._occ_np = np.zeros(self.grid_shape, np.float32)
        self._proprio_buf = np.zeros(proprio_dim(self.nq), np.float32)
        self._target_prev: torch.Tensor | None = None  # last tick's target position (1, 3)

    # ------------------------------------------------------------------ state
    def reset(self, q: np.ndarray | None = None) -> None:
        """Clear the occupancy memory, the joint history and the last command; start from q (nq,) [rad]."""
        q0 = self.kin.chain.q_home if q is None else np.asarray(q, float)
        self._q_hist = np.tile(q0, (JOINT_HISTORY, 1))
        self._target_prev = None
        self._prev_occ = torch.zeros((1, *self.grid_shape), device=self.device)
        self._occ_np = np.zeros(self.grid_shape, np.float32)
        self._last_cmd = q0.copy() if np.all(np.isfinite(q0)) else None
        if self._history is not None:
            self._history.reset()
        if self._near_memory is not None:
            self._near_memory.reset()
        if self._closing is not None:
            self._closing.reset()
        if self._guard is not None:
            self._guard.reset()

    def set_mode(self, mode: ModeName) -> None:
        """Switch the interaction mode (``engage`` or ``protective``)."""
        if mode not in MODES:
            raise ToolawareError(f"mode: got {mode!r}; allowed: {list(MODES)}")
        self.mode = mode

    def set_tool(self, tool_box: ToolBox) -> None:
        """Change the tool box on the flange."""
        self.tool_box = tool_box

    # ------------------------------------------------------------------ API
    def step(
        self,
        points: np.ndarray | None = None,
        q: np.ndarray | None = None,
        dq: np.ndarray | None = None,
        T_base_target: np.ndarray | None = None,
        tool_box: ToolBox | None = None,
        mode: ModeName | None = None,
        stamp: float | None = None,
        *,
        depth: np.ndarray | None = None,
        camera: str | None = None,
        now: float | None = None,
    ) -> ControlCommand:
        """One tick from keyword inputs (see :class:`ControlInput`); ``depth`` (H, W) [m] may replace
        ``points``, unprojected with the workcell camera ``camera`` (default: the first)."""
        if q is None or T_base_target is None:
            raise ToolawareError("step: q and T_base_target are required")
        inp = ControlInput(
            q=np.asarray(q, float),
            dq=np.zeros_like(q, dtype=float) if dq is None else np.asarray(dq, float),
            T_base_target=np.asarray(T_base_target, float),
            points=points,
            depth=depth,
            camera=camera,
            stamp=stamp,
            now=now,
            tool_box=tool_box,
            mode=mode,
        )
        return self.compute(inp)

    def compute(self, inp: ControlInput) -> ControlCommand:
        """One control tick (the :class:`~toolaware_core.control.inputs.Controller` protocol)."""
        t0 = time.perf_counter()
        timings: dict[str, float] = {}
        # --- commands that change the state (validated first, they may come from a GUI)
        if inp.mode is not None:
            self.set_mode(inp.mode)
        if inp.tool_box is not None:
            self.tool_box = inp.tool_box
        q = inp.q
        if q.shape != (self.nq,):
            raise ControllerFault(f"q: got shape {q.shape}; allowed: ({self.nq},) joint angles [rad]")
        if self._last_cmd is None and np.all(np.isfinite(q)):
            self._last_cmd = q.copy()
        fault = self._check(inp)
        if fault is not None:
            return self._hold(fault[0], fault[1], timings, t0)
        # --- perception (the voxelizers drop non-finite points and count them in the same pass)
        t = time.perf_counter()
        if inp.depth is not None:
            dv = self._depth_voxelizer(inp.camera)
            g = dv(inp.depth)
            if self._visibility:
                g = observation_grid(g, self._depth_visibility(inp.camera, inp.depth)(inp.depth))
            vox = (g if isinstance(g, torch.Tensor) else torch.from_numpy(g))[None]
            bad = 0 if self.cfg.drop_nonfinite_points else dv.last_nonfinite
        elif self._cuda:
            points = np.asarray(inp.points, np.float32).reshape(-1, 3)
            pt = torch.as_tensor(points, device=self.device)
            vox = voxelize_torch(pt, self.voxelizer.spec)[None]
            if self._points_seen is not None:
                vox = observation_grid(vox, torch.from_numpy(self._points_seen(points))[None])
            bad = 0 if self.cfg.drop_nonfinite_points else int((~torch.isfinite(pt).all(dim=1)).sum())
        else:
            points = np.asarray(inp.points, np.float32).reshape(-1, 3)
            g = self.voxelizer(points)
            if self._points_seen is not None:
                g = observation_grid(g, self._points_seen(points))
            vox = torch.from_numpy(g)[None]
            bad = self.voxelizer.last_nonfinite
        if self._cuda:
            torch.cuda.synchronize()  # honest stage timings
        timings["voxelize_ms"] = (time.perf_counter() - t) * 1e3
        if bad and not self.cfg.drop_nonfinite_points:
            what = "depth image" if inp.depth is not None else "points"
            return self._hold(
                "non_finite_input", f"{what} contain NaN or infinity ({bad} values)", timings, t0
            )
        t = time.perf_counter()
        self._q_hist = np.concatenate([q[None], self._q_hist[:-1]], axis=0)
        T_base_ee = self.kin.fk(q)
        proprio = self._proprio(T_base_ee, inp.T_base_target)
        tv = self._target_velocity(inp.T_base_target)
        near = None
        if self._near is not None:
            cloud = inp.points if inp.points is not None else self._depth_points(inp.depth, inp.camera)
            near = self._near(cloud, self._q_at(inp.stamp, inp.now), self.tool_box)  # on the device
            if self._near_memory is not None:
                # the voxels this frame saw: the observation grid >= 0, as the training world tells it
                if self._visibility:
                    seen = vox.reshape(1, -1) >= 0
                else:
                    seen = torch.from_numpy(np.asarray(self._near_seen(np.asarray(cloud, np.float32))))
                    seen = seen.reshape(1, -1).to(vox.device) | (vox.reshape(1, -1) > 0.5)
                near = self._near_memory.update(near, seen.to(near.device), proprio)
        with torch.inference_mode():
            if self._fused is not None:  # one frozen graph: perception, sigmoids, policy
                occ, v2, a_t = self._fused(vox, self._prev_occ, proprio, tv, near)
                v_body, v_tool = v2.tolist()
                a = a_t.reshape(-1).numpy().astype(np.float64)
            else:
                occ, v_body, v_tool, a = self._infer(vox, proprio, q, inp.T_base_target, tv, near)
            self._prev_occ = next_memory(self._memory_hold, occ, vox, self._prev_occ)
            self._occ_np = occ[0].float().cpu().numpy()
        timings["inference_ms"] = (time.perf_counter() - t) * 1e3
        # --- the switch
        v = max(v_body, v_tool) if self.mode == "protective" else v_body
        q_policy = q + a
        branch: Branch = "rl"
        ik_err = float("nan")
        t = time.perf_counter()
        if not np.all(np.isfinite(q_policy)):
            return self._hold("non_finite_input", "the policy returned NaN or infinity", timings, t0)
        guard = False
        if self._guard is not None and v < self.threshold:
            guard = self._guard.unsafe(
                occ, proprio, q, inp.T_base_target, self.tool_box, self.mode, points=inp.points,
                q_points=self._q_at(inp.stamp, inp.now),
            )  # fmt: skip
            timings["guard_ms"] = (time.perf_counter() - t) * 1e3
            t = time.perf_counter()
        if v < self.threshold and not guard:
            branch = "ik"
            q_goal, ok, ik_err = self.kin.ik(inp.T_base_target, q_policy)
            timings["ik_ms"] = (time.perf_counter() - t) * 1e3
            if not ok:
                return self._hold(
                    "ik_failure",
                    f"IK refinement did not reach the target (position error {ik_err:.3g} m); "
                    "the target may be unreachable",
                    timings,
                    t0,
                    v_body=v_body,
                    v_tool=v_tool,
                    v=v,
                )
        else:
            q_goal = q_policy
            timings["ik_ms"] = 0.0
        # --- limits
        t = time.perf_counter()
        assert self._last_cmd is not None
        q_des = self.limiter(self._last_cmd, q_goal, self.kin.jac_lin)
        self._last_cmd = q_des
        timings["limits_ms"] = (time.perf_counter() - t) * 1e3
        timings["total_ms"] = (time.perf_counter() - t0) * 1e3
        diag = Diagnostics(
            branch=branch,
            v_body=v_body,
            v_tool=v_tool,
            v=v,
            timings=timings,
            occupancy=self._occ_np,
            ik_pos_err=ik_err,
            mode=self.mode,
            guard=guard,
        )
        return ControlCommand(q_des=q_des.copy(), hold=False, diag=diag)

    # ------------------------------------------------------------------ internals
    def _infer(
        self,
        vox: torch.Tensor,
        proprio: torch.Tensor,
        q: np.ndarray,
        T_base_target: np.ndarray,
        target_velocity: torch.Tensor | None = None,
        near_points: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, float, float, np.ndarray]:
        """Perception and policy as separate calls: occupancy (1, nx, ny, nz), V_body, V_tool, a (nq,)."""
        out = perceive(
            self.perception,
            self._history,
            vox,
            self._prev_occ,
            proprio,
            target_velocity=target_velocity,
            near_points=near_points,
        )
        occ = torch.sigmoid(out.occ_logits)
        extra = self._policy_extra(vox, occ, proprio, q, T_base_target)
        if self._policy_fn is not None:
            a_t = self._policy_fn(out.latent, proprio, extra)
        elif self.policy is not None:
            a_t = self.policy.act(
                out.latent, proprio, deterministic=True, **({"extra": extra} if self._inputs else {})
            )
        else:
            a_t = None
        vals = torch.stack([out.v_body.reshape(-1)[0], out.v_tool.reshape(-1)[0]]).cpu().numpy()
        a = np.zeros(self.nq) if a_t is None else a_t.reshape(-1).cpu().numpy().astype(np.float64)
        return occ, float(vals[0]), float(vals[1]), a

    def _policy_extra(
        self,
        vox: torch.Tensor,
        occ: torch.Tensor,
        proprio: torch.Tensor,
        q: np.ndarray,
        T_base_target: np.ndarray,
    ) -> torch.Tensor:
        """The policy's optional inputs (1, E) for this tick (before the memory is replaced by ``occ``)."""
        if not self._inputs:
            return proprio[:, :0]
        q_t = torch.as_tensor(q, dtype=torch.float32, device=self.device)[None]
        q_ik = None
        if self._nominal is not None:
            T = torch.as_tensor(T_base_target, dtype=torch.float32)[None]
            q_ik = self._nominal(q_t.cpu(), T).to(self.device)
        clr = closing = None
        sd = self._self_distance
        if "clearance" in self._inputs or self._closing is not None:
            assert sd is not None  # checked by the constructor
            clr, shelled = clearance_inputs(
                sd, vox.float(), self._prev_occ, occ, proprio,
                clearance="clearance" in self._inputs, shelled=self._closing is not None,
            )  # fmt: skip
            if self._closing is not None and shelled is not None:
                closing = self._closing.update(*shelled)
        out = policy_inputs(
            self._inputs, q=q_t, q_ik=q_ik, action_scale=self.policy.action_scale, clearance=clr,
            closing=closing,
        )  # fmt: skip
        assert out is not None
        return out

    def _check(self, inp: ControlInput) -> tuple[FaultCode, str] | None:
        for name in ("q", "dq", "T_base_target"):
            arr = getattr(inp, name)
            if not np.all(np.isfinite(arr)):
                return "non_finite_input", f"{name} contains NaN or infinity"
        tb = self.tool_box
        if not (all(math.isfinite(x) for x in tb.size) and all(math.isfinite(x) for x in tb.offset)):
            return "non_finite_input", "tool_box contains NaN or infinity"
        if (inp.points is None and inp.depth is None) or inp.stamp is None:
            return "no_cloud", "no point cloud or depth image (or no stamp) has arrived"
        now = time.monotonic() if inp.now is None else inp.now
        age = now - inp.stamp
        if not math.isfinite(age):
            return "non_finite_input", "stamp or now is NaN or infinity"
        if age > self.workcell.control.max_cloud_age_s:
            return (
                "stale_cloud",
                f"point cloud age {age:.3f} s > control.max_cloud_age_s = {self.workcell.control.max_cloud_age_s} s",
            )
        return None

    def _depth_voxelizer(self, camera: str | None) -> DepthVoxelizer:
        """The (cached) depth-image voxelizer of a workcell camera."""
        cams = {c.name: c for c in self.workcell.cameras}
        name = camera or self.workcell.cameras[0].name
        if name not in cams:
            raise ControllerFault(f"camera: got {name!r}; allowed: {sorted(cams)}")
        if name not in self._depth_vox:
            spec = self.voxelizer.spec
            backend: Backend = "torch" if self._cuda else self.cfg.voxel_backend
            if backend == "numpy":
                backend = "torch"
            k = self.cfg.depth_pixel_stride
            if k is None:
                k = auto_pixel_stride(spec, cams[name])
            try:
                self._depth_vox[name] = DepthVoxelizer(spec, cams[name], backend, str(self.device), k)
            except ImportError:  # no warp-lang
                self._depth_vox[name] = DepthVoxelizer(spec, cams[name], "torch", str(self.device), k)
        return self._depth_vox[name]

    def _depth_points(self, depth: Any, camera: str | None) -> np.ndarray:
        """World points of a depth image for the near points (``critic_near_points``): every k-th row and
        column, k the smallest that leaves at most the near points' ``cloud_points_max`` pixels (the
        number a cloud is thinned to there)."""
        cam = next(c for c in self.workcell.cameras if c.name == (camera or self.workcell.cameras[0].name))
        d = depth.detach().cpu().numpy() if isinstance(depth, torch.Tensor) else np.asarray(depth)
        w, h = cam.resolution
        k = max(1, math.ceil(math.sqrt(w * h / self._near.config.cloud_points_max)))
        return depth_to_points(d, cam, k)

    def _depth_visibility(self, camera: str | None, depth: Any) -> DepthVisibility:
        """The (cached) seen-cell test of a workcell camera's depth images (on the depth's device)."""
        name = camera or self.workcell.cameras[0].name
        if name not in self._depth_seen:
            cam = next(c for c in self.workcell.cameras if c.name == name)  # _depth_voxelizer checked it
            dev = str(depth.device) if isinstance(depth, torch.Tensor) else "cpu"
            self._depth_seen[name] = DepthVisibility(self.voxelizer.spec, cam, dev)
        return self._depth_seen[name]

    def _q_at(self, stamp: float | None, now: float | None) -> np.ndarray:
        """The joints of the history tick nearest to the capture time ``stamp`` (the history is one entry
        per control tick, newest first; this tick's q already in it)."""
        if stamp is None:
            return self._q_hist[0]
        t_now = time.monotonic() if now is None else now
        back = int(round(max(0.0, t_now - stamp) / self.workcell.dt))
        return self._q_hist[min(back, len(self._q_hist) - 1)]

    def _target_velocity(self, T_base_target: np.ndarray) -> torch.Tensor | None:
        """(1, 3) the target position's velocity [m/s] (``features.target_velocity``: the difference to the
        last tick's target over the control period; 0 on the first tick after a reset and after a jump to
        a new waypoint), on the device, for a path look-ahead that moves the target; None for other
        perception models (they do not read it)."""
        if not getattr(self.perception, "target_motion", False):
            return None
        p = torch.as_tensor(np.asarray(T_base_target, np.float32)[:3, 3])[None]
        prev = p if self._target_prev is None else self._target_prev
        self._target_prev = p
        v = target_velocity(p, prev, self.workcell.dt)
        return v.to(self.device) if self._cuda else v

    def _proprio(self, T_base_ee: np.ndarray, T_base_target: np.ndarray) -> torch.Tensor:
        """(1, P) float32 proprio on the device: ``build_proprio``'s layout, filled in numpy (each value
        rounded to float32 once, as ``build_proprio`` on float32 inputs; a test checks equality)."""
        nh = JOINT_HISTORY * self.nq
        p = self._proprio_buf
        p[:nh] = self._q_hist.reshape(-1)
        p[nh : nh + 3] = T_base_ee[:3, 3]
        p[nh + 3 : nh + 9] = T_base_ee[:3, :2].T.reshape(-1)  # rotation_6d: columns 0 then 1
        p[nh + 9 : nh + 12] = T_base_target[:3, 3]
        p[nh + 12 : nh + 18] = T_base_target[:3, :2].T.reshape(-1)
        p[nh + 18 : nh + 21] = self.tool_box.size
        p[nh + 21 : nh + 24] = self.tool_box.offset
        p[nh + 24] = MODE_PROTECTIVE if self.mode == "protective" else MODE_ENGAGE
        t = torch.from_numpy(p.copy())[None]  # a copy: the tensor may be kept (memory, diagnostics)
        return t.to(self.device) if self._cuda else t

    def _hold(
        self,
        fault: FaultCode,
        message: str,
        timings: dict[str, float],
        t0: float,
        v_body: float = float("nan"),
        v_tool: float = float("nan"),
        v: float = float("nan"),
    ) -> ControlCommand:
        """The safe command: the last command sent (a position target that does not advance)."""
        if self._last_cmd is None:
            raise ControllerFault(f"{fault}: {message}; and no safe command to hold (no finite q seen yet)")
        q_des = self._last_cmd.copy()
        timings["total_ms"] = (time.perf_counter() - t0) * 1e3
        diag = Diagnostics(
            branch="hold",
            v_body=v_body,
            v_tool=v_tool,
            v=v,
            timings=timings,
            occupancy=self._occ_np,
            fault=fault,
            fault_message=message,
            mode=self.mode,
        )
        return ControlCommand(q_des=q_des, hold=True, diag=diag)


def _latent_dim(perception: Any) -> int:
    """Latent size of a perception model (FrozenPerception, PerceptionModel or a fake with one)."""
    return int(getattr(perception, "latent_dim", 128))


def _load_runtime_robot(workcell: Workcell) -> object:
    """The pinocchio RobotModel when pinocchio is installed, else the numpy KinematicChain."""
    try:
        from toolaware_core.robot.model import load_robot

        return load_robot(workcell)
    except ImportError:  # pragma: no cover - GPU box
        from toolaware_core.robot.chain import load_chain

        return load_chain(workcell)

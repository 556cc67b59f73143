"""Settings of the batched training world that are not part of the workcell."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

from toolaware_core.errors import ToolawareError
from toolaware_core.perception.near_points import NearPointsConfig


class WorldConfigError(ToolawareError, ValueError):
    """A world setting is out of range; the message names the field and what is allowed."""

    def __init__(self, field: str, value: object, allowed: str) -> None:
        self.field, self.value, self.allowed = field, value, allowed
        super().__init__(f"world.{field}: got {value!r}; allowed: {allowed}")


@dataclass(frozen=True)
class ServoConfig:
    """The joint servo model (gravity-free, like the paper's simulation).

    Each tick of ``dt`` the servo steers the joint velocity toward the fastest velocity from which the
    joint can still stop at the target under the acceleration limit, in discrete time:
    ``v* = sign(e) * min(|e| / dt, max(a dt (sqrt(1/4 + 2 e_b / (a dt^2)) - 1/2), a dt), dq_max)`` with
    ``e = q_des - q``, ``e_b = max(|e| - a dt^2 / 8, 0)`` and ``a = a_max`` (braking from ``v = k a dt``
    covers at most ``a dt^2 (k (k + 1) / 2 + 1/8)``); the
    velocity then moves toward ``v*`` by at most ``a_max * dt`` and the position integrates it
    (``q += dq * dt``), then is clamped to the position limits (velocity zeroed there). A fixed target
    is approached without overshoot. ``a_max = dq_max / accel_time_s`` per joint.
    """

    accel_time_s: float = 0.15
    """Time to accelerate from rest to the joint speed limit [s] (Indy7: about 17 rad/s^2 on J0-J2)."""

    def __post_init__(self) -> None:
        if not self.accel_time_s > 0:
            raise WorldConfigError("servo.accel_time_s", self.accel_time_s, "> 0 s")


@dataclass(frozen=True)
class CameraSimConfig:
    """How the simulated depth cameras sample rays."""

    rays_per_face: float = 4.0
    """Rays that hit a voxel face seen head-on at the farthest voxel centre from the camera (nearer
    faces get more): the angular ray spacing is ``res / (d_max * sqrt(rays_per_face))``."""
    tile: int = 4
    """Rays are grouped in tile x tile blocks of the ray grid; a primitive is tested only against the
    tiles its screen-space bounds overlap."""
    max_pair_rays: int = 16_000_000
    """Ray-primitive tests per chunk (bounds peak memory on large batches)."""
    env_chunk_rays: int = 32_000_000
    """Rays per chunk of environments of one camera frame (bounds peak memory on large batches)."""

    def __post_init__(self) -> None:
        if not self.rays_per_face > 0:
            raise WorldConfigError("camera.rays_per_face", self.rays_per_face, "> 0")
        if self.tile < 1:
            raise WorldConfigError("camera.tile", self.tile, "an integer >= 1")


@dataclass(frozen=True)
class WorldConfig:
    """Episode, camera and sampling settings of :class:`~toolaware_core.world.BatchedWorld`."""

    camera_every: int = 2
    """A camera frame every this many control ticks (50 Hz control, D435 at 30 Hz: every other tick
    gives 25 Hz, the workcell cameras' ``rate_hz``); in between the voxels of the last frame are kept."""
    terminate_on_collision: bool = True
    """End the episode at a body collision (the critic's violation is absorbing)."""
    labels: bool = True
    """Compute the ESDF, occupancy and visibility labels every tick (off: zeros, faster)."""
    target_pool: int = 4096
    """Reachable target configurations solved at construction; episodes draw targets and start
    configurations from this pool."""
    obstacle_tries: int = 16
    """Candidate placements per obstacle; an obstacle whose candidates all fail is left out."""
    obstacle_robot_clearance_m: float = 0.05
    """Obstacles start at least this far from the robot's start configuration [m]."""
    toward_time_s: tuple[float, float] = (0.5, 2.5)
    """Range of the time a path-crossing obstacle needs to reach the middle of the EE path [s]."""
    block_path_fraction: float = 0.0
    """Share of obstacle slots that are static path blockers, standing on the middle part of the
    straight EE path from the start to the target and reaching above it, so that the nominal
    controller runs into them (the paper's static-obstacle test). 0 in the evaluation world (random
    scenes, the Table II protocol); :func:`training_world_config` turns it on for training."""
    sweep_fraction: float = 0.0
    """Share of episodes whose target sweeps: it starts at the start EE position (with the final
    orientation) and moves in a straight line to the final target at a speed drawn from
    ``sweep_speed_mps``, then stays (the paper's dynamic test moves its waypoint at 0.25 m/s). The
    nominal controller then follows a moving waypoint, so the critic learns what a steady approach
    toward an obstacle leads to. 0 in the evaluation world; on in :func:`training_world_config`."""
    sweep_speed_mps: tuple[float, float] = (0.1, 0.35)
    """Range of the sweep speed of the target [m/s]."""
    servo: ServoConfig = field(default_factory=ServoConfig)
    """The joint servo model."""
    camera: CameraSimConfig = field(default_factory=CameraSimConfig)
    """Ray sampling of the simulated cameras."""
    ik_gain: float = 5.0
    """Nominal diff-IK proportional gain [1/s]."""
    ik_speed_margin: float = 0.9
    """The nominal controller commands at most this fraction of the EE and joint speed limits."""
    near_points: NearPointsConfig | None = None
    """With it, each camera frame also keeps the obstacle returns next to the robot (robot and fixture
    points removed with the robot model: :mod:`toolaware_core.perception.near_points`) in
    ``WorldObs.near_points``; None: not computed (``near_points`` is (N, 0, 3))."""

    def __post_init__(self) -> None:
        if self.camera_every < 1:
            raise WorldConfigError("camera_every", self.camera_every, "an integer >= 1")
        if self.target_pool < 1:
            raise WorldConfigError("target_pool", self.target_pool, "an integer >= 1")
        if self.obstacle_tries < 1:
            raise WorldConfigError("obstacle_tries", self.obstacle_tries, "an integer >= 1")
        lo, hi = self.toward_time_s
        if not 0 < lo <= hi:
            raise WorldConfigError("toward_time_s", self.toward_time_s, "0 < min <= max [s]")
        if not 0 <= self.sweep_fraction <= 1:
            raise WorldConfigError("sweep_fraction", self.sweep_fraction, "[0, 1]")
        vlo, vhi = self.sweep_speed_mps
        if not 0 < vlo <= vhi:
            raise WorldConfigError("sweep_speed_mps", self.sweep_speed_mps, "0 < min <= max [m/s]")
        if not 0 <= self.block_path_fraction <= 1:
            raise WorldConfigError("block_path_fraction", self.block_path_fraction, "[0, 1]")
        if not 0 < self.ik_speed_margin <= 1:
            raise WorldConfigError("ik_speed_margin", self.ik_speed_margin, "(0, 1]")


TRAINING_BLOCK_PATH_FRACTION = 0.5
"""Share of obstacle slots placed across the EE path in the training world (perception and policy).
Without them the nominal controller's straight paths rarely meet a static obstacle, and a critic
trained on such scenes stays low while the arm drives into one (the paper's dynamic test). About
2 in 5 blocker slots find a valid place (clear of the start and the target), so with 0.5 about a
quarter of the episodes have one."""
TRAINING_SWEEP_FRACTION = 0.3
"""Share of training episodes whose target sweeps to its final pose (see ``WorldConfig.sweep_fraction``)."""


def training_world_config(**changes: Any) -> WorldConfig:
    """The world settings perception and policy training use (:data:`TRAINING_BLOCK_PATH_FRACTION`
    path blockers, :data:`TRAINING_SWEEP_FRACTION` sweeping targets), with ``changes`` applied."""
    base = WorldConfig(
        block_path_fraction=TRAINING_BLOCK_PATH_FRACTION, sweep_fraction=TRAINING_SWEEP_FRACTION
    )
    return replace(base, **changes)

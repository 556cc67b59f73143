"""Typed, immutable description of a workcell.

All lengths are in metres, angles in the YAML in degrees where the field name ends in ``_deg``
and in radians otherwise, speeds in m/s or rad/s, rates in Hz. Every frame is the world frame
unless the field says otherwise. Objects are frozen dataclasses; use :func:`dataclasses.replace`
to derive a changed copy. Each class checks its own invariants in ``__post_init__`` and raises
:class:`~toolaware_core.errors.WorkcellError` naming the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from toolaware_core.errors import WorkcellError

Vec3 = tuple[float, float, float]
Vec2 = tuple[float, float]

ShapeName = Literal["box", "cylinder"]
Mode = Literal["engage", "protective"]


def _finite(name: str, values: tuple[float, ...] | float) -> None:
    vals = values if isinstance(values, tuple) else (values,)
    for v in vals:
        if not math.isfinite(v):
            raise WorkcellError(name, values, "finite numbers (no NaN or infinity)")


def _positive(name: str, values: tuple[float, ...] | float) -> None:
    _finite(name, values)
    vals = values if isinstance(values, tuple) else (values,)
    if any(v <= 0 for v in vals):
        raise WorkcellError(name, values, "values > 0")


def _range(name: str, lo: tuple[float, ...] | float, hi: tuple[float, ...] | float) -> None:
    los = lo if isinstance(lo, tuple) else (lo,)
    his = hi if isinstance(hi, tuple) else (hi,)
    for a, b in zip(los, his, strict=True):
        if a > b:
            raise WorkcellError(name, {"min": lo, "max": hi}, "min <= max in every component")


@dataclass(frozen=True)
class Pose:
    """A rigid transform: translation then intrinsic roll-pitch-yaw (Z-Y-X, as URDF ``rpy``)."""

    xyz: Vec3 = (0.0, 0.0, 0.0)
    """Translation [m]."""
    rpy: Vec3 = (0.0, 0.0, 0.0)
    """Roll, pitch, yaw [rad] (URDF convention: R = Rz(yaw) Ry(pitch) Rx(roll))."""

    def __post_init__(self) -> None:
        _finite("xyz", self.xyz)
        _finite("rpy", self.rpy)


@dataclass(frozen=True)
class JointLimitOverride:
    """Replaces the limits of one joint of the robot description."""

    joint: str
    """Joint name as in the URDF."""
    lower: float | None = None
    """Lower position limit [rad]; None keeps the URDF value."""
    upper: float | None = None
    """Upper position limit [rad]; None keeps the URDF value."""
    velocity: float | None = None
    """Speed limit [rad/s]; None keeps the URDF value."""

    def __post_init__(self) -> None:
        for name in ("lower", "upper", "velocity"):
            v = getattr(self, name)
            if v is not None:
                _finite(name, v)
        if self.velocity is not None:
            _positive("velocity", self.velocity)
        if self.lower is not None and self.upper is not None and self.lower >= self.upper:
            raise WorkcellError(
                "lower", {"lower": self.lower, "upper": self.upper}, "lower < upper (radians)"
            )


@dataclass(frozen=True)
class RobotConfig:
    """Which robot stands in the cell and where."""

    model: str = "indy7"
    """Built-in robot name (``indy7``, ``ur5e``) or a path to a URDF file (relative to the YAML)."""
    base: Pose = field(default_factory=Pose)
    """T_world_base: pose of the robot base in the world [m, rad]."""
    home: tuple[float, ...] = ()
    """Home joint configuration [rad]; empty means the built-in robot's home."""
    ee_frame: str = ""
    """Name of the tool flange frame; empty means the built-in robot's flange."""
    limit_overrides: tuple[JointLimitOverride, ...] = ()
    """Optional replacements of URDF joint limits."""

    def __post_init__(self) -> None:
        if not self.model:
            raise WorkcellError("model", self.model, "a built-in robot name or a URDF path")
        _finite("home", tuple(self.home))


@dataclass(frozen=True)
class WorkspaceConfig:
    """The box in which obstacles are perceived and voxelized."""

    pose: Pose = field(default_factory=lambda: Pose((0.5, 0.0, 0.3)))
    """T_world_workspace: pose of the box centre [m, rad]."""
    size: Vec3 = (0.6, 1.0, 0.6)
    """Edge lengths along the box's x, y, z [m]."""
    resolution: float = 0.05
    """Voxel edge length [m]; must divide every edge of ``size``."""

    def __post_init__(self) -> None:
        _positive("size", self.size)
        _positive("resolution", self.resolution)
        for axis, s in zip("xyz", self.size, strict=True):
            n = s / self.resolution
            if abs(n - round(n)) > 1e-6 or round(n) < 1:
                divisors = _nearest_resolutions(self.size, self.resolution)
                raise WorkcellError(
                    "resolution",
                    self.resolution,
                    f"a voxel size that divides every workspace edge (size.{axis} = {s} m gives "
                    f"{n:.3f} cells); nearest valid: {divisors}",
                )

    @property
    def grid_shape(self) -> tuple[int, int, int]:
        """Number of voxels along x, y, z."""
        return tuple(int(round(s / self.resolution)) for s in self.size)  # type: ignore[return-value]


def _nearest_resolutions(size: Vec3, resolution: float) -> list[float]:
    """Resolutions near ``resolution`` (in mm steps) that divide every edge of ``size``."""
    mm = [round(s * 1000) for s in size]
    g = mm[0]
    for v in mm[1:]:
        g = math.gcd(g, v)
    cands = [d / 1000 for d in range(1, g + 1) if g % d == 0]
    cands.sort(key=lambda r: abs(r - resolution))
    return sorted(cands[:2])


@dataclass(frozen=True)
class CameraConfig:
    """A depth camera. Optical frame: z forward, x right, y down (as RealSense and OpenCV)."""

    name: str = "d435"
    """Unique camera name."""
    pose: Pose = field(default_factory=lambda: Pose((0.5, -1.1, 0.7), (-2.1, 0.0, 0.0)))
    """T_world_camera: pose of the optical frame [m, rad]."""
    fov_deg: Vec2 = (87.0, 58.0)
    """Horizontal and vertical field of view [deg]; ignored if ``intrinsics`` is given."""
    intrinsics: tuple[float, float, float, float] | None = None
    """Optional (fx, fy, cx, cy) in pixels of the full resolution."""
    resolution: tuple[int, int] = (640, 480)
    """Image width and height [px]."""
    range_m: Vec2 = (0.3, 3.0)
    """Minimum and maximum valid depth [m]."""
    noise_base_m: float = 0.001
    """Depth noise standard deviation at 0 m [m]."""
    noise_quadratic: float = 0.002
    """Growth of the noise standard deviation with depth: sigma = base + k * z^2 [m/m^2]."""
    dropout: float = 0.02
    """Probability that a pixel returns no depth."""
    speckle: float = 0.002
    """Probability that a pixel returns a random depth within the range."""
    rate_hz: float = 25.0
    """Frame rate used by the training world and the simulation [Hz]."""

    def __post_init__(self) -> None:
        if not self.name:
            raise WorkcellError("name", self.name, "a non-empty camera name")
        _positive("fov_deg", self.fov_deg)
        if any(f >= 180 for f in self.fov_deg):
            raise WorkcellError("fov_deg", self.fov_deg, "each angle in (0, 180) degrees")
        if self.intrinsics is not None:
            _positive("intrinsics", self.intrinsics)
        if any(int(r) != r or r < 1 for r in self.resolution):
            raise WorkcellError("resolution", self.resolution, "positive integers (width, height)")
        _positive("range_m", self.range_m)
        _range("range_m", self.range_m[0], self.range_m[1])
        _finite("noise_base_m", self.noise_base_m)
        _finite("noise_quadratic", self.noise_quadratic)
        if self.noise_base_m < 0 or self.noise_quadratic < 0:
            raise WorkcellError("noise_base_m", (self.noise_base_m, self.noise_quadratic), ">= 0")
        for name in ("dropout", "speckle"):
            v = getattr(self, name)
            _finite(name, v)
            if not 0.0 <= v < 1.0:
                raise WorkcellError(name, v, "a probability in [0, 1)")
        _positive("rate_hz", self.rate_hz)

    def focal_lengths(self) -> tuple[float, float, float, float]:
        """(fx, fy, cx, cy) [px] from ``intrinsics`` or from the field of view."""
        if self.intrinsics is not None:
            return self.intrinsics
        w, h = self.resolution
        fx = 0.5 * w / math.tan(math.radians(self.fov_deg[0]) / 2)
        fy = 0.5 * h / math.tan(math.radians(self.fov_deg[1]) / 2)
        return (fx, fy, (w - 1) / 2, (h - 1) / 2)


@dataclass(frozen=True)
class FixtureConfig:
    """A static object of the cell, such as the table."""

    name: str
    """Unique fixture name."""
    shape: ShapeName = "box"
    """``box`` (size = edge lengths) or ``cylinder`` (size = (diameter, diameter, height))."""
    pose: Pose = field(default_factory=Pose)
    """T_world_fixture: pose of the shape's centre [m, rad]."""
    size: Vec3 = (1.0, 1.0, 0.05)
    """Dimensions [m] (see ``shape``)."""

    def __post_init__(self) -> None:
        if self.shape not in ("box", "cylinder"):
            raise WorkcellError("shape", self.shape, "'box' or 'cylinder'")
        _positive("size", self.size)


@dataclass(frozen=True)
class SceneObstacle:
    """An obstacle placed by the user (e.g. in the studio) for the live scene, not for training.

    The live simulation puts it into the MuJoCo scene; it moves with constant ``velocity`` in the
    world frame. Training keeps drawing obstacles from :class:`ObstacleRandomization`.
    """

    shape: ShapeName = "box"
    """``box`` (size = edge lengths) or ``cylinder`` (size = (diameter, diameter, height))."""
    pose: Pose = field(default_factory=lambda: Pose((0.5, 0.3, 0.15)))
    """T_world_obstacle: pose of the shape's centre at t = 0 [m, rad]."""
    size: Vec3 = (0.1, 0.1, 0.3)
    """Dimensions [m] (see ``shape``); each > 0."""
    velocity: Vec3 = (0.0, 0.0, 0.0)
    """Constant linear velocity of the centre, world frame [m/s]."""

    def __post_init__(self) -> None:
        if self.shape not in ("box", "cylinder"):
            raise WorkcellError("shape", self.shape, "'box' or 'cylinder'")
        _positive("size", self.size)
        if self.shape == "cylinder" and abs(self.size[0] - self.size[1]) > 1e-9:
            raise WorkcellError("size", self.size, "a cylinder's size as (diameter, diameter, height)")
        _finite("velocity", self.velocity)


@dataclass(frozen=True)
class TargetSampling:
    """Where training and evaluation draw end-effector targets, in the robot base frame."""

    position_min: Vec3 = (0.3, -0.45, 0.1)
    """Lower corner of the target position box, base frame [m]."""
    position_max: Vec3 = (0.75, 0.45, 0.55)
    """Upper corner of the target position box, base frame [m]."""
    rpy_min: Vec3 = (math.pi - 0.5, -0.5, -math.pi)
    """Lower bound of target roll, pitch, yaw, base frame [rad]."""
    rpy_max: Vec3 = (math.pi + 0.5, 0.5, math.pi)
    """Upper bound of target roll, pitch, yaw, base frame [rad]."""
    min_clearance_m: float = 0.1
    """Targets must have at least this obstacle distance (ESDF) [m]."""

    def __post_init__(self) -> None:
        for name in ("position_min", "position_max", "rpy_min", "rpy_max"):
            _finite(name, getattr(self, name))
        _range("position_min", self.position_min, self.position_max)
        _range("rpy_min", self.rpy_min, self.rpy_max)
        _finite("min_clearance_m", self.min_clearance_m)
        if self.min_clearance_m < 0:
            raise WorkcellError("min_clearance_m", self.min_clearance_m, ">= 0 m")


@dataclass(frozen=True)
class ToolBox:
    """A tool region: an axis-aligned box in the flange frame."""

    size: Vec3 = (0.08, 0.16, 0.14)
    """Edge lengths along the flange's x, y, z [m]."""
    offset: Vec3 = (0.0, 0.0, 0.07)
    """Position of the box centre in the flange frame [m]."""

    def __post_init__(self) -> None:
        _positive("size", self.size)
        _finite("offset", self.offset)


@dataclass(frozen=True)
class ToolRanges:
    """The tool in use and the ranges tool boxes are drawn from in training."""

    default: ToolBox = field(default_factory=ToolBox)
    """The tool box used live until the user changes it."""
    size_min: Vec3 = (0.04, 0.04, 0.02)
    """Smallest tool box edge lengths [m]."""
    size_max: Vec3 = (0.14, 0.22, 0.22)
    """Largest tool box edge lengths [m]."""
    offset_min: Vec3 = (-0.02, -0.02, 0.0)
    """Lower bound of the box-centre offset from the flange [m]; z is adjusted so the box touches the flange."""
    offset_max: Vec3 = (0.02, 0.02, 0.04)
    """Upper bound of the box-centre offset from the flange [m] (added to half the box height)."""

    def __post_init__(self) -> None:
        _positive("size_min", self.size_min)
        _positive("size_max", self.size_max)
        _range("size_min", self.size_min, self.size_max)
        _finite("offset_min", self.offset_min)
        _finite("offset_max", self.offset_max)
        _range("offset_min", self.offset_min, self.offset_max)


@dataclass(frozen=True)
class ObstacleRandomization:
    """How obstacles are drawn per training episode (2.5D: standing along z on the table)."""

    count_min: int = 0
    """Fewest obstacles per episode."""
    count_max: int = 3
    """Most obstacles per episode."""
    shapes: tuple[ShapeName, ...] = ("box", "cylinder")
    """Shapes to draw from."""
    footprint_min: float = 0.05
    """Smallest footprint edge or diameter [m]."""
    footprint_max: float = 0.25
    """Largest footprint edge or diameter [m]."""
    height_min: float = 0.1
    """Lowest obstacle height above the table [m]."""
    height_max: float = 0.6
    """Highest obstacle height above the table [m]."""
    speed_min: float = 0.0
    """Slowest moving-obstacle speed [m/s]."""
    speed_max: float = 0.5
    """Fastest moving-obstacle speed [m/s]."""
    moving_fraction: float = 0.5
    """Probability that an obstacle moves."""
    toward_path_fraction: float = 0.5
    """Probability that a moving obstacle heads for the middle of the end-effector path."""

    def __post_init__(self) -> None:
        if self.count_min < 0 or self.count_max < self.count_min:
            raise WorkcellError("count_min", (self.count_min, self.count_max), "0 <= count_min <= count_max")
        if not self.shapes or any(s not in ("box", "cylinder") for s in self.shapes):
            raise WorkcellError("shapes", self.shapes, "a non-empty list of 'box', 'cylinder'")
        _positive("footprint_min", (self.footprint_min, self.footprint_max))
        _range("footprint_min", self.footprint_min, self.footprint_max)
        _positive("height_min", (self.height_min, self.height_max))
        _range("height_min", self.height_min, self.height_max)
        _finite("speed_min", (self.speed_min, self.speed_max))
        if self.speed_min < 0:
            raise WorkcellError("speed_min", self.speed_min, ">= 0 m/s")
        _range("speed_min", self.speed_min, self.speed_max)
        for name in ("moving_fraction", "toward_path_fraction"):
            v = getattr(self, name)
            _finite(name, v)
            if not 0.0 <= v <= 1.0:
                raise WorkcellError(name, v, "a probability in [0, 1]")


@dataclass(frozen=True)
class LimitsConfig:
    """The speed constraints of the CMDP (the paper's cost table)."""

    ee_speed: float = 0.5
    """End-effector speed limit [m/s]."""
    joint_speed_fraction: float = 0.8
    """Allowed fraction of each joint's speed limit."""

    def __post_init__(self) -> None:
        _positive("ee_speed", self.ee_speed)
        _positive("joint_speed_fraction", self.joint_speed_fraction)
        if self.joint_speed_fraction > 1.0:
            raise WorkcellError("joint_speed_fraction", self.joint_speed_fraction, "(0, 1]")


@dataclass(frozen=True)
class ControlConfig:
    """Rates and thresholds of the runtime controller."""

    rate_hz: float = 50.0
    """Control rate [Hz]."""
    critic_threshold: float = 0.8
    """Above this safety-critic value the RL policy acts; below it the IK refines."""
    mode: Mode = "protective"
    """Interaction mode at start-up: ``engage`` (the tool may touch) or ``protective``."""
    episode_s: float = 10.0
    """Length of a training or evaluation episode [s]."""
    max_cloud_age_s: float = 0.1
    """A point cloud older than this makes the controller hold [s]."""

    def __post_init__(self) -> None:
        _positive("rate_hz", self.rate_hz)
        _finite("critic_threshold", self.critic_threshold)
        if not 0.0 < self.critic_threshold < 1.0:
            raise WorkcellError("critic_threshold", self.critic_threshold, "a value in (0, 1)")
        if self.mode not in ("engage", "protective"):
            raise WorkcellError("mode", self.mode, "'engage' or 'protective'")
        _positive("episode_s", self.episode_s)
        _positive("max_cloud_age_s", self.max_cloud_age_s)


@dataclass(frozen=True)
class Workcell:
    """Everything that defines a cell: robot, workspace grid, cameras, fixtures, ranges, limits."""

    name: str
    """Human-readable name of the cell."""
    robot: RobotConfig
    """The robot and its base pose."""
    workspace: WorkspaceConfig
    """The voxelized workspace box."""
    cameras: tuple[CameraConfig, ...]
    """One or more depth cameras."""
    fixtures: tuple[FixtureConfig, ...] = ()
    """Static objects, such as the table."""
    targets: TargetSampling = field(default_factory=TargetSampling)
    """Target end-effector pose ranges."""
    tool: ToolRanges = field(default_factory=ToolRanges)
    """The tool box in use and its training ranges."""
    obstacles: ObstacleRandomization = field(default_factory=ObstacleRandomization)
    """Obstacle randomization for training."""
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    """Speed constraints."""
    control: ControlConfig = field(default_factory=ControlConfig)
    """Control rate and critic threshold."""
    scene_obstacles: tuple[SceneObstacle, ...] = ()
    """Obstacles placed by the user for the live scene (optional; training ignores them)."""
    source_dir: str = field(default="", compare=False, repr=False)
    """Folder of the YAML file this came from (resolves relative URDF paths); not saved."""

    def __post_init__(self) -> None:
        if not self.name:
            raise WorkcellError("name", self.name, "a non-empty name")
        if not self.cameras:
            raise WorkcellError("cameras", self.cameras, "at least one camera")
        names = [c.name for c in self.cameras]
        if len(set(names)) != len(names):
            raise WorkcellError("cameras", names, "unique camera names")
        fnames = [f.name for f in self.fixtures]
        if len(set(fnames)) != len(fnames):
            raise WorkcellError("fixtures", fnames, "unique fixture names")

    @property
    def grid_shape(self) -> tuple[int, int, int]:
        """Voxel grid shape (nx, ny, nz)."""
        return self.workspace.grid_shape

    @property
    def dt(self) -> float:
        """Control period [s]."""
        return 1.0 / self.control.rate_hz

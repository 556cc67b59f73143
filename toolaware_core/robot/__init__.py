"""Robot: URDF loading, pinocchio kinematics, collision capsules, batched torch FK."""

from toolaware_core.robot.capsules import Capsule
from toolaware_core.robot.fk_torch import BatchedKinematics
from toolaware_core.robot.model import RobotModel, builtin_urdf_path, load_robot

__all__ = ["BatchedKinematics", "Capsule", "RobotModel", "builtin_urdf_path", "load_robot"]

"""Robot: URDF loading, kinematic chain, collision capsules, batched torch FK, pinocchio model.

``RobotModel`` / ``load_robot`` need pinocchio and are imported lazily, so that training code
(``KinematicChain``, ``BatchedKinematics``) runs where only torch and numpy exist.
"""

from typing import TYPE_CHECKING, Any

from toolaware_core.robot.capsules import Capsule
from toolaware_core.robot.chain import KinematicChain, builtin_urdf_path, load_chain
from toolaware_core.robot.fk_torch import BatchedKinematics

if TYPE_CHECKING:
    from toolaware_core.robot.model import RobotModel, load_robot

__all__ = [
    "BatchedKinematics",
    "Capsule",
    "KinematicChain",
    "RobotModel",
    "builtin_urdf_path",
    "load_chain",
    "load_robot",
]


def __getattr__(name: str) -> Any:
    if name in ("RobotModel", "load_robot"):
        from toolaware_core.robot import model

        return getattr(model, name)
    raise AttributeError(name)

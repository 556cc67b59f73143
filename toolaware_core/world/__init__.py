"""The batched training world: N environments of one workcell in torch (CPU or CUDA).

Scenes (:mod:`.scene`), joint servo (:mod:`.dynamics`), costs (:mod:`.costs`), rewards
(:mod:`.rewards`), simulated depth cameras (:mod:`.camera`), voxels and labels (:mod:`.voxels`),
reachable targets (:mod:`.targets`), the nominal diff-IK (:mod:`.nominal_ik`), the world
(:mod:`.world`) and a gymnasium-style vector env (:mod:`.vec_env`). See docs/world.md.
"""

from toolaware_core.world.config import (
    CameraSimConfig,
    ServoConfig,
    WorldConfig,
    WorldConfigError,
    training_world_config,
)
from toolaware_core.world.costs import COST_NAMES
from toolaware_core.world.rewards import REWARD_NAMES
from toolaware_core.world.world import BatchedWorld, StepOutput, WorldLabels, WorldObs

__all__ = [
    "COST_NAMES",
    "REWARD_NAMES",
    "BatchedWorld",
    "CameraSimConfig",
    "ServoConfig",
    "StepOutput",
    "WorldConfig",
    "WorldConfigError",
    "WorldLabels",
    "WorldObs",
    "training_world_config",
]

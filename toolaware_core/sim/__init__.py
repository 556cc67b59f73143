"""MuJoCo live simulation of a workcell: scene, depth camera, scripted obstacles, scenarios, live loop.

MuJoCo itself is imported only when a scene is built, so these names import on any machine.
"""

from toolaware_core.sim.live import LiveSim, LiveSimConfig
from toolaware_core.sim.loop import SimLoop, SimSnapshot, TrialResult, run_trial
from toolaware_core.sim.obstacles import ScriptedObstacle
from toolaware_core.sim.scenarios import Scenario, make_scenario, scenario_names
from toolaware_core.sim.world import SimWorld

__all__ = [
    "LiveSim",
    "LiveSimConfig",
    "Scenario",
    "ScriptedObstacle",
    "SimLoop",
    "SimSnapshot",
    "SimWorld",
    "TrialResult",
    "make_scenario",
    "run_trial",
    "scenario_names",
]

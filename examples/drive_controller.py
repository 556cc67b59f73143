"""Drive the tool-aware controller from a script, without the app.

The robot and the camera are the MuJoCo simulation behind the two driver protocols; a real arm and a
real camera plug in behind the same ``RobotDriver`` / ``DepthSource`` (toolaware_core.drivers).
Run: ``.venv/bin/python examples/drive_controller.py --ticks 150``.
"""

from __future__ import annotations

import argparse

import numpy as np
from tqdm import tqdm

from toolaware_core.control import ToolAwareController
from toolaware_core.drivers.sim import SimDepthSource, SimRobotDriver
from toolaware_core.sim import SimWorld, make_scenario
from toolaware_core.workcell import ToolBox, load_workcell
from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH


def main() -> None:
    """Sweep the flange across the workspace past an obstacle; switch mode and tool half way."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--workcell", default=str(DEFAULT_WORKCELL_PATH))
    ap.add_argument("--bundle", default=None, help="model bundle (.pt); default: an untrained one")
    ap.add_argument("--ticks", type=int, default=150)
    args = ap.parse_args()

    wc = load_workcell(args.workcell)
    scenario = make_scenario("dynamic_0.2", wc, seed=0)  # obstacles + a target schedule
    world = SimWorld(wc, scenario.obstacles, camera_decimation=4)
    world.reset(scenario.q0)
    arm, camera = SimRobotDriver(world), SimDepthSource(world)
    ctrl = ToolAwareController(wc, args.bundle)
    ctrl.reset(scenario.q0)

    for k in tqdm(range(args.ticks), unit="tick"):
        t = world.t
        if k % 2 == 0:  # the camera runs at 25 Hz, the controller at 50 Hz
            camera.capture()
        cloud = camera.latest()
        state = arm.read_state()
        target = scenario.command(t, world.T_base_ee()).T_base_target
        mode = "protective" if k < args.ticks // 2 else "engage"
        tool = None if k != args.ticks // 2 else ToolBox(size=(0.06, 0.08, 0.1), offset=(0.0, 0.0, 0.05))
        cmd = ctrl.step(
            cloud.points if cloud else None, state.q, state.dq, target,
            tool_box=tool, mode=mode, stamp=cloud.stamp if cloud else None, now=t,
        )  # fmt: skip
        if cmd.hold:
            arm.hold()
        else:
            arm.send_target(cmd.q_des)
        world.step(arm.target, wc.dt)
        if k % 25 == 0:
            d = cmd.diag
            tqdm.write(
                f"t={t:5.2f}s branch={d.branch:4s} V_body={d.v_body:.2f} V_tool={d.v_tool:.2f} mode={d.mode}"
                f" occupied={int((d.occupancy > 0.5).sum()) if d.occupancy is not None else 0:4d}"
                f" total={d.timings.get('total_ms', float('nan')):.2f} ms clearance={world.clearance():.3f} m"
            )
    err = np.linalg.norm(world.T_base_ee()[:3, 3] - target[:3, 3])
    print(f"final flange-to-target distance {err * 1e3:.3f} mm, contacts {world.step_contacts}")


if __name__ == "__main__":
    main()

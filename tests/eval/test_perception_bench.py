"""``bench perception``: the metric's own timing function, every bundle in every round; bad input refused."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from app.cli import main
from toolaware_core.eval.perception_bench import bench_perception
from toolaware_core.perception.bundle import ModelBundle
from toolaware_core.workcell import Workcell


def test_every_bundle_is_timed_in_every_round(tiny_workcell: Workcell, tmp_path: Path) -> None:
    a = ModelBundle.untrained(tiny_workcell, seed=1).save(tmp_path / "a.pt")
    b = ModelBundle.untrained(tiny_workcell, seed=2).save(tmp_path / "b.pt")
    res = bench_perception(tiny_workcell, [Path(a), Path(b)], repeats=3, rounds=2, warmup=1)
    assert set(res["bundles"]) == {str(a), str(b)} and res["rounds"] == 2 and res["repeats"] == 3
    for v in res["bundles"].values():
        assert v["graph"] == "batch1"
        assert len(v["median_ms"]) == len(v["p90_ms"]) == 2
        assert all(0 < m <= p for m, p in zip(v["median_ms"], v["p90_ms"]))
        assert v["best_median_ms"] == min(v["median_ms"])
    assert len(res["loadavg_1min"]) == 2
    both = bench_perception(
        tiny_workcell,
        [Path(a)],
        repeats=2,
        rounds=1,
        warmup=0,
        torch_kinematics=True,
        jit_runtime=True,
        held_out_scene=True,
    )
    assert {k: (v["kinematics"], v["runtime"]) for k, v in both["bundles"].items()} == {
        str(a): ("warp", "static"),
        f"{a} (torch kinematics)": ("torch", "static"),
        f"{a} (jit runtime)": ("warp", "jit"),
        f"{a} (held-out scene)": ("warp", "static"),
    }
    assert all(v["median_ms"][0] > 0 for v in both["bundles"].values())
    with pytest.raises(ValueError, match="repeats"):
        bench_perception(tiny_workcell, [Path(a)], repeats=0)


def test_command_prints_json_and_refuses_bad_input(
    tiny_workcell: Workcell, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH

    shipped = Path(__file__).resolve().parents[2] / "models" / "indy7_paper.pt"
    base = ["bench", "perception", "--workcell", str(DEFAULT_WORKCELL_PATH)]
    assert main([*base, "--bundle", str(shipped), "--repeats", "2", "--rounds", "1"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert list(res["bundles"]) == [str(shipped)]
    for bad in (["--repeats", "0"], ["--rounds", "0"], ["--bundle", str(tmp_path / "missing.pt")]):
        assert main([*base, *bad]) == 2
        assert bad[0] in capsys.readouterr().err


def test_held_out_input_is_the_busiest_scene_of_its_closed_loop(tiny_workcell: Workcell) -> None:
    """held_out_input against its definition: the same closed loop run here, the env with the most
    occupied or remembered cells off the fixtures, its observation grid, memory and proprio vector."""
    import torch

    from toolaware_core.perception.evaluate import held_out_input
    from toolaware_core.perception.memory import memory_holds, next_memory
    from toolaware_core.world import BatchedWorld

    m = ModelBundle.untrained(tiny_workcell, seed=3).perception.eval()
    vox, mem, pro = held_out_input(m, tiny_workcell, envs=4, ticks=5, seed=11)
    assert vox.shape == (1, *m.grid_shape) and mem.shape == vox.shape and pro.shape == (1, m.proprio_dim)
    world = BatchedWorld(tiny_workcell, num_envs=4, device="cpu", seed=11)
    obs = world.reset()
    prev = torch.zeros_like(obs.voxels)
    with torch.no_grad():
        for _ in range(5):
            out = m(obs.voxels, prev, obs.proprio)
            step = world.step(world.nominal_action())
            d = step.dones.view(4, 1, 1, 1)
            prev = torch.where(d, 0.0, next_memory(memory_holds(m), out.occupancy(), obs.voxels, prev))
            obs = step.obs
        out = m(obs.voxels, prev, obs.proprio)
    busy = ((out.occupancy() > 0.5) | (prev > 0.5)).reshape(4, -1) & (m.measured_mask.reshape(1, -1) > 0)
    i = int(busy.sum(-1).argmax())
    assert torch.equal(vox, obs.voxels[i : i + 1]) and torch.equal(pro, obs.proprio[i : i + 1])
    torch.testing.assert_close(mem, prev[i : i + 1])
    assert set(vox.unique().tolist()) <= {-1.0, 0.0, 1.0} and 0 <= float(mem.min()) <= float(mem.max()) <= 1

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
        tiny_workcell, [Path(a)], repeats=2, rounds=1, warmup=0, torch_kinematics=True, jit_runtime=True
    )
    assert {k: (v["kinematics"], v["runtime"]) for k, v in both["bundles"].items()} == {
        str(a): ("warp", "static"),
        f"{a} (torch kinematics)": ("torch", "static"),
        f"{a} (jit runtime)": ("warp", "jit"),
    }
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

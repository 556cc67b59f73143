"""The one-command pipeline, bounded: reuse a perception bundle, a few P3O iterations, a short evaluation."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from toolaware_core.jobs.progress import ArtifactNote, parse_line
from toolaware_core.jobs.train_pipeline import PipelineConfig, train_everything
from toolaware_core.perception.bundle import ModelBundle
from toolaware_core.policy.bundle_io import load_policy
from toolaware_core.workcell import Workcell, load_workcell
from toolaware_core.workcell.io import save_workcell


@pytest.mark.slow
def test_pipeline_writes_bundle_and_report(
    tiny_workcell: Workcell, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # a 0.4 s episode keeps the evaluation short; 8 envs, 2 obstacles at most
    wc = dataclasses.replace(
        tiny_workcell,
        control=dataclasses.replace(tiny_workcell.control, episode_s=0.4),
        obstacles=dataclasses.replace(tiny_workcell.obstacles, count_max=2),
        source_dir=str(Path(tiny_workcell.source_dir)),
    )
    wc_path = save_workcell(wc, tmp_path / "tiny.yaml")
    wc = load_workcell(wc_path)
    per = ModelBundle.untrained(wc).save(tmp_path / "per.pt")
    cfg = PipelineConfig(
        budget_minutes=0.05, evaluation_minutes=0.0, eval_episodes=3, smoke=True, device="cpu",
        policy_envs=8, perception_bundle=str(per), out=str(tmp_path / "models" / "tiny.pt"), policy_iterations=1,
    )  # fmt: skip
    report = train_everything(wc_path, cfg, run_dir=tmp_path / "run", command="test")
    run = tmp_path / "run"
    for name in ("bundle.pt", "report.json", "report.md", "policy/policy_ckpt.pt"):
        assert (run / name).is_file(), name
    assert (tmp_path / "models" / "tiny.pt").is_file()
    rep = json.loads((run / "report.json").read_text())
    assert rep["policy"]["iterations"] == 1 and rep["policy"]["env_steps"] == 8 * 32
    ev = report["evaluation"]
    assert ev["episodes"] == 6
    for ctrl in (None, "rl_only", "ik_only", "random"):
        m = ev if ctrl is None else ev[ctrl]
        assert m["protective"]["episodes"] + m["engage"]["episodes"] == 6
        for k in ("success", "collision", "tool_violation"):
            assert 0.0 <= m["protective"][k] <= 100.0
    b = ModelBundle.load(run / "bundle.pt", wc)
    load_policy(b)
    assert "policy.protective.success" in b.metrics
    assert "| ik_only |" in (run / "report.md").read_text()
    arts = [x for x in map(parse_line, capsys.readouterr().out.splitlines()) if isinstance(x, ArtifactNote)]
    assert {a.kind for a in arts} >= {"bundle", "report"}

"""The policy commands: registered, help, and clear errors for bad input."""

from __future__ import annotations

from pathlib import Path

import pytest

from app.cli import build_parser, main
from toolaware_core.perception.bundle import ModelBundle
from toolaware_core.workcell import Workcell
from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH


def _train_teacher(run_dir: Path, *extra: str) -> list[str]:
    """argv of ``train policy`` with the teacher's imitation on the default cell, CPU, into ``run_dir``."""
    return ["train", "policy", "--workcell", str(DEFAULT_WORKCELL_PATH), "--imitation", "teacher", *extra,
            "--device", "cpu", "--run-dir", str(run_dir)]  # fmt: skip


def test_commands_are_registered() -> None:
    p = build_parser()
    for words in (
        ["train", "--smoke"],
        ["train", "policy", "--smoke"],
        ["eval", "policy", "--episodes", "3", "--json"],
    ):
        args = p.parse_args(words)
        assert callable(args._run)


def test_eval_policy_errors(workcell: Workcell, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["eval", "policy", "--episodes", "0", "--device", "cpu"]) == 2
    assert "--episodes" in capsys.readouterr().err
    for bad in ("0", "1.5", "nan"):
        assert main(["eval", "policy", "--switch-threshold", bad, "--device", "cpu"]) == 2
        assert "--switch-threshold" in capsys.readouterr().err
    b = ModelBundle.untrained(workcell).save(tmp_path / "no_policy.pt")
    rc = main(
        ["eval", "policy", "--workcell", str(DEFAULT_WORKCELL_PATH), "--bundle", str(b), "--device", "cpu"]
    )
    assert rc == 2
    assert "no trained policy" in capsys.readouterr().err
    assert main(["train", "policy", "--bundle", str(tmp_path / "missing.pt"), "--device", "cpu"]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_cost_limits_parsed_and_checked() -> None:
    from app.commands.train_policy import parse_cost_limits
    from toolaware_core.jobs.train_pipeline import policy_config
    from toolaware_core.policy.config import P3OConfig, PolicyConfigError

    assert parse_cost_limits(None) is None
    assert parse_cost_limits("8e-6,2.6e-5,0.01,0.02") == (8e-6, 2.6e-5, 0.01, 0.02)
    cfg = policy_config(False, 1.0, None, 0, parse_cost_limits("0,0,0.01,0.01"))
    assert cfg.cost_limits == (0.0, 0.0, 0.01, 0.01)
    assert policy_config(False, 1.0).cost_limits == P3OConfig().cost_limits
    for bad in ("0.1,0.1,0.1", "a,b,c,d", "-1,0,0,0", "nan,0,0,0", "inf,0,0,0"):
        with pytest.raises(PolicyConfigError, match="cost-limits.*collision, tool_violation"):
            parse_cost_limits(bad)


def test_policy_config_overrides() -> None:
    """Named P3OConfig fields override the preset; None keeps the preset's value."""
    from toolaware_core.jobs.train_pipeline import policy_config
    from toolaware_core.policy.config import P3OConfig

    cfg = policy_config(True, 2.0, imitation_target="teacher", rl_loss_weight=0.0, desired_kl=None)
    assert (cfg.imitation_target, cfg.rl_loss_weight) == ("teacher", 0.0)
    assert cfg.desired_kl == P3OConfig.smoke().desired_kl and cfg.budget_minutes == 2.0


def test_policy_inputs_parsed_and_checked() -> None:
    from app.commands.train_policy import parse_policy_inputs
    from toolaware_core.errors import ToolawareError

    assert parse_policy_inputs(None) is None
    assert parse_policy_inputs("none") == ()
    assert parse_policy_inputs("clearance, ik_step") == ("ik_step", "clearance")
    with pytest.raises(ToolawareError, match="allowed: any of"):
        parse_policy_inputs("ik_step,depth")


def test_teacher_softmin_is_checked(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    rc = main(
        ["train", "policy", "--workcell", str(DEFAULT_WORKCELL_PATH), "--imitation", "teacher",
         "--teacher-softmin", "0", "--device", "cpu", "--run-dir", str(tmp_path)]
    )  # fmt: skip
    assert rc == 2
    assert "softmin_temperature: got 0.0; allowed: > 0" in capsys.readouterr().err


def test_perceived_teacher_options_are_checked(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    base = _train_teacher(tmp_path, "--teacher-scene", "perceived")
    for bad, msg in (("soon", "--teacher-closing-tau: got 'soon'"), ("-1", "closing_tau_s: got -1.0")):
        assert main([*base, "--teacher-closing-tau", bad]) == 2
        assert msg in capsys.readouterr().err
    for bad in ("0", "1.5", "nan"):
        assert main(["eval", "policy", "--teacher-clearance", bad, "--device", "cpu"]) == 2
        assert "--teacher-clearance" in capsys.readouterr().err


def test_teacher_near_target_parsed_and_checked(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    from app.commands.train_policy import parse_near_target
    from toolaware_core.errors import ToolawareError

    assert parse_near_target(None) is None
    assert parse_near_target("0.15") == (0.15, 0.03)
    assert parse_near_target("0.2,0.02") == (0.2, 0.02)
    for bad in ("x", "0.15,2", "0,0.03", "0.1,0.02,0.3"):
        with pytest.raises(ToolawareError, match="--teacher-near-target"):
            parse_near_target(bad)
    # D above the body d0 is refused by the teacher's own check
    base = _train_teacher(tmp_path, "--teacher-clearance", "0.05")
    assert main([*base, "--teacher-near-target", "0.15,0.08"]) == 2
    assert "clearance_near_m: got 0.08" in capsys.readouterr().err
    assert main(["eval", "policy", "--teacher-near-target", "2", "--device", "cpu"]) == 2
    assert "--teacher-near-target" in capsys.readouterr().err


def test_teacher_approach_parsed_and_checked(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    from app.commands.train_policy import parse_approach
    from toolaware_core.errors import ToolawareError

    assert parse_approach(None) is None
    assert parse_approach("0.3") == (0.3, 0.02)
    assert parse_approach("0.5,0.01") == (0.5, 0.01)
    for bad in ("x", "0", "0.3,1.5", "0.3,-0.01", "0.3,0.02,1", "nan"):
        with pytest.raises(ToolawareError, match="--teacher-approach"):
            parse_approach(bad)
    # a floor at or above the body d0 is refused by the teacher's own check
    base = _train_teacher(tmp_path, "--teacher-clearance", "0.05")
    assert main([*base, "--teacher-approach", "0.3,0.06"]) == 2
    assert "approach_floor_m: got 0.06" in capsys.readouterr().err
    assert main(["eval", "policy", "--teacher-approach", "0.3,2", "--device", "cpu"]) == 2
    assert "--teacher-approach" in capsys.readouterr().err


def test_teacher_detour_reaches_the_training_config(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """``train policy --teacher-detour`` sets TeacherConfig.detour of the run (the training phase is
    replaced by one that records its config and stops)."""
    import toolaware_core.jobs.train_pipeline as pipeline
    from toolaware_core.errors import ToolawareError

    seen = []

    def record(wc, bundle, cfg, *a, **k):  # noqa: ANN001, ANN002, ANN003, ANN202
        seen.append(cfg)
        raise ToolawareError("recorded")

    monkeypatch.setattr(pipeline, "train_policy_phase", record)
    base = _train_teacher(tmp_path)
    assert main([*base, "--teacher-detour"]) == 2 and main(base) == 2
    assert "recorded" in capsys.readouterr().err
    assert [c.teacher.detour for c in seen] == [True, False]


def test_teacher_detour_reaches_the_evaluation_config(monkeypatch: pytest.MonkeyPatch) -> None:
    """``evaluate_bundle(teacher_detour=True)`` (``eval policy --teacher-detour``) gives the evaluation's
    teachers TeacherConfig.detour (the evaluation is replaced by one that records its config)."""
    import toolaware_core.jobs.train_pipeline as pipeline
    from toolaware_core.workcell import load_workcell

    seen = []

    def record(make_world, wc, cfg, **k):  # noqa: ANN001, ANN003, ANN202
        seen.append(cfg)
        raise RuntimeError("recorded")

    monkeypatch.setattr(pipeline, "evaluate", record)
    wc = load_workcell(DEFAULT_WORKCELL_PATH)
    bundle = ModelBundle.load(Path(__file__).resolve().parents[2] / "models" / "indy7_paper.pt", wc)
    for flag in (True, False):
        with pytest.raises(RuntimeError, match="recorded"):
            pipeline.evaluate_bundle(wc, bundle, 2, "cpu", teacher_detour=flag)
    assert [c.teacher.detour for c in seen] == [True, False]


def test_eval_policy_only_picks_the_controllers(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """``eval policy --only a,b`` evaluates exactly those controllers in that order; unknown, repeated
    or empty names are refused before anything is loaded (the evaluation is replaced by a recorder)."""
    import toolaware_core.jobs.train_pipeline as pipeline

    seen = []

    def record(wc, bundle, episodes, device, *, controllers, **k):  # noqa: ANN001, ANN003, ANN202
        seen.append(controllers)
        return {"episodes": 2 * episodes}

    monkeypatch.setattr(pipeline, "evaluate_bundle", record)
    base = ["eval", "policy", "--workcell", str(DEFAULT_WORKCELL_PATH), "--episodes", "1", "--device", "cpu"]
    assert main([*base, "--only", "guarded,ours"]) == 0
    assert main([*base, "--guarded"]) == 0
    assert seen == [("guarded", "ours"), ("ours", "rl_only", "ik_only", "guarded")]
    capsys.readouterr()
    for bad in ("guarded,nope", "ours,ours", ","):
        assert main([*base, "--only", bad]) == 2
        err = capsys.readouterr().err
        assert "--only" in err and "perceived_teacher" in err
    assert len(seen) == 2


def test_rollout_switch_flag_reaches_the_config(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``--rollout-switch`` sets ``P3OConfig.rollout_switch`` (off without it); with ``--rollout-guard``
    it is refused with the config's error."""
    import toolaware_core.jobs.train_pipeline as tp

    seen: list[object] = []

    class Stop(Exception):
        pass

    def capture(wc, bundle, cfg, *a, **k):  # noqa: ANN001, ANN002, ANN003, ANN202
        seen.append(cfg)
        raise Stop

    monkeypatch.setattr(tp, "train_policy_phase", capture)
    base = ["train", "policy", "--workcell", str(DEFAULT_WORKCELL_PATH), "--device", "cpu", "--run-dir",
            str(tmp_path)]  # fmt: skip
    for extra, want in (([], False), (["--rollout-switch"], True)):
        with pytest.raises(Stop):
            main([*base, *extra])
        assert seen[-1].rollout_switch is want  # type: ignore[attr-defined]
    n = len(seen)
    argv = _train_teacher(tmp_path, "--distill", "--rollout-guard", "0", "--rollout-switch")
    assert main(argv) == 2 and len(seen) == n


def test_a_near_point_critic_gets_a_world_with_near_points(monkeypatch: pytest.MonkeyPatch) -> None:
    """Policy training and ``eval policy`` on a bundle whose critic reads the near points
    (``critic_near_points``) build their worlds with near points, without ``--teacher-near-points`` or
    ``--near-points``; other bundles without them (``make_world`` is replaced by a recorder)."""
    import dataclasses

    import toolaware_core.jobs.train_pipeline as pipeline
    from toolaware_core.perception.model import PerceptionModel
    from toolaware_core.workcell import load_workcell

    seen: list[bool] = []

    def record(wc, n, device, seed, mode=None, training=False, near_points=False):  # noqa: ANN001, ANN202
        seen.append(near_points)
        raise RuntimeError("recorded")

    monkeypatch.setattr(pipeline, "make_world", record)
    wc = load_workcell(DEFAULT_WORKCELL_PATH)
    fast = ModelBundle.load(Path(__file__).resolve().parents[2] / "models" / "indy7_paper_fast.pt", wc)
    cfg = dataclasses.replace(fast.perception.config, critic_near_points=True)
    near = dataclasses.replace(fast, perception=PerceptionModel.from_workcell(wc, cfg))
    assert near.perception.near and not fast.perception.near
    p3o = pipeline.policy_config(True, 0.1, num_envs=2)
    for b in (near, fast):
        with pytest.raises(RuntimeError, match="recorded"):
            pipeline.train_policy_phase(wc, b, p3o, Path("unused"), "cpu")
        with pytest.raises(RuntimeError, match="recorded"):
            pipeline.evaluate_bundle(wc, b, 2, "cpu", show_progress=False)
    assert seen == [True, True, False, False]


def test_bundle_compose_keeps_the_policy_and_takes_the_perception(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``toolaware bundle compose``: the written bundle has the policy bundle's policy tensors and the
    perception bundle's perception tensors, exactly; an existing ``--out``, a bundle without a policy and a
    perception with another encoder are refused with the reason, and nothing is written."""
    import dataclasses

    import torch

    from toolaware_core.perception.model import PerceptionModel
    from toolaware_core.workcell import load_workcell

    wc = load_workcell(DEFAULT_WORKCELL_PATH)
    shipped = ModelBundle.load(Path(__file__).resolve().parents[2] / "models" / "indy7_paper.pt", wc)
    heads = PerceptionModel.from_workcell(wc, shipped.perception.config)
    heads.load_state_dict(shipped.perception.state_dict())
    with torch.no_grad():
        heads.critic[-1].bias.add_(1.0)  # another critic on the same encoder
    perc = dataclasses.replace(shipped, perception=heads, policy=None).save(tmp_path / "heads.pt")
    pol = shipped.save(tmp_path / "pol.pt")
    out = tmp_path / "out.pt"
    argv = ["bundle", "compose", "--policy", str(pol), "--perception", str(perc), "--out", str(out)]
    assert main(argv) == 0
    got = ModelBundle.load(out, wc)
    assert got.policy is not None
    for k, v in shipped.policy["state_dict"].items():
        assert torch.equal(got.policy["state_dict"][k], v)
    for k, v in heads.state_dict().items():
        assert torch.equal(got.perception.state_dict()[k].cpu(), v.cpu())
    assert "bundle compose" in got.command
    assert main(argv) == 2 and "exists" in capsys.readouterr().err
    assert main([*argv[:3], str(perc), *argv[4:-1], str(tmp_path / "b.pt")]) == 2
    assert "no trained policy" in capsys.readouterr().err
    other = PerceptionModel.from_workcell(wc, shipped.perception.config)  # a fresh encoder
    bad = dataclasses.replace(shipped, perception=other, policy=None).save(tmp_path / "other.pt")
    assert main([*argv[:5], str(bad), "--out", str(tmp_path / "c.pt")]) == 2
    assert "encoder differs" in capsys.readouterr().err
    assert not (tmp_path / "b.pt").exists() and not (tmp_path / "c.pt").exists()

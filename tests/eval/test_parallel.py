"""Trials in worker processes give the same rows as the serial run; the dispatcher keeps unit order."""

from __future__ import annotations

from dataclasses import dataclass

from toolaware_core.control.mppi import MppiConfig
from toolaware_core.eval.parallel import resolve_device, run_units
from toolaware_core.eval.table1 import Table1Config, run_table1


def _key(r) -> tuple:  # noqa: ANN001
    return (r.method, r.condition, r.seed, r.outcome, r.steps, r.min_clearance, r.final_pos_err)


def test_serial_and_parallel_trials_match(workcell) -> None:  # noqa: ANN001
    cfg = Table1Config(
        trials=2,
        methods=("gt+apf", "hull+mppi"),
        conditions=("0.4",),
        camera_decimation=8,
        controller_options={"hull+mppi": {"mppi": MppiConfig(num_samples=16), "device": "cpu"}},
    )
    t_serial, serial = run_table1(workcell, cfg, workers=1)
    t_par, par = run_table1(workcell, cfg, workers=2)
    assert [_key(r) for r in serial] == [_key(r) for r in par]
    assert [(r.method, r.seed) for r in par] == [
        ("gt+apf", 0),
        ("gt+apf", 1),
        ("hull+mppi", 0),
        ("hull+mppi", 1),
    ]
    no_latency = lambda t: {k: {f: x for f, x in v.items() if f != "latency_ms_p50"} for k, v in t.items()}  # noqa: E731
    assert no_latency(t_serial) == no_latency(t_par)


@dataclass(frozen=True)
class _Square:
    x: int
    gpu: bool = False

    def label(self) -> str:
        return str(self.x)

    def run(self, workcell: object) -> int:
        return self.x * self.x


def test_rows_keep_the_order_of_the_units(workcell) -> None:  # noqa: ANN001
    units = [_Square(i, gpu=i % 3 == 0) for i in range(7)]
    assert run_units(workcell, units, workers=2, gpu_workers=1, quiet=True) == [i * i for i in range(7)]


def test_device_auto_falls_back_to_cpu_without_a_gpu() -> None:
    import torch

    assert resolve_device("cpu") == "cpu"
    assert resolve_device("auto") == ("cuda" if torch.cuda.is_available() else "cpu")


def test_nothing_starts_after_the_deadline(workcell) -> None:  # noqa: ANN001
    import time

    units = [_Square(i) for i in range(3)]
    assert run_units(workcell, units, workers=1, deadline=time.monotonic() - 1, quiet=True) == [None] * 3
    got = run_units(workcell, units, workers=1, dispatch_key=lambda u: -u.x, quiet=True)
    assert got == [0, 1, 4]  # started last-first, rows still in unit order

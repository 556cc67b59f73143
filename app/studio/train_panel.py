"""The Train panel: "Train for this setup" starts ``toolaware train --workcell <saved yaml>`` as a child
process under the job manager (``toolaware_core.jobs``), with a progress bar, live metric curves, time
left and cancel; at the end an evaluation summary and one click to run the new model live. Earlier
models (``runs/<id>/``) stay selectable.

The job manager's monitor thread calls :meth:`TrainPanel._on_job`; nothing here blocks the GUI.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import viser

from app.studio.editor import WorkcellEditor
from toolaware_core.jobs.errors import JobError
from toolaware_core.jobs.manager import JobManager, JobManagerConfig
from toolaware_core.jobs.store import JobRecord
from toolaware_core.workcell import load_workcell
from toolaware_core.workcell.summary import REPO_ROOT, WORKCELLS_DIR

MAX_CURVES = 3
"""Metrics plotted live (the first ones a job reports)."""


def bundle_of(rec: JobRecord) -> str | None:
    """Relative path of the model bundle a finished job declared, if any."""
    for a in rec.artifacts:
        if a.get("kind") == "bundle":
            return a["path"]
    return None


def format_eta(eta_s: float | None) -> str:
    """``'12 min 05 s left'``-style text for seconds left (``'—'`` when unknown)."""
    if eta_s is None:
        return "time left: —"
    s = int(round(eta_s))
    return f"time left: {s // 60} min {s % 60:02d} s" if s >= 60 else f"time left: {s} s"


class TrainPanel:
    """Builds the Train tab; see the module docstring.

    Args:
        kind: job kind to submit (``train``; tests use ``selftest``).
        params: extra job parameters merged over the GUI's (tests bound the job this way).
        on_use_model: called with a bundle path when the user picks a model to run live.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        tab: Any,
        editor: WorkcellEditor,
        *,
        runs_dir: Path | None = None,
        workcells_dir: Path = WORKCELLS_DIR,
        kind: str = "train",
        params: dict[str, Any] | None = None,
        on_use_model: Callable[[Path], None] | None = None,
    ) -> None:
        self.server = server
        self.editor = editor
        self.kind = kind
        self.extra_params = dict(params or {})
        self.on_use_model = on_use_model
        self.workcells_dir = Path(workcells_dir)
        self.manager: JobManager | None = None
        manager_error = ""
        try:
            self.manager = JobManager(
                JobManagerConfig(
                    runs_root=Path(runs_dir or REPO_ROOT / "runs"), workcells_root=self.workcells_dir
                )
            ).start()
        except JobError as e:  # e.g. a `toolaware serve` already manages runs/
            manager_error = str(e)
        self.job_id: str | None = None
        """The job this panel started last."""
        self._curve: dict[str, list[float]] = {}
        self._curve_t: list[float] = []
        self._model_paths: dict[str, Path] = {}
        self._lock = threading.Lock()
        gui = server.gui
        with tab:
            self.intro = gui.add_markdown(
                "Trains perception, safety critics and policy for the **saved** workcell "
                "(Configure → Save YAML first)."
            )
            self.budget = gui.add_number("Budget [min]", 20.0, min=0.1, step=1.0)
            self.device = gui.add_dropdown("Device", ("auto", "cpu", "cuda"), initial_value="auto")
            self.episodes = gui.add_number("Evaluation episodes", 1000, min=1, step=100)
            self.smoke = gui.add_checkbox("Smoke run (small, minutes on a CPU)", False)
            self.train_btn = gui.add_button("Train for this setup", icon=viser.Icon.SCHOOL, color="green")
            self.cancel_btn = gui.add_button("Cancel training", color="red", disabled=True)
            self.progress = gui.add_progress_bar(0.0, animated=False)
            self.job_md = gui.add_markdown("No training job yet.")
            self.curves = self._new_plot(())
            self.summary_md = gui.add_markdown("")
            self.use_new_btn = gui.add_button("Use this model live", disabled=True)
            self.models = gui.add_dropdown("Earlier models", ("(none)",))
            self.use_old_btn = gui.add_button("Use selected model live", disabled=True)
        self._wire()
        if self.manager is None:
            self.train_btn.disabled = True
            self.job_md.content = f"**Training unavailable** — {manager_error}"
            return
        self.manager.add_listener(self._on_job)
        self.refresh_models()

    def _new_plot(self, names: tuple[str, ...]) -> Any:
        series: tuple[dict[str, Any], ...] = ({"label": "done [%]"},) + tuple(
            {"label": n, "stroke": c, "width": 2}
            for n, c in zip(names, ("#1f77b4", "#d62728", "#2ca02c"), strict=False)
        )
        if len(series) < 2:
            series = (*series, {"label": "(no metrics yet)"})
        # x = progress on a fixed axis [0, 100] %; two NaN samples (nothing drawn) until data arrives
        data = (np.array([0.0, 100.0]),) + tuple(np.full(2, np.nan) for _ in range(len(series) - 1))
        series_any: Any = series
        return self.server.gui.add_uplot(
            data=data,
            series=series_any,
            title="Training metrics",
            scales={"x": {"time": False, "auto": False, "range": [0.0, 100.0]}},
            aspect=1.6,
        )

    def _wire(self) -> None:
        @self.train_btn.on_click
        def _(_: Any) -> None:
            self.train()

        @self.cancel_btn.on_click
        def _(_: Any) -> None:
            self.cancel()

        @self.use_new_btn.on_click
        def _(_: Any) -> None:
            if self.job_id is not None:
                self.use_model(self.job_id)

        @self.use_old_btn.on_click
        def _(_: Any) -> None:
            path = self._model_paths.get(self.models.value)
            if path is not None:
                self.use_model_path(path)

    # -- actions --------------------------------------------------------------------------------
    def saved_workcell_name(self) -> str | None:
        """Stem of the saved YAML equal to the current workcell, or None (unsaved edits)."""
        p = self.editor.path
        if p is None or not p.is_file() or p.resolve().parent != self.workcells_dir.resolve():
            return None
        try:
            same = load_workcell(p) == self.editor.workcell
        except Exception:
            return None
        return p.stem if same else None

    def train(self) -> JobRecord | None:
        """Submit a training job for the saved workcell; None (with a message) if it is not saved."""
        name = self.saved_workcell_name()
        if name is None:
            self.job_md.content = (
                "**Refused** — the workcell has unsaved changes (or was never saved in `workcells/`): "
                "save it in Configure → Save YAML, then train."
            )
            return None
        if self.manager is None:
            return None
        params: dict[str, Any] = {}
        if self.kind == "train":
            params = {
                "budget_minutes": float(self.budget.value),
                "device": self.device.value,
                "episodes": int(self.episodes.value),
                "smoke": bool(self.smoke.value),
            }
        params.update(self.extra_params)
        try:
            rec = self.manager.submit(self.kind, workcell=name, params=params)
        except Exception as e:
            self.job_md.content = f"**Refused** — {e}"
            return None
        with self._lock:
            self.job_id = rec.id
            self._curve, self._curve_t = {}, []
        self.curves.remove()
        self.curves = self._new_plot(())
        self.summary_md.content = ""
        self.use_new_btn.disabled = True
        self.cancel_btn.disabled = False
        self.progress.value = 0.0  # type: ignore[misc]
        self.job_md.content = f"Job `{rec.id}` queued: `toolaware {' '.join(rec.argv[:3])} …`"
        return rec

    def cancel(self) -> None:
        """Cancel the running job (it ends ``cancelled``; its log stays in ``runs/<id>/``)."""
        if self.job_id is None or self.manager is None:
            return
        try:
            self.manager.cancel(self.job_id)
        except Exception as e:
            self.job_md.content = f"**Cannot cancel** — {e}"

    def use_model(self, job_id: str) -> Path | None:
        """Hand the bundle of ``job_id`` to the live panel."""
        if self.manager is None:
            return None
        rec = self.manager.get(job_id)
        rel = bundle_of(rec)
        if rel is None:
            self.summary_md.content = f"Job `{job_id}` declared no model bundle."
            return None
        path = self.manager.job_dir(job_id) / rel
        self.use_model_path(path)
        return path

    def refresh_models(self) -> None:
        """List the earlier models, newest first: finished jobs that declared a bundle, and any other
        ``runs/<id>/bundle.pt`` (e.g. from ``toolaware train`` on the command line)."""
        if self.manager is None:
            return
        found: dict[str, Path] = {}
        for r in reversed(self.manager.list("succeeded")):
            rel = bundle_of(r)
            if rel is not None:
                found[f"{r.id} ({r.workcell})"] = self.manager.job_dir(r.id) / rel
        known = {p.resolve() for p in found.values()}
        runs = sorted(
            self.manager.runs_root.glob("*/bundle.pt"), key=lambda p: p.stat().st_mtime, reverse=True
        )
        for p in runs:
            if p.resolve() not in known:
                found[f"{p.parent.name} (runs/)"] = p
        self._model_paths = found
        labels = tuple(found) or ("(none)",)
        self.models.options = labels
        self.use_old_btn.disabled = labels == ("(none)",)

    def use_model_path(self, path: Path) -> None:
        """Hand a bundle file to the live panel."""
        if self.on_use_model is not None:
            self.on_use_model(path)
        self.summary_md.content += f"\n\nNow live: `{path}`"

    # -- job manager thread -----------------------------------------------------------------------
    def _on_job(self, rec: JobRecord) -> None:
        if rec.id != self.job_id:
            if rec.status == "succeeded":
                self.refresh_models()
            return
        self.progress.value = round(100.0 * rec.fraction, 1)  # type: ignore[misc]
        self.progress.animated = rec.status == "running"
        self._add_point(rec)
        if rec.status in ("queued", "running"):
            self.job_md.content = (
                f"Job `{rec.id}` **{rec.status}** · {100 * rec.fraction:.0f} % · {format_eta(rec.eta_s)}"
                + (f" · {rec.message}" if rec.message else "")
            )
            return
        self.cancel_btn.disabled = True
        took = (rec.finished_at or time.time()) - (rec.started_at or rec.created_at)
        self.job_md.content = f"Job `{rec.id}` **{rec.status}** after {took:.0f} s" + (
            f": {rec.error}" if rec.error else ""
        )
        lines = ["| metric | final value |", "| --- | --- |"]
        lines += [f"| {k} | {v:.4g} |" for k, v in sorted(rec.metrics.items())]
        arts = ", ".join(f"`{a['path']}` ({a['kind']})" for a in rec.artifacts) or "none"
        text = "**Evaluation summary**\n\n" + "\n".join(lines) + f"\n\nFiles: {arts}"
        report = self._report_md(rec)
        if report:
            text += "\n\n" + report
        self.summary_md.content = text
        self.use_new_btn.disabled = bundle_of(rec) is None or rec.status != "succeeded"
        self.refresh_models()

    def _report_md(self, rec: JobRecord) -> str:
        """The job's markdown report (``report.md`` artifact), shortened, or ''."""
        assert self.manager is not None
        for a in rec.artifacts:
            if a.get("path", "").endswith(".md"):
                p = self.manager.job_dir(rec.id) / a["path"]
                if p.is_file():
                    text = p.read_text(errors="replace")
                    return text if len(text) <= 6000 else text[:6000] + "\n\n… (see the full report file)"
        return ""

    def _add_point(self, rec: JobRecord) -> None:
        if not rec.metrics or rec.started_at is None:
            return
        with self._lock:
            names = tuple(self._curve) or tuple(sorted(rec.metrics))[:MAX_CURVES]
            if not self._curve:
                self._curve = {n: [] for n in names}
                self.curves.remove()
                self.curves = self._new_plot(names)
            self._curve_t.append(100.0 * rec.fraction)
            for n in names:
                self._curve[n].append(float(rec.metrics.get(n, np.nan)))
            data = (np.asarray(self._curve_t),) + tuple(np.asarray(v) for v in self._curve.values())
        self.curves.data = data

    def close(self) -> None:
        """Stop the job manager (a running training is terminated and marked interrupted)."""
        if self.manager is not None:
            self.manager.stop()

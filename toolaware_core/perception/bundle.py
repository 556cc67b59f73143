"""The model bundle: one ``.pt`` file with everything the runtime needs for one workcell.

File layout (a plain dict saved with ``torch.save``; loaded with ``weights_only=True``)::

    format          "toolaware-bundle"
    version         1
    workcell_hash   16 hex digits (toolaware_core.workcell.workcell_hash) of the cell it was trained for
    workcell_name   the cell's name (for messages only)
    perception      {"config": PerceptionConfig.to_dict(), "grid_shape": [nx, ny, nz], "proprio_dim": P,
                     "state_dict": weights and buffers (the proprio normalizer is in it:
                     proprio_mean, proprio_std)}
    normalizers     {"proprio_mean": [P], "proprio_std": [P]} (copies, for readers without the model)
    policy          None, or the policy section (issue 5): {"hparams": {...}, "state_dict": {...}, ...}
                    with whatever plain data the policy needs; this module stores it as given
    metrics         {name: number} measured on held-out episodes (e.g. ``eval perception``)
    command         the command line that made the bundle
    created         ISO-8601 UTC time
    extra           free plain data (training config, git revision, ...)

``ModelBundle.load(path, workcell)`` refuses a bundle made for another workcell (different hash) with a
:class:`~toolaware_core.errors.BundleError` naming both hashes.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from toolaware_core.errors import BundleError
from toolaware_core.perception.config import PerceptionConfig
from toolaware_core.perception.model import PerceptionModel
from toolaware_core.workcell import Workcell, workcell_hash

BUNDLE_FORMAT = "toolaware-bundle"
"""Value of the ``format`` key."""
BUNDLE_VERSION = 1
"""Current layout version."""


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat()


@dataclass
class ModelBundle:
    """Perception model (+ optional policy section) trained for one workcell.

    Attributes are plain; :meth:`save` writes them, :meth:`load` checks the workcell and rebuilds the model.
    """

    workcell_hash: str
    """Hash of the workcell the weights were trained for."""
    perception: PerceptionModel
    """The encoder-decoder with the two critic heads (eval mode, on CPU unless moved)."""
    workcell_name: str = ""
    """Name of that workcell (messages only)."""
    policy: dict[str, Any] | None = None
    """Policy section (issue 5) as plain data, or None when no policy is trained yet."""
    metrics: dict[str, float] = field(default_factory=dict)
    """Held-out metrics (name -> number)."""
    command: str = ""
    """The command line that made the bundle."""
    created: str = field(default_factory=_now)
    """ISO-8601 UTC creation time."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Free plain data (training config, ...)."""

    @property
    def trained(self) -> bool:
        """False for :meth:`untrained` bundles (random weights)."""
        return not bool(self.extra.get("untrained", False))

    @classmethod
    def untrained(
        cls, workcell: Workcell, config: PerceptionConfig | None = None, seed: int = 0
    ) -> ModelBundle:
        """A bundle with freshly initialized weights (deterministic per ``seed``), for plumbing and tests."""
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            model = PerceptionModel.from_workcell(workcell, config).eval()
        return cls(
            workcell_hash=workcell_hash(workcell),
            perception=model,
            workcell_name=workcell.name,
            command="ModelBundle.untrained",
            extra={"untrained": True},
        )

    def with_policy(self, section: dict[str, Any]) -> ModelBundle:
        """A copy of this bundle carrying ``section`` as its policy (the perception part is shared)."""
        return dataclasses.replace(self, policy=section)

    def with_perception_of(self, other: ModelBundle) -> ModelBundle:
        """A copy of this bundle (its policy) with ``other``'s perception: its occupancy decoder and
        critics on this bundle's latent, its (perception) metrics, and in ``extra`` the command that made
        it (``perception_from``). BundleError when the two are for different workcells or their
        encoders differ in any tensor (the policy reads the latent; a heads-only or critic-only run keeps
        the encoder), naming the first that differs."""
        from toolaware_core.perception.train import HEAD_PREFIXES

        if other.workcell_hash != self.workcell_hash:
            raise BundleError(
                f"perception from another bundle: it is for workcell hash {other.workcell_hash} "
                f"({other.workcell_name or 'unnamed'}), this one for {self.workcell_hash}"
            )
        mine, theirs = self.perception.state_dict(), other.perception.state_dict()
        for k, v in mine.items():
            if k.startswith(HEAD_PREFIXES):
                continue
            w = theirs.get(k)
            if w is None or w.shape != v.shape or not torch.equal(w.cpu(), v.cpu()):
                raise BundleError(
                    f"perception from another bundle: its encoder differs from this bundle's at {k!r}, so this bundle's "
                    "policy would read another latent; allowed: a perception trained from this bundle with "
                    "--heads-only or --critic-only"
                )
        more = [k for k in theirs if k not in mine and not k.startswith(HEAD_PREFIXES)]
        if more:
            raise BundleError(
                f"perception from another bundle: its encoder has tensors this bundle's lacks: {more[:3]}"
            )
        extra = {**self.extra, "perception_from": other.command, "perception_created": other.created}
        return dataclasses.replace(
            self, perception=other.perception, metrics=dict(other.metrics), extra=extra
        )

    def check_workcell(self, workcell: Workcell) -> None:
        """Raise BundleError when this bundle was made for another workcell than ``workcell``."""
        h = workcell_hash(workcell)
        if h != self.workcell_hash:
            raise BundleError(
                f"model bundle was trained for workcell hash {self.workcell_hash} "
                f"({self.workcell_name or 'unnamed'}), but workcell {workcell.name!r} has hash {h}: "
                "retrain for this cell (toolaware train perception --workcell ...) or load its own bundle"
            )

    def to_dict(self) -> dict[str, Any]:
        """The plain dict written by :meth:`save`."""
        m = self.perception
        sd = {k: v.detach().cpu().clone() for k, v in m.state_dict().items()}
        return {
            "format": BUNDLE_FORMAT,
            "version": BUNDLE_VERSION,
            "workcell_hash": self.workcell_hash,
            "workcell_name": self.workcell_name,
            "perception": {
                "config": m.config.to_dict(),
                "grid_shape": list(m.grid_shape),
                "proprio_dim": m.proprio_dim,
                "state_dict": sd,
            },
            "normalizers": {
                "proprio_mean": m.proprio_mean.detach().cpu().clone(),
                "proprio_std": m.proprio_std.detach().cpu().clone(),
            },
            "policy": self.policy,
            "metrics": {k: float(v) for k, v in self.metrics.items()},
            "command": self.command,
            "created": self.created,
            "extra": self.extra,
        }

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write atomically to ``path`` (a temporary file, then a rename); returns the path."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_name(p.name + ".tmp")
        torch.save(self.to_dict(), tmp)
        tmp.replace(p)
        return p

    @classmethod
    def from_dict(cls, d: dict[str, Any], workcell: Workcell, source: str = "<dict>") -> ModelBundle:
        """Rebuild from :meth:`to_dict` output, checking the format and the workcell."""
        if not isinstance(d, dict) or d.get("format") != BUNDLE_FORMAT:
            raise BundleError(f"{source}: not a Toolaware model bundle (format key missing or wrong)")
        if int(d.get("version", -1)) > BUNDLE_VERSION:
            raise BundleError(
                f"{source}: bundle version {d.get('version')} is newer than this Toolaware "
                f"(reads up to {BUNDLE_VERSION})"
            )
        try:
            hash_ = str(d["workcell_hash"])
            per = d["perception"]
            cfg = PerceptionConfig.from_dict(dict(per["config"]))
        except (KeyError, TypeError, ValueError) as e:
            raise BundleError(f"{source}: bundle is missing or has a bad field: {e}") from e
        bundle_name = str(d.get("workcell_name", ""))
        h = workcell_hash(workcell)
        if h != hash_:
            raise BundleError(
                f"{source}: model bundle was trained for workcell hash {hash_} ({bundle_name or 'unnamed'}), "
                f"but workcell {workcell.name!r} has hash {h}: retrain for this cell "
                "(toolaware train perception --workcell ...) or load the bundle made for it"
            )
        model = PerceptionModel.from_workcell(workcell, cfg)
        try:
            model.load_state_dict(per["state_dict"])
        except (RuntimeError, KeyError) as e:
            raise BundleError(f"{source}: perception weights do not fit the model: {e}") from e
        model.eval()
        return cls(
            workcell_hash=hash_,
            perception=model,
            workcell_name=bundle_name,
            policy=d.get("policy"),
            metrics=dict(d.get("metrics") or {}),
            command=str(d.get("command", "")),
            created=str(d.get("created", "")),
            extra=dict(d.get("extra") or {}),
        )

    @classmethod
    def load(cls, path: str | os.PathLike[str], workcell: Workcell, device: str = "cpu") -> ModelBundle:
        """Read ``path`` for ``workcell``; BundleError if missing, corrupt or made for another cell."""
        p = Path(path)
        if not p.is_file():
            raise BundleError(f"model bundle {str(p)!r} does not exist")
        try:
            d = torch.load(p, map_location="cpu", weights_only=True)
        except Exception as e:  # noqa: BLE001 - any unpickling failure is a corrupt file
            raise BundleError(f"model bundle {str(p)!r} cannot be read: {e}") from e
        b = cls.from_dict(d, workcell, source=str(p))
        b.perception.to(device)
        return b


def models_dir() -> Path:
    """The repository's ``models/`` folder (shipped bundles)."""
    from toolaware_core.workcell.summary import REPO_ROOT

    return REPO_ROOT / "models"


def shipped_bundle_path(workcell_path: str | os.PathLike[str]) -> Path:
    """``models/<workcell file stem>.pt``, the shipped bundle of a workcell file (may not exist)."""
    return models_dir() / f"{Path(workcell_path).stem}.pt"


def load_shipped_bundle(
    workcell: Workcell, workcell_path: str | os.PathLike[str] | None = None, device: str = "cpu"
) -> ModelBundle:
    """The shipped bundle for ``workcell``: ``models/<stem>.pt`` when ``workcell_path`` is given, else the
    first ``models/*.pt`` whose hash matches. BundleError (naming what was tried) when there is none."""
    if workcell_path is not None:
        p = shipped_bundle_path(workcell_path)
        if not p.is_file():
            raise BundleError(
                f"no shipped model bundle {str(p)!r} for workcell {workcell.name!r}: train one with "
                f"'toolaware train perception --workcell {workcell_path}' or pass --bundle"
            )
        return ModelBundle.load(p, workcell, device)
    h = workcell_hash(workcell)
    for p in sorted(models_dir().glob("*.pt")):
        try:
            d = torch.load(p, map_location="cpu", weights_only=True)
        except Exception:  # noqa: BLE001 - skip unreadable files while searching
            continue
        if isinstance(d, dict) and d.get("workcell_hash") == h:
            b = ModelBundle.from_dict(d, workcell, source=str(p))
            b.perception.to(device)
            return b
    raise BundleError(
        f"no model bundle in {str(models_dir())!r} was trained for workcell {workcell.name!r} (hash {h}); "
        "train one with 'toolaware train perception --workcell FILE'"
    )

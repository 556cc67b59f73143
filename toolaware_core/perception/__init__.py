"""Perception: voxelizer, encoder-decoder with occupancy memory, body/tool safety critics, training.

Public API (imported lazily, so that ``features`` and ``voxelizer`` stay light)::

    PerceptionModel, PerceptionOutput      model.py   (encoder-decoder + critic heads)
    ModelBundle                            bundle.py  (the .pt file the runtime loads)
    PerceptionConfig, PerceptionTrainConfig config.py
"""

from typing import Any

_EXPORTS = {
    "PerceptionModel": "model",
    "PerceptionOutput": "model",
    "ModelBundle": "bundle",
    "PerceptionConfig": "config",
    "PerceptionTrainConfig": "config",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        import importlib

        return getattr(importlib.import_module(f"toolaware_core.perception.{_EXPORTS[name]}"), name)
    raise AttributeError(name)

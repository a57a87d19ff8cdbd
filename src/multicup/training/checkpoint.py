"""A run's output files and its checkpoint: writing, reading, and whether a resume may use it.

``OUT`` holds the best weights, ``OUT.ckpt.pt`` (stem-based) the last epoch's model, optimiser and
history, ``OUT.json`` the record. The checkpoint stores the run's settings; a resume accepts it when they
match, except the settings in :data:`~multicup.training.config.RESUME_MAY_CHANGE`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch

from multicup.affordance.network import CHECKPOINT_FORMAT
from multicup.errors import ModelError
from multicup.outputs import atomic_write_with
from multicup.training.config import RESUME_MAY_CHANGE, TrainConfig

__all__ = ["artifact_paths", "read_checkpoint", "same_settings", "write_checkpoint"]


def artifact_paths(out: str | os.PathLike) -> tuple[Path, Path, Path]:
    """``(weights, checkpoint, record)`` for an output ``OUT``: ``OUT``, ``OUT.ckpt.pt`` (stem-based), ``OUT.json``."""
    out = Path(out)
    return out, out.with_name(out.stem + ".ckpt.pt"), out.with_suffix(".json")


def _with_defaults(stored: dict[str, Any], defaults: dict[str, Any]) -> dict[str, Any]:
    """``stored`` with the keys it lacks taken from ``defaults`` (recursively): settings added after a
    checkpoint was written take their default, which is what that run used."""
    out = dict(defaults)
    for k, v in stored.items():
        out[k] = _with_defaults(v, defaults[k]) if isinstance(v, dict) and isinstance(defaults.get(k), dict) else v
    return out


def same_settings(stored_json: Any, comparable: dict[str, Any]) -> bool:
    """Whether a checkpoint's recorded settings match ``comparable`` (metric settings and the ones a
    resume may change left out; settings newer than the checkpoint count as their defaults)."""
    try:
        stored = json.loads(stored_json)
    except (TypeError, ValueError):
        return False
    if not isinstance(stored, dict):
        return False
    stored = {k: v for k, v in stored.items() if k not in RESUME_MAY_CHANGE}
    return _with_defaults(stored, TrainConfig().model_dump(exclude=RESUME_MAY_CHANGE)) == comparable


def write_checkpoint(path: Path, model, optimiser, epoch, step, history, best_loss, best_epoch, comparable) -> None:
    """Write the checkpoint of epoch ``epoch`` (0-based) atomically: the model's weights (on the CPU), the
    optimiser state, the step count, the history (JSON), the best validation loss and epoch (-1 = none)
    and ``comparable``, the settings a resume must match."""
    obj = {
        "format": CHECKPOINT_FORMAT,
        "version": 1,
        "config": model.config.model_dump(),
        "state_dict": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
        "optimizer": optimiser.state_dict(),
        "epoch": int(epoch),
        "step": int(step),
        "history": json.dumps(history),
        "best_loss": float(best_loss),
        "best_epoch": -1 if best_epoch is None else int(best_epoch),
        "train_config": json.dumps(comparable, sort_keys=True),
    }
    atomic_write_with(path, lambda f: torch.save(obj, f))


def read_checkpoint(path: Path) -> dict[str, Any]:
    """A checkpoint written by :func:`write_checkpoint`; :class:`ModelError` if unreadable or not one."""
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise ModelError(f"cannot read checkpoint {str(path)!r}: {type(exc).__name__}") from exc
    if not isinstance(obj, dict) or obj.get("format") != CHECKPOINT_FORMAT:
        raise ModelError(f"{str(path)!r} is not a multicup SG-U-Net++ training checkpoint")
    return obj

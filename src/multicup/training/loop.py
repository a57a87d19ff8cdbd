"""The training loop: :func:`train`, with its checkpoints, resume and record.

Seeded: the same seed gives the same split, initial weights, batch order, augmentation and crops.
"""

from __future__ import annotations

import json
import logging
import math
import os
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from multicup.affordance.network import load_model, save_model
from multicup.datasets.synthetic import list_scenes
from multicup.errors import ConfigError, InputError, ModelError
from multicup.outputs import atomic_write_json
from multicup.training.checkpoint import artifact_paths, read_checkpoint, same_settings, write_checkpoint
from multicup.training.config import RECORD_FORMAT, RESUME_MAY_CHANGE, TrainConfig, TrainEvent, TrainResult
from multicup.training.data import SceneDataset, collate, random_crop, random_flip, random_zoom, split_scenes
from multicup.training.labels import BOUNDARY_LABEL_VERSION, LABEL_VERSION
from multicup.training.validation import training_loss, validate
from multicup.training.warm_start import init_model, widened_state, widens

__all__ = ["train"]

log = logging.getLogger(__name__)


def _environment(device: torch.device) -> dict[str, Any]:
    return {
        "torch": torch.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "device": str(device),
        "torch_threads": torch.get_num_threads(),
    }


def train(
    data_dir: str | os.PathLike,
    out: str | os.PathLike,
    config: TrainConfig = TrainConfig(),
    *,
    resume: bool = False,
    init: str | os.PathLike | None = None,
    progress: Callable[[TrainEvent], None] | None = None,
) -> TrainResult:
    """Train SG-U-Net++ on the synthetic scenes in ``data_dir``; write weights, checkpoint and record.

    Parameters
    ----------
    data_dir : folder of ``scene_XXXXX.npz`` + ``.json`` (see :mod:`multicup.datasets.synthetic`)
    out : path of the weights file (the best epoch by validation loss, or the last without validation)
    config : TrainConfig
    resume : bool
        Continue from the checkpoint if it exists (its settings must match ``config``, except ``epochs``,
        ``max_steps``, ``device`` and the zoom augmentation).
    init : path, optional
        Fine-tune: start from these weights (a :func:`multicup.affordance.network.save_model` file of
        the same architecture, or one the run's widens: without the scale channel, the residual head
        and / or the boundary head, see :func:`~multicup.training.warm_start.widens`) instead of a
        fresh initialisation. A checkpoint found by ``resume``
        takes precedence (it already holds the fine-tuned weights).
    progress : callable(TrainEvent), optional

    Returns
    -------
    TrainResult

    Raises
    ------
    InputError
        If the folder has no scenes, or too few for the split.
    ModelError
        If ``resume`` finds a checkpoint that is unreadable or from other settings.
    ConfigError
        If ``config.train_only`` is ``"residual"`` or ``"boundary"`` with neither ``init`` nor a
        checkpoint to resume.
    """
    weights_path, ckpt_path, record_path = artifact_paths(out)
    head = config.train_only
    if head != "all" and init is None and not (resume and ckpt_path.is_file()):
        raise ConfigError(f"train_only={head!r} trains the {head} head of existing weights: give init (--init WEIGHTS)")
    device = torch.device(config.device)
    paths = list_scenes(data_dir)
    if not paths:
        raise InputError(f"no complete scenes (scene_XXXXX.npz + .json) in {str(data_dir)!r}")
    train_paths, val_paths = split_scenes(paths, config.val_fraction, config.seed)
    params = config.analytic
    sc, bd = config.model.scale_channel, config.model.boundary_head
    train_data = SceneDataset(train_paths, params, config.model.depth_scale, sc, boundary=bd and config.boundary_weight > 0)
    val_data = SceneDataset(val_paths, params, config.model.depth_scale, sc, boundary=bd)

    def label_progress(done: int, total: int) -> None:
        if progress:
            progress(TrainEvent("labels", 0, done, total))

    SceneDataset(paths, params, config.model.depth_scale, boundary=bd).prepare(label_progress)

    model, optimiser = _start_model(config, init, device)
    comparable = config.model_dump(exclude=RESUME_MAY_CHANGE)
    state = _resume(ckpt_path, model, optimiser, comparable) if resume and ckpt_path.is_file() else _RunState()
    n_batches = math.ceil(len(train_data) / config.batch_size)
    total_steps = config.epochs * n_batches if config.max_steps is None else min(config.max_steps, config.epochs * n_batches)
    record = _run_record(config, data_dir, train_paths, val_paths, device, weights_path, ckpt_path, init, state.history)
    for epoch in range(state.start_epoch, config.epochs):
        if config.max_steps is not None and state.step >= config.max_steps:
            break
        t0 = time.perf_counter()
        losses = _train_epoch(model, optimiser, train_data, config, epoch, state, n_batches, total_steps, device, progress)
        entry: dict[str, Any] = {"epoch": epoch, "steps": state.step, "train_loss": float(np.mean(losses)),
                                 "lr": optimiser.param_groups[0]["lr"]}
        if len(val_data):
            entry.update(validate(model, val_data, config, device, progress, epoch))
        entry["seconds"] = round(time.perf_counter() - t0, 3)
        state.history.append(entry)
        # the weights file holds the epoch with the lowest validation loss (the last one without validation)
        if not len(val_data) or entry["val_loss"] < state.best_loss or state.best_epoch is None:
            state.best_loss, state.best_epoch = entry.get("val_loss", math.inf), epoch
            save_model(model, weights_path, extra={"epoch": epoch, "seed": config.seed})
        write_checkpoint(ckpt_path, model, optimiser, epoch, state.step, state.history, state.best_loss, state.best_epoch,
                         comparable)
        record.update(history=state.history, best_epoch=state.best_epoch, steps=state.step)
        atomic_write_json(record_path, record)
        if progress:
            progress(TrainEvent("epoch", epoch, epoch + 1, config.epochs, entry["train_loss"], dict(entry)))
    if not record_path.is_file():  # nothing left to do after a resume
        record.update(history=state.history, best_epoch=state.best_epoch, steps=state.step)
        atomic_write_json(record_path, record)
    return TrainResult(weights_path, ckpt_path, record_path, state.history, state.best_epoch)


@dataclass
class _RunState:
    """Where a run stands: the next epoch, the optimiser steps taken, the per-epoch history, and the best
    epoch by validation loss (None: none yet)."""

    start_epoch: int = 0
    step: int = 0
    history: list[dict[str, Any]] = field(default_factory=list)
    best_loss: float = math.inf
    best_epoch: int | None = None


def _start_model(config: TrainConfig, init, device: torch.device) -> tuple[torch.nn.Module, torch.optim.Optimizer]:
    """The model (fresh, or widened from ``init``), with only ``config.train_only`` trainable, and its Adam."""
    model = init_model(config.model, config.seed).to(device)
    if init is not None:
        start = load_model(init)
        if widens(start.config, config.model):  # the same architecture included (a plain copy then)
            model.load_state_dict(widened_state(start.state_dict(), model.state_dict()))
        else:
            raise ModelError(
                f"init weights {str(init)!r} have architecture {start.config.model_dump()}, "
                f"the run asks for {config.model.model_dump()}"
            )
    head = config.train_only
    if head != "all":  # the head alone: model.residual or model.boundary
        for p in model.parameters():
            p.requires_grad_(False)
        for p in getattr(model, head).parameters():
            p.requires_grad_(True)
    trainable = [p for p in model.parameters() if p.requires_grad]
    return model, torch.optim.Adam(trainable, lr=config.learning_rate, weight_decay=config.weight_decay)


def _resume(ckpt_path: Path, model: torch.nn.Module, optimiser: torch.optim.Optimizer, comparable: dict) -> _RunState:
    """Load the checkpoint into ``model`` and ``optimiser``; the run's state after its last epoch."""
    ck = read_checkpoint(ckpt_path)
    if not same_settings(ck.get("train_config"), comparable):
        raise ModelError(f"checkpoint {str(ckpt_path)!r} was made with other settings; remove it or match them")
    try:
        model.load_state_dict(ck["state_dict"])
        optimiser.load_state_dict(ck["optimizer"])
    except (KeyError, RuntimeError, ValueError) as exc:
        raise ModelError(f"checkpoint {str(ckpt_path)!r} does not fit the model: {exc}") from exc
    state = _RunState(int(ck["epoch"]) + 1, int(ck["step"]), json.loads(ck["history"]), float(ck["best_loss"]),
                      None if ck["best_epoch"] < 0 else int(ck["best_epoch"]))
    log.info("resuming from %s after epoch %d", ckpt_path, state.start_epoch - 1)
    return state


def learning_rate_at(config: TrainConfig, at_step: int, total_steps: int) -> float:
    """The learning rate of optimiser step ``at_step`` (0-based) of ``total_steps`` under ``config.lr_schedule``
    (constant, or cosine from ``learning_rate`` down to ``lr_final_fraction`` of it)."""
    lr = config.learning_rate
    if config.lr_schedule == "cosine":
        t = min(at_step, total_steps - 1) / max(1, total_steps - 1)
        f = config.lr_final_fraction
        lr = config.learning_rate * (f + (1.0 - f) * 0.5 * (1.0 + math.cos(math.pi * t)))
    return lr


def _run_record(config: TrainConfig, data_dir, train_paths, val_paths, device: torch.device, weights_path: Path,
                ckpt_path: Path, init, history: list[dict[str, Any]]) -> dict[str, Any]:
    """The training record (``RECORD_FORMAT``) before the first epoch is added."""
    return {
        "format": RECORD_FORMAT,
        "seed": config.seed,
        "config": config.model_dump(),
        "data_dir": str(Path(data_dir).resolve()),
        "split": {"train": [p.name for p in train_paths], "val": [p.name for p in val_paths]},
        "label_version": LABEL_VERSION,
        **({"boundary_label_version": BOUNDARY_LABEL_VERSION} if config.model.boundary_head else {}),
        "environment": _environment(device),
        "weights": weights_path.name,
        "checkpoint": ckpt_path.name,
        "init_weights": None if init is None else str(Path(init).resolve()),
        "history": history,
        "note": "every number in history was measured by this run",
    }


def _train_epoch(model, optimiser, train_data: SceneDataset, config: TrainConfig, epoch: int, state: _RunState,
                 n_batches: int, total_steps: int, device: torch.device, progress) -> list[float]:
    """One epoch of optimiser steps (the scene order and the augmentations drawn from ``[seed, epoch]``);
    ``state.step`` advances. Returns the batch losses."""
    rng = np.random.default_rng([config.seed, epoch])
    order = rng.permutation(len(train_data))
    model.train()
    head = config.train_only
    if head != "all":  # the frozen part keeps its batch-norm statistics
        model.eval()
        getattr(model, head).train()
    losses: list[float] = []
    for b in range(n_batches):
        items = [
            random_crop(
                random_flip(random_zoom(train_data.item(int(i)), config.zoom_probability, config.zoom_max, rng),
                            config.flip_probability, rng),
                config.crop_size,
                rng,
            )
            for i in order[b * config.batch_size : (b + 1) * config.batch_size]
        ]
        x, y, v = collate(items, device)
        with torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=config.bf16):
            logits = model(x)
        loss = training_loss(logits, y, v, config)
        lr = learning_rate_at(config, state.step, total_steps)
        for g in optimiser.param_groups:
            g["lr"] = lr
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        state.step += 1
        losses.append(float(loss.detach()))
        if progress:
            progress(TrainEvent("train", epoch, b + 1, n_batches, losses[-1]))
        if config.max_steps is not None and state.step >= config.max_steps:
            break
    return losses

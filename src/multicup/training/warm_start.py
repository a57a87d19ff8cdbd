"""The model a run starts from: a fresh seeded one, or existing weights widened to the run's model."""

from __future__ import annotations

import torch

from multicup.affordance.network import UNetPlusPlus, UNetPPConfig
from multicup.errors import ModelError

__all__ = ["init_model", "widened_state", "widens"]


def init_model(config: UNetPPConfig, seed: int) -> UNetPlusPlus:
    """A freshly initialised model; the same seed gives the same weights (global RNG left untouched)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return UNetPlusPlus(config)


#: Heads a widened model may add: their tensors start from the new model's initialisation.
NEW_HEAD_PREFIXES = ("residual.", "boundary.")


def widened_state(old: dict[str, torch.Tensor], new: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """``old`` weights in the shapes of ``new`` where ``new`` has more input channels or a new head:
    the extra input channels of a convolution get zero weights, and the tensors of a residual head
    (``residual.*``) or a boundary head (``boundary.*``) that ``old`` lacks keep ``new``'s values (the
    residual head's last convolution is zero; the boundary head feeds nothing back), so the widened
    model computes the affordance the old one did until training moves them (used to start a
    ``scale_channel``, ``residual_width`` and / or ``boundary_head`` model from one without).

    Raises
    ------
    ModelError
        If a tensor differs other than by extra input channels (dimension 1 of a 4-D weight), or
        ``old`` lacks a tensor outside the new heads.
    """
    out = {}
    for k, w_new in new.items():
        w = old.get(k)
        if w is None and k.startswith(NEW_HEAD_PREFIXES):
            out[k] = w_new.clone()
            continue
        if w is None:
            raise ModelError(f"init weights lack {k!r}")
        if w.shape != w_new.shape:
            if w.ndim != 4 or w.shape[0] != w_new.shape[0] or w.shape[2:] != w_new.shape[2:] or w.shape[1] > w_new.shape[1]:
                raise ModelError(f"cannot widen {k!r} from {tuple(w.shape)} to {tuple(w_new.shape)}")
            z = torch.zeros_like(w_new)
            z[:, : w.shape[1]] = w
            w = z
        out[k] = w
    return out


def widens(old: UNetPPConfig, new: UNetPPConfig) -> bool:
    """Whether ``new`` is ``old`` with the scale channel, a residual head and / or the boundary head added
    (see widened_state); not the scale channel added to a model that has a head already."""
    added = {"scale_channel": new.scale_channel, "residual_width": new.residual_width, "boundary_head": new.boundary_head}
    if old.model_copy(update=added) != new:
        return False
    # the scale channel may only be added, and not under an existing head: a head reads [input,
    # features, ...], so a new input channel would land in the middle of its first convolution's
    # inputs, where widened_state (zeros appended at the end) does not put it
    has_head = bool(old.residual_width) or old.boundary_head
    scale_ok = old.scale_channel == new.scale_channel or (new.scale_channel and not has_head)
    return scale_ok and old.residual_width in (0, new.residual_width) and (new.boundary_head or not old.boundary_head)

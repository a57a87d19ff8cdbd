"""``multicup train`` (SG-U-Net++ on synthetic scenes) and ``multicup affordance`` (one depth image).

The heavy imports (torch, the affordance package) happen inside the commands, so ``multicup --help``
stays fast.
"""

from __future__ import annotations

import argparse
import contextlib
import time

import numpy as np

from multicup.errors import ConfigError, InputError, settings_error


def register(sub) -> None:
    """Add the ``train`` and ``affordance`` sub-commands to ``sub`` (an argparse subparsers action)."""
    _register_train(sub)
    _register_affordance(sub)


# --- multicup train -------------------------------------------------------------------------------


def _register_train(sub) -> None:
    p = sub.add_parser(
        "train",
        help="train SG-U-Net++ on synthetic scenes (labels from the analytic method)",
        description=(
            "Train the single-cup affordance network on a folder of synthetic scenes. Writes FILE (best weights), "
            "FILE's stem + .ckpt.pt (checkpoint of the last epoch) and FILE with suffix .json (config, seed, split, "
            "measured history). Analytic labels are cached beside each scene as scene_XXXXX.labels.npz."
        ),
    )
    p.add_argument("--data", required=True, metavar="DIR", help="folder of scene_XXXXX.npz + .json")
    p.add_argument("--out", required=True, metavar="FILE", help="weights file to write, e.g. sgunetpp.pt")
    p.add_argument("--epochs", type=int, default=30, help="epochs (default: 30)")
    p.add_argument("--batch-size", type=int, default=4, help="scenes per step (default: 4)")
    p.add_argument("--seed", type=int, default=0, help="seed of the split, the initial weights and the batch order (default: 0)")
    p.add_argument("--val-fraction", type=float, default=0.2, help="share of scenes held out for validation (default: 0.2)")
    p.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate (default: 0.001)")
    p.add_argument("--weight-decay", type=float, default=0.0, help="Adam weight decay (default: 0)")
    p.add_argument("--crop", type=int, default=None, metavar="PX", help="train on random PX x PX crops (default: whole images)")
    p.add_argument("--max-steps", type=int, default=None, help="stop after this many optimiser steps in all")
    p.add_argument("--levels", type=int, default=4, help="resolution levels of the nested U-Net (default: 4)")
    p.add_argument("--base-width", type=int, default=16, help="channels of the top level (default: 16)")
    p.add_argument("--scale-channel", action="store_true",
                   help="give the network the pixel scale (fx / depth) as a third input; --init may then be a model without it")
    p.add_argument("--residual-width", type=int, default=0, metavar="C",
                   help="add a full-resolution residual head of C channels that sharpens the mask borders (default: 0 = none); --init may then be a model without it")
    p.add_argument("--boundary-head", action="store_true",
                   help="add the object-boundary head (a third output: within 2 px of an object's edge); --init may then be a model without it")
    p.add_argument("--boundary-weight", type=float, default=0.0, metavar="W",
                   help="weight of the boundary head's BCE in the loss (default: 0 = not trained; needs --boundary-head)")
    p.add_argument("--boundary-dice-weight", type=float, default=0.0, metavar="W",
                   help="add W x a soft Dice loss on the boundary map to its BCE (default: 0)")
    p.add_argument("--train-only", choices=("all", "residual", "boundary"), default="all",
                   help="all: train every weight (default); residual / boundary: only that head, the rest frozen (needs --init or a checkpoint to --resume)")
    p.add_argument("--bf16", action="store_true", help="bfloat16 autocast in the forward pass")
    p.add_argument("--device", default="cpu", help="torch device (default: cpu)")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--resume", action="store_true", help="continue from the checkpoint beside FILE if there is one")
    p.add_argument("--init", default=None, metavar="WEIGHTS", help="fine-tune: start from these weights (same architecture, or the same without --scale-channel, --residual-width and / or --boundary-head; not a model with a residual head but without the scale channel this run adds) instead of a fresh model")
    p.add_argument("--lr-schedule", choices=("constant", "cosine"), default="constant", help="learning-rate schedule (default: constant)")
    p.add_argument("--zoom", type=float, default=0.0, metavar="P", help="zoom augmentation: share of images replaced by a random zoom (default: 0)")
    p.add_argument("--zoom-max", type=float, default=2.0, metavar="S", help="largest zoom factor of the augmentation (default: 2)")
    p.add_argument("--flip", type=float, default=0.0, metavar="P", help="mirror augmentation: share of images mirrored left-right (default: 0)")
    p.add_argument("--dice-weight", type=float, default=0.0, metavar="W", help="add W x a soft Dice loss on the affordance mask to the BCE (default: 0)")
    p.set_defaults(func=run_train)


def _train_config(args: argparse.Namespace):
    from pydantic import ValidationError

    from multicup.affordance.network import UNetPPConfig
    from multicup.training import TrainConfig

    try:
        return TrainConfig(
            epochs=args.epochs,
            batch_size=args.batch_size,
            seed=args.seed,
            val_fraction=args.val_fraction,
            learning_rate=args.lr,
            weight_decay=args.weight_decay,
            lr_schedule=args.lr_schedule,
            zoom_probability=args.zoom,
            zoom_max=args.zoom_max,
            flip_probability=args.flip,
            dice_weight=args.dice_weight,
            boundary_weight=args.boundary_weight,
            boundary_dice_weight=args.boundary_dice_weight,
            train_only=args.train_only,
            crop_size=args.crop,
            max_steps=args.max_steps,
            bf16=args.bf16,
            device=args.device,
            model=UNetPPConfig(levels=args.levels, base_width=args.base_width, scale_channel=args.scale_channel,
                               residual_width=args.residual_width, boundary_head=args.boundary_head),
        )
    except ValidationError as exc:
        raise settings_error(exc, "invalid training setting") from None


def run_train(args: argparse.Namespace) -> int:
    import torch
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )
    from rich.table import Table

    from multicup.outputs import check_output_file
    from multicup.training import TrainEvent, train

    config = _train_config(args)
    check_output_file(args.out, None)
    if args.threads is not None:
        if args.threads < 1:
            raise ConfigError(f"--threads must be >= 1, got {args.threads}")
        torch.set_num_threads(args.threads)
    console = Console(stderr=True)
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
    )
    # Not a terminal (a log file, a pipe): rich shows a live bar only at its end, and holds back what is
    # printed under it, so the log would stay empty for the whole run; print plain lines instead.
    live = console.is_terminal
    with Progress(*columns, console=console, transient=False) if live else contextlib.nullcontext() as bar:
        tasks: dict[str, int] = {}

        def on_event(ev: TrainEvent) -> None:
            if not live:
                if ev.stage == "labels" and ev.done == ev.total:
                    console.print(f"analytic labels: {ev.total} scenes ready")
                elif ev.stage == "train" and (ev.done == 1 or ev.done % 100 == 0 or ev.done == ev.total):
                    console.print(f"epoch {ev.epoch + 1}/{config.epochs} train {ev.done}/{ev.total} loss {ev.loss:.4f}")
                if ev.stage != "epoch":
                    return
            if ev.stage == "labels":
                if "labels" not in tasks:
                    tasks["labels"] = bar.add_task("analytic labels", total=ev.total)
                bar.update(tasks["labels"], completed=ev.done)
            elif ev.stage in ("train", "val"):
                key = f"{ev.stage}{ev.epoch}"
                if key not in tasks:
                    name = "train" if ev.stage == "train" else "  val"
                    tasks[key] = bar.add_task(f"epoch {ev.epoch + 1}/{config.epochs} {name}", total=ev.total)
                loss = "" if ev.loss is None else f" loss {ev.loss:.4f}"
                bar.update(tasks[key], completed=ev.done, description=f"epoch {ev.epoch + 1}/{config.epochs} {ev.stage:>5}{loss}")
            elif ev.stage == "epoch":
                m = ev.metrics
                parts = [f"train {m['train_loss']:.4f}"]
                if "val_loss" in m:
                    parts.append(f"val {m['val_loss']:.4f}")
                    parts += [f"{k[4:]} {_fmt(v)}" for k, v in m.items() if k.startswith("val_") and k != "val_loss"]
                console.print(f"epoch {ev.epoch + 1}: " + ", ".join(parts) + f" ({m['seconds']:.1f} s)")

        result = train(args.data, args.out, config, resume=args.resume, init=args.init, progress=on_event)

    table = Table(title="training history (measured)")
    keys = sorted({k for h in result.history for k in h if k not in ("epoch",)}, key=lambda k: (k != "steps", k != "train_loss", k))
    table.add_column("epoch", justify="right")
    for k in keys:
        table.add_column(k, justify="right")
    for h in result.history:
        table.add_row(str(h["epoch"] + 1), *[_fmt(h.get(k)) for k in keys])
    console.print(table)
    best = "-" if result.best_epoch is None else str(result.best_epoch + 1)
    print(f"weights {result.weights} (epoch {best}), checkpoint {result.checkpoint}, record {result.record}")
    return 0


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


# --- multicup affordance --------------------------------------------------------------------------


def _register_affordance(sub) -> None:
    p = sub.add_parser(
        "affordance",
        help="single-cup suction affordance of a depth image (SG-U-Net++ or the analytic method)",
        description=(
            "Compute the single-cup affordance (grasp quality x approachability) of one depth image and write it as "
            "an 8-bit greyscale PNG (0..255 = 0..1)."
        ),
    )
    p.add_argument("--depth", required=True, metavar="FILE", help="depth image: 16-bit PNG (with --depth-scale) or .npy in metres")
    p.add_argument("--depth-scale", type=float, default=None, metavar="S", help="metres per stored depth unit (e.g. 0.0001 Suction FCN, 0.001 RealSense; with a GraspNet "
                        "meta.mat as --intrinsics: 1 / its factor_depth)")
    p.add_argument("--intrinsics", required=True, metavar="FILE", help="3x3 camera matrix: .txt, .npy or .json")
    p.add_argument("--mask", default=None, metavar="FILE", help="workspace mask (.png or .npy, non-zero = inside)")
    p.add_argument("--background", default=None, metavar="FILE", help="depth of the empty bin (same format and scale as --depth)")
    p.add_argument("--camera-pose", default=None, metavar="FILE", help="T_world_camera 4x4 (.txt, .npy, .json); default: camera looking down")
    p.add_argument("--backend", choices=("model", "analytic"), default="model", help="model (SG-U-Net++, default) or analytic")
    p.add_argument("--weights", default=None, metavar="FILE", help="SG-U-Net++ weights (default: the bundled model)")
    p.add_argument("--cup-radius", type=float, default=0.010, help="analytic: cup radius in metres (default: 0.010)")
    p.add_argument("--cone-deg", type=float, default=60.0, help="analytic: reachable cone half-angle around world +z (default: 60)")
    p.add_argument("--stride", type=int, default=1, help="analytic: evaluate every STRIDE-th pixel and interpolate (default: 1)")
    p.add_argument("--save-maps", default=None, metavar="FILE.npz",
                   help="also write quality, approachability and affordance (and boundary, from a model with the boundary head) as float32 .npz")
    p.add_argument("--out", required=True, metavar="FILE", help="output PNG, e.g. aff.png")
    p.set_defaults(func=run_affordance)


def run_affordance(args: argparse.Namespace) -> int:
    from PIL import Image
    from pydantic import ValidationError

    from multicup.affordance.analytic import AffordanceMaps, AnalyticParams, analytic_affordance, workspace_keep
    from multicup.datasets.files import read_workspace
    from multicup.io.frame_source import FrameSource, read_observation
    from multicup.outputs import check_output_file, write_output_set

    if args.backend == "analytic" and args.weights:
        raise InputError("--weights applies to --backend model only")
    out = check_output_file(args.out, (".png",))
    save_maps = check_output_file(args.save_maps, (".npz",), what="--save-maps") if args.save_maps is not None else None
    obs, record = read_observation(FrameSource(depth=args.depth, intrinsics=args.intrinsics, depth_scale=args.depth_scale,
                                               camera_pose=args.camera_pose))
    depth, intrinsics = obs.depth, obs.intrinsics
    H, W = depth.shape
    mask, background = read_workspace(args.mask, args.background, depth.shape, record.depth_scale)
    T = obs.T_world_camera if args.camera_pose else None  # (the analytic method's default: the camera's frame)

    t0 = time.perf_counter()
    if args.backend == "analytic":
        try:
            params = AnalyticParams(cup_radius=args.cup_radius, cone_half_angle_deg=args.cone_deg, stride=args.stride)
        except ValidationError as exc:
            raise settings_error(exc, "invalid analytic setting") from None
        maps = analytic_affordance(depth, intrinsics, T_world_camera=T, mask=mask, background=background, params=params)
    else:
        from multicup.affordance.network import NETWORK_PIXEL_M, load_default_model, load_model, predict

        model = load_model(args.weights) if args.weights else load_default_model()
        maps = predict(model, depth, intrinsics, working_pixel_m=NETWORK_PIXEL_M)  # as multicup plan runs it
        if mask is not None or background is not None:
            keep = workspace_keep(depth, mask=mask, background=background)
            maps = AffordanceMaps(quality=maps.quality * keep, approachability=maps.approachability, boundary=maps.boundary)
    seconds = time.perf_counter() - t0

    aff = maps.affordance
    png = np.round(np.clip(aff, 0.0, 1.0) * 255.0).astype(np.uint8)
    files = {out: lambda f: Image.fromarray(png).save(f, format="PNG")}
    if save_maps is not None:
        arrays = {"quality": maps.quality, "approachability": maps.approachability, "affordance": aff}
        if maps.boundary is not None:
            arrays["boundary"] = maps.boundary
        files[save_maps] = lambda f: np.savez_compressed(f, **arrays)
    write_output_set(files)  # the PNG and the maps as one set: a failure leaves the earlier pair intact
    share = float(np.mean(aff > 0)) * 100.0
    print(f"wrote {out} ({W}x{H}, backend {args.backend}, {share:.1f}% of pixels affordable, max {float(aff.max()):.3f}, {seconds * 1000:.0f} ms)")
    return 0

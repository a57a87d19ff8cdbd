"""The frames benchmark's report: totals, ``report.md``, ``results.json`` and one overlay per frame and
gripper (:mod:`multicup.evaluation.frames`)."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Mapping

import numpy as np

from multicup.datasets.frames import SUPPORT_CONTAINER, SUPPORT_SURFACE, RealFrame
from multicup.evaluation.frames import CATEGORIES, FramesResult, PlanRow, categorise_cups
from multicup.outputs import bytes_writer, json_writer, markdown_table, write_output_set
from multicup.planner.limits import cup_pixels
from multicup.types import Plan

#: Widest overlay (pixels); larger frames are scaled down.
OVERLAY_MAX_WIDTH = 960
#: Overlay colours (RGB): best cups by landing category, tints of the support labels.
CUP_COLOURS = {"object": (0, 200, 0), "support": (230, 0, 0), "container": (230, 0, 0), "elsewhere": (230, 0, 230),
               "unlabelled": (255, 220, 0)}
SUPPORT_TINT, CONTAINER_TINT = (40, 110, 255), (255, 150, 0)


def _frac(n: int, d: int) -> float | None:
    return n / d if d else None


def _median(x: list[float]) -> float | None:
    return float(np.median(x)) if x else None


def _counts(cups: list[str]) -> dict:
    c = {k: cups.count(k) for k in CATEGORIES}
    return {"cups": len(cups), "counts": c, "fractions": {k: _frac(v, len(cups)) for k, v in c.items()}}


def totals(result: FramesResult) -> dict:
    """Pooled figures over the frames (counts summed, not fractions averaged).

    Returns
    -------
    dict with, per ``"<gripper> / <backend>"``: ``landing_best``, ``landing_all`` (cups, counts and
    fractions per category over the labelled frames), ``claimed_vs_true`` (grasps, agree, rate) and
    ``times`` (medians in ms); per gripper: ``coverage`` (objects, covered per backend, fractions, the
    ratio model / analytic); per backend: ``unlabelled`` (affordable pixels, on no object, fraction, in the
    planned affordance and under ``raw`` in the backend's maps).
    """
    out: dict = {"per_plan": {}, "coverage": {}, "unlabelled": {}}
    for g in result.grippers:
        for b in result.backends:
            rows = [r for r in result.plans if r.gripper == g and r.backend == b]
            lab = [r for r in rows if r.best_cups is not None]
            known = [r for r in rows if r.agree is not None]
            maps_ms = [m.maps_ms for m in result.maps if m.backend == b]
            out["per_plan"][f"{g} / {b}"] = {
                "labelled_frames": len(lab),
                "landing_best": _counts([c for r in lab for c in r.best_cups]),
                "landing_all": _counts([c for r in lab for c in r.all_cups]),
                "claimed_vs_true": {"grasps": len(known), "agree": sum(r.agree for r in known),
                                    "rate": _frac(sum(r.agree for r in known), len(known))},
                "times": {"maps_ms_median": _median(maps_ms), "plan_ms_median": _median([r.plan_ms for r in rows]),
                          "plan_total_ms_median": _median([r.plan_total_ms for r in rows])}}
        cov = {}
        n_obj = sum(c.n_objects for c in result.coverage if c.gripper == g and c.backend == result.backends[0])
        for b in result.backends:
            n = sum(c.n_covered for c in result.coverage if c.gripper == g and c.backend == b)
            cov[b] = {"covered": n, "fraction": _frac(n, n_obj)}
        ratio = (_frac(cov["model"]["covered"], cov["analytic"]["covered"]) if {"model", "analytic"} <= set(cov) else None)
        out["coverage"][g] = {"objects": n_obj, "backends": cov, "ratio_model_analytic": ratio}
    for b in result.backends:
        rows = [m for m in result.maps if m.backend == b and m.n_unlabelled is not None]
        a, u = sum(m.n_affordable for m in rows), sum(m.n_unlabelled for m in rows)
        ar, ur = sum(m.n_affordable_raw for m in rows), sum(m.n_unlabelled_raw for m in rows)
        out["unlabelled"][b] = {"affordable_px": a, "unlabelled_px": u, "fraction": _frac(u, a),
                                "raw": {"affordable_px": ar, "unlabelled_px": ur, "fraction": _frac(ur, ar)}}
    return out


def results_dict(result: FramesResult, command: str, overlays: Mapping[str, str]) -> dict:
    """``results.json``: the command, the settings, every row, the totals and the overlays' paths."""
    return {"command": command, "benchmark": "frames", "grippers": list(result.grippers),
            "backends": list(result.backends), "affordance_threshold": result.threshold,
            "planner_config": "PlannerConfig() defaults", **result.rows_dict(), "totals": totals(result),
            "overlays": dict(overlays)}


def _f(x: float | None, digits: int = 2) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def _cups_cell(cups: tuple[str, ...] | list[str] | None) -> list[str]:
    if cups is None:
        return ["n/a"] * len(CATEGORIES)
    return [f"{list(cups).count(k)} ({_f(_frac(list(cups).count(k), len(cups)))})" for k in CATEGORIES]


def _landing_table(result: FramesResult, tot: dict, which: str) -> list[str]:
    head = " | ".join(CATEGORIES)
    lines = markdown_table(["frame", "gripper", "backend", "mode", "cups", head], [])
    for r in result.plans:
        cups = r.best_cups if which == "best" else r.all_cups
        lines.append(f"| {r.frame} | {r.gripper} | {r.backend} | {r.mode} | {'n/a' if cups is None else len(cups)} | "
                     + " | ".join(_cups_cell(cups)) + " |")
    if not any(f.labelled for f in result.frames):
        return lines + ["", _NO_LABELS]
    for key, t in tot["per_plan"].items():
        land = t[f"landing_{which}"]
        cells = [f"{land['counts'][k]} ({_f(land['fractions'][k])})" for k in CATEGORIES]
        lines.append(f"| **total** ({t['labelled_frames']} labelled) | {key.split(' / ')[0]} | {key.split(' / ')[1]} | | "
                     f"{land['cups']} | " + " | ".join(cells) + " |")
    return lines


_NO_LABELS = "Totals: n/a (no frame has instance labels)."


def _yes_no(r: PlanRow) -> str:
    return "n/a" if r.agree is None else ("yes" if r.agree else "no")


def report_markdown(result: FramesResult, command: str, overlays: Mapping[str, str]) -> str:
    """``report.md``: one table per figure, each with its totals rows."""
    tot = totals(result)
    labelled = [f for f in result.frames if f.labelled]
    lines = ["# Frames benchmark: the planner on real, labelled frames", "", f"Command: `{command}`", "",
             f"{len(result.frames)} frames ({len(labelled)} with instance labels), grippers "
             f"{', '.join(result.grippers)}, affordance backends {', '.join(result.backends)}; the planner's default "
             f"PlannerConfig (affordance threshold {result.threshold:g}). Figures that need labels are n/a on "
             "unlabelled frames; totals pool the counts of the labelled frames. See docs/evaluation/frames.md.", "",
             *markdown_table(["frame", "size", "instance labels", "support labels", "objects"], [])]
    lines += [f"| {f.name} | {f.shape[1]}x{f.shape[0]} | {'yes' if f.labelled else 'no'} | "
              f"{'yes' if f.support_labelled else 'no'} | {'n/a' if f.n_objects is None else f.n_objects} |"
              for f in result.frames]
    lines += ["", "## Where the best grasp's active cups land", "",
              "Cup centre projected into the image, rounded to a pixel: count (fraction).", ""]
    lines += _landing_table(result, tot, "best")
    lines += ["", "## Where the active cups of all returned grasps land (best + alternatives)", ""]
    lines += _landing_table(result, tot, "all")
    lines += ["", "## Claimed vs true object count (best grasp)", "",
              "Claimed: the grasp's `n_objects`; true: distinct instance labels > 0 under its active cups.", "",
              *markdown_table(["frame", "gripper", "backend", "mode", "claimed", "true", "agree"], [])]
    lines += [f"| {r.frame} | {r.gripper} | {r.backend} | {r.mode} | {'n/a' if r.claimed is None else r.claimed} | "
              f"{'n/a' if r.true is None else r.true} | {_yes_no(r)} |" for r in result.plans]
    for key, t in tot["per_plan"].items() if labelled else ():
        c = t["claimed_vs_true"]
        g, b = key.split(" / ")
        lines.append(f"| **total** | {g} | {b} | | | | {c['agree']} / {c['grasps']} ({_f(c['rate'])}) |")
    lines += [] if labelled else ["", _NO_LABELS]
    lines += ["", "## Coverage: labelled objects with one affordable cup footprint", "",
              "An object is covered when the erosion of its affordable pixels (in the planned affordance: inside "
              "the detected workspace) by the cup's disk (radius in pixels at the object's median depth) is not "
              "empty.", ""]
    bs = list(result.backends)
    lines += markdown_table(["frame", "gripper", "objects", *(f"{b} covered" for b in bs), "ratio model / analytic"], [])
    for f in labelled:
        for g in result.grippers:
            rows = {c.backend: c for c in result.coverage if c.frame == f.name and c.gripper == g}
            n = next(iter(rows.values())).n_objects if rows else 0
            cells = [f"{rows[b].n_covered} ({_f(_frac(rows[b].n_covered, n))})" if b in rows else "n/a" for b in bs]
            ratio = (_frac(rows["model"].n_covered, rows["analytic"].n_covered) if {"model", "analytic"} <= set(rows)
                     else None)
            lines.append(f"| {f.name} | {g} | {n} | " + " | ".join(cells) + f" | {_f(ratio)} |")
    for g, c in tot["coverage"].items() if labelled else ():
        cells = [f"{c['backends'][b]['covered']} ({_f(c['backends'][b]['fraction'])})" for b in bs]
        lines.append(f"| **total** | {g} | {c['objects']} | " + " | ".join(cells) + f" | {_f(c['ratio_model_analytic'])} |")
    lines += [] if labelled else ["", _NO_LABELS]
    lines += ["", "## Affordance on unlabelled pixels", "",
              f"Among the affordable pixels (affordance > {result.threshold:g}, valid depth): those with no instance "
              "label; planned: inside the workspace the planner detected (what it plans on), raw: the backend's "
              "maps as they come.", "",
              *markdown_table(["frame", "backend", "planned affordable px", "planned unlabelled px", "fraction",
                               "raw affordable px", "raw unlabelled px", "raw fraction"], [])]

    def _u(a: int, u: int | None) -> str:
        return f"{a} | {'n/a' if u is None else u} | {_f(None if u is None else _frac(u, a), 3)}"

    lines += [f"| {m.frame} | {m.backend} | {_u(m.n_affordable, m.n_unlabelled)} | "
              f"{_u(m.n_affordable_raw, m.n_unlabelled_raw)} |" for m in result.maps]
    for b, u in tot["unlabelled"].items() if labelled else ():
        lines.append(f"| **total** | {b} | {_u(u['affordable_px'], u['unlabelled_px'])} | "
                     f"{_u(u['raw']['affordable_px'], u['raw']['unlabelled_px'])} |")
    lines += [] if labelled else ["", _NO_LABELS]
    lines += ["", "## Times", "", "Maps: the backend's affordance (and boundary) maps, network loaded beforehand; plan: the "
              "`multicup.plan` call (wall) and its own `timing_ms['total']`. Milliseconds on this machine.", "",
              *markdown_table(["frame", "gripper", "backend", "maps [ms]", "plan [ms]", "plan total [ms]"], [])]
    maps_ms = {(m.frame, m.backend): m.maps_ms for m in result.maps}
    lines += [f"| {r.frame} | {r.gripper} | {r.backend} | {maps_ms[(r.frame, r.backend)]:.0f} | {r.plan_ms:.0f} | "
              f"{r.plan_total_ms:.0f} |" for r in result.plans]
    for key, t in tot["per_plan"].items():
        g, b = key.split(" / ")
        tm = t["times"]
        lines.append(f"| **median** | {g} | {b} | {_f(tm['maps_ms_median'], 0)} | {_f(tm['plan_ms_median'], 0)} | "
                     f"{_f(tm['plan_total_ms_median'], 0)} |")
    if overlays:
        lines += ["", "## Overlays", "", "Best grasp's active cups large (green: object, red: support or container, "
                  "magenta: elsewhere, yellow: unlabelled frame), alternatives' active cups small; support tinted blue, "
                  "container orange, objects tinted and outlined.", ""]
        lines += [f"- {k}: [{v}]({v})" for k, v in overlays.items()]
    return "\n".join(lines) + "\n"


def _resize(arr: np.ndarray, size: tuple[int, int], nearest: bool) -> np.ndarray:
    from PIL import Image

    if arr.shape[1] == size[0] and arr.shape[0] == size[1]:
        return arr
    if nearest:
        vv = np.minimum((np.arange(size[1]) * arr.shape[0] / size[1]).astype(int), arr.shape[0] - 1)
        uu = np.minimum((np.arange(size[0]) * arr.shape[1] / size[0]).astype(int), arr.shape[1] - 1)
        return arr[vv[:, None], uu[None, :]]
    return np.asarray(Image.fromarray(arr).resize(size, Image.BILINEAR))


def frame_picture(frame: RealFrame) -> np.ndarray:
    """The frame's colour image, (H, W, 3) uint8, or its depth in grey (near = bright) when it has none."""
    if frame.color is not None:
        return np.asarray(frame.color, np.uint8)
    d = frame.depth
    valid = d > 0
    lo, hi = np.percentile(d[valid], [2, 98]) if valid.any() else (0.0, 1.0)
    g = np.where(valid, 1 - np.clip((d - lo) / max(hi - lo, 1e-6), 0, 1), 0) * 255
    return np.repeat(g.astype(np.uint8)[..., None], 3, axis=2)


def overlay_png(frame: RealFrame, plan: Plan, cup_radius_m: float, title: str = "", n_alternatives: int = 20) -> bytes:
    """The frame with its labels and the plan: PNG bytes, at most :data:`OVERLAY_MAX_WIDTH` pixels wide.

    The colour image (or the depth in grey) with objects tinted and outlined, support tinted blue and
    container orange; the best grasp's active cups as filled circles of the cup's size coloured by their
    landing category (:data:`CUP_COLOURS`), the alternatives' active cups as small circles.
    """
    from PIL import Image, ImageDraw

    H, W = frame.intrinsics.shape
    s = min(1.0, OVERLAY_MAX_WIDTH / W)
    size = (max(1, round(W * s)), max(1, round(H * s)))
    img = _resize(frame_picture(frame), size, nearest=False).astype(np.float32)
    if frame.support is not None:
        sup = _resize(frame.support, size, nearest=True)
        for value, tint in ((SUPPORT_SURFACE, SUPPORT_TINT), (SUPPORT_CONTAINER, CONTAINER_TINT)):
            img[sup == value] = 0.6 * img[sup == value] + 0.4 * np.array(tint, np.float32)
    if frame.instances is not None:
        lab = _resize(frame.instances, size, nearest=True)
        on = lab > 0
        palette = np.random.default_rng(0).integers(60, 256, (int(lab.max()) + 1, 3)).astype(np.float32)
        img[on] = 0.7 * img[on] + 0.3 * palette[lab[on]]
        edge = np.zeros(lab.shape, bool)
        edge[:, 1:] |= lab[:, 1:] != lab[:, :-1]
        edge[1:] |= lab[1:] != lab[:-1]
        img[edge & on] = (255, 255, 255)
    # an adaptive palette for the image (a third of the RGB file's bytes) with the marks' colours reserved,
    # so that the cups keep their exact colours
    marks = [*dict.fromkeys(CUP_COLOURS.values()), (255, 255, 255), (0, 0, 0)]
    n_img = 256 - len(marks)
    im = Image.fromarray(np.clip(img, 0, 255).astype(np.uint8)).quantize(
        colors=n_img, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    pal = (im.getpalette() + [0] * 3 * n_img)[: 3 * n_img]
    im.putpalette(pal + [c for m in marks for c in m])
    idx = {m: n_img + i for i, m in enumerate(marks)}
    white, black = idx[(255, 255, 255)], idx[(0, 0, 0)]
    draw = ImageDraw.Draw(im)
    T, K = plan.T_world_camera, frame.intrinsics
    T_camera_world = np.linalg.inv(T)
    for g in plan.alternatives[:n_alternatives][::-1]:
        vu = K.project(np.asarray(g.cup_centers)[g.active_cups] @ T_camera_world[:3, :3].T + T_camera_world[:3, 3]) * s
        for v, u in vu[np.isfinite(vu).all(axis=1)]:
            draw.ellipse([u - 3, v - 3, u + 3, v + 3], fill=white, outline=black)
    if plan.best is not None:
        act = np.asarray(plan.best.active_cups, bool)
        centres = np.asarray(plan.best.cup_centers)[act]
        cats = (categorise_cups(centres, K, T, frame.instances, frame.support) if frame.instances is not None
                else ("unlabelled",) * len(centres))
        cam = centres @ T_camera_world[:3, :3].T + T_camera_world[:3, 3]
        vu = K.project(cam) * s
        inside = cup_pixels(centres, K, T)[:, 0] >= 0
        for (v, u), z, cat, ok in zip(vu, cam[:, 2], cats, inside, strict=True):
            if ok:
                r = max(6.0, cup_radius_m * K.fx / z * s)
                draw.ellipse([u - r, v - r, u + r, v + r], fill=idx[CUP_COLOURS[cat]], outline=black, width=2)
    if title:
        draw.rectangle([0, 0, 8 + 6 * len(title), 14], fill=black)
        draw.text((4, 2), title, fill=white)
    buf = io.BytesIO()
    im.save(buf, format="PNG", optimize=True)
    return buf.getvalue()


def write_frames_report(out: str | Path, result: FramesResult, overlays: Mapping[str, bytes], command: str) -> list[Path]:
    """Write ``results.json``, the overlays (``overlays[name]`` = PNG bytes, ``name`` relative to ``out``) and
    ``report.md`` into ``out`` as one set (:func:`multicup.outputs.write_output_set`, ``report.md`` last)."""
    out = Path(out)
    names = {Path(n).stem: n for n in overlays}
    files = {out / "results.json": json_writer(results_dict(result, command, names))}
    files |= {out / n: bytes_writer(b) for n, b in overlays.items()}
    files[out / "report.md"] = bytes_writer(report_markdown(result, command, names).encode("utf-8"))
    return write_output_set(files)

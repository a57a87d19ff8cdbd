"""The report's object sections: object-count accuracy per layout, the boundary head, the paper's noise-free
condition. Pure functions of :class:`~multicup.evaluation.table1.EvalResult` records;
every section is empty when its records are absent, so older records give the report they gave before.
"""

from __future__ import annotations

import numpy as np

from multicup.affordance.metrics import boundary_prf
from multicup.evaluation.object_counts import RULES
from multicup.evaluation.table1 import NOISE_FREE, EvalResult, summarise_table1
from multicup.outputs import markdown_table

#: Layouts in report order; others follow alphabetically, then "all" when a dataset has several.
LAYOUT_ORDER = ("drop", "packed", "mixed")
ALL = "all"


def _layouts(res: EvalResult) -> list[str]:
    have = set(res.layouts.values())
    out = [lay for lay in LAYOUT_ORDER if lay in have] + sorted(have - set(LAYOUT_ORDER))
    return out + [ALL] if len(out) > 1 else out


def _in_layout(res: EvalResult, frame: str, layout: str) -> bool:
    return layout == ALL or res.layouts.get(frame) == layout


def _mean(x: list) -> float:
    return float(np.mean(x)) if x else float("nan")


def object_summary(res: EvalResult, layout: str, gripper: str, mode: str) -> dict:
    """Object-count figures of one dataset, layout (or ``"all"``), gripper and mode.

    Returns
    -------
    dict: ``scenes`` (frames with a best grasp), ``grasps`` (top 20, all frames) and per rule ``r``:
    ``agree_best_r`` / ``agree_top_r`` (fraction of grasps with claimed = true), ``on2_best_r`` /
    ``on3_best_r`` (fraction of best grasps on >= 2 / >= 3 true objects), ``nothing_best_r`` /
    ``nothing_top_r`` (fraction of active cups on no object), ``true_best_r`` (mean true objects of the
    best grasp); ``multi_best`` (fraction of scenes whose plan is multi-cup: a single-cup best grasp
    agrees by construction), ``claimed_best`` (mean claimed objects of the best grasp) and ``max_active`` (most
    active cups of any grasp). NaN where there is no grasp.
    """
    rows = [g for g in res.grasps if g["gripper"] == gripper and g["mode"] == mode and g["rank"] >= 0
            and "objects" in g and _in_layout(res, g["frame"], layout)]
    best = [g for g in rows if g["rank"] == 0]
    out = {"dataset": res.dataset, "layout": layout, "gripper": gripper, "mode": mode, "scenes": len(best),
           "grasps": len(rows), "multi_best": _mean([g["plan_mode"] == "multi" for g in best]),
           "claimed_best": _mean([g["objects"]["claimed"] for g in best]),
           "max_active": max((g["n_active"] for g in rows), default=0)}
    for r in RULES:
        def frac(gs, r=r):
            n_cups = sum(len(g["objects"][f"labels_{r}"]) for g in gs)
            return sum(g["objects"][f"cups_on_nothing_{r}"] for g in gs) / n_cups if n_cups else float("nan")

        out |= {f"agree_best_{r}": _mean([g["objects"][f"agree_{r}"] for g in best]),
                f"agree_top_{r}": _mean([g["objects"][f"agree_{r}"] for g in rows]),
                f"on2_best_{r}": _mean([g["objects"][f"true_objects_{r}"] >= 2 for g in best]),
                f"on3_best_{r}": _mean([g["objects"][f"true_objects_{r}"] >= 3 for g in best]),
                f"nothing_best_{r}": frac(best), f"nothing_top_{r}": frac(rows),
                f"true_best_{r}": _mean([g["objects"][f"true_objects_{r}"] for g in best])}
    return out


def boundary_summary(res: EvalResult, layout: str) -> dict:
    """Pooled boundary-head figures of one dataset and layout (NaN when no frame has a boundary map):
    counts, ``precision``, ``recall``, ``f1`` over all pixels and the same under ``"valid"`` over the
    valid-depth pixels (when the records have them)."""
    rows = [b for b in res.boundary if _in_layout(res, b["frame"], layout)]
    keys = ("pred", "pred_matched", "true", "true_matched")

    def pooled(recs: list[dict]) -> dict:
        counts = {k: int(sum(b[k] for b in recs)) for k in keys}
        p, r, f1 = boundary_prf(counts) if recs else (float("nan"),) * 3
        return counts | {"precision": p, "recall": r, "f1": f1}

    out = {"dataset": res.dataset, "layout": layout, "scenes": len(rows), **pooled(rows)}
    if rows and all("valid" in b for b in rows):
        out["valid"] = pooled([b["valid"] for b in rows])
    return out


def object_rows(results: list[EvalResult], grippers: list[str], modes: list[str]) -> list[dict]:
    """Every :func:`object_summary` that has grasps (the ``object_counts`` of ``results.json``)."""
    return [s for res in results for lay in _layouts(res) for g in grippers for m in modes
            if (s := object_summary(res, lay, g, m))["grasps"]]


def boundary_rows(results: list[EvalResult]) -> list[dict]:
    """Every :func:`boundary_summary` with scenes (the ``boundary_head`` of ``results.json``)."""
    return [s for res in results if res.boundary for lay in _layouts(res) if (s := boundary_summary(res, lay))["scenes"]]


def _pair(a: float, b: float) -> str:
    return " / ".join("n/a" if not np.isfinite(x) else f"{x:.2f}" for x in (a, b))


def object_sections(results: list[EvalResult], grippers: list[str], modes: list[str]) -> list[str]:
    """The markdown of the object-count and boundary sections (no lines when there are no records)."""
    lines: list[str] = []
    rows = object_rows(results, grippers, modes)
    if rows:
        lines += ["## Object counts (scenes with a true segmentation)", "",
                  "Per grasp, the planner's `n_objects` (claimed) against the distinct true objects under its "
                  "active cups, each cup's object by two rules: c = the segmentation label at the cup centre's "
                  "pixel, f = the majority label of the cup footprint (the pixels of the noise-free surface "
                  "within one cup radius of the cup centre). A cup on the bin or the background lands on no "
                  "object. Figures are fractions; best = the best grasp of each scene, top 20 = it and its "
                  "alternatives; a single-cup plan (see multi-cup plans) claims and lands on one object or none.", "",
                  *markdown_table(["Dataset", "layout", "gripper", "mode", "scenes", "multi-cup plans",
                                   "best: claimed = true (c / f)", "top 20: claimed = true (c / f)",
                                   "best on >= 2 objects (c / f)", "best on >= 3 objects (c / f)",
                                   "cups on no object, best (c / f)", "cups on no object, top 20 (c / f)",
                                   "best: claimed / true objects (f)"], [])]
        for s in rows:
            on3 = _pair(s["on3_best_centre"], s["on3_best_footprint"]) if s["max_active"] >= 3 else "-"
            lines.append(
                f"| {s['dataset']} | {s['layout']} | {s['gripper']} | {s['mode']} | {s['scenes']} | {s['multi_best']:.2f} | "
                f"{_pair(s['agree_best_centre'], s['agree_best_footprint'])} | "
                f"{_pair(s['agree_top_centre'], s['agree_top_footprint'])} | "
                f"{_pair(s['on2_best_centre'], s['on2_best_footprint'])} | {on3} | "
                f"{_pair(s['nothing_best_centre'], s['nothing_best_footprint'])} | "
                f"{_pair(s['nothing_top_centre'], s['nothing_top_footprint'])} | "
                f"{_pair(s['claimed_best'], s['true_best_footprint'])} |")
        lines.append("")
    brows = boundary_rows(results)
    if brows:
        lines += ["## Boundary head (scenes with a true segmentation)", "",
                  "The affordance source's object-boundary map against the boundary labels of the true "
                  "segmentation (`multicup.affordance.boundaries.boundary_labels`, 2 px band), over all pixels "
                  "and over the pixels with valid depth, as the training's validation scores it: a predicted pixel "
                  "(probability > 0.5) is correct within 2 px of a true one, a true one recalled within 2 px of a "
                  "predicted one (`multicup.affordance.metrics.boundary_matches`), counts pooled over the scenes.", "",
                  *markdown_table(["Dataset", "layout", "scenes", "precision", "recall", "F1",
                                   "valid depth: precision / recall / F1"], [])]
        for b in brows:
            v = b.get("valid")
            vs = f"{v['precision']:.3f} / {v['recall']:.3f} / {v['f1']:.3f}" if v else "-"
            lines.append(f"| {b['dataset']} | {b['layout']} | {b['scenes']} | {b['precision']:.3f} | {b['recall']:.3f} | "
                         f"{b['f1']:.3f} | {vs} |")
        lines.append("")
    return lines


def noise_free_section(results: list[EvalResult], grippers: list[str], modes: list[str]) -> list[str]:
    """The markdown of the paper's noise-free condition beside the sensed synthetic rows (no lines when
    no result is of :data:`~multicup.evaluation.table1.NOISE_FREE`)."""
    if not any(r.dataset == NOISE_FREE for r in results):
        return []
    lines = ["## The paper's condition: noise-free depth (SG-U-Net++)", "",
             f"`{NOISE_FREE}`: the same scenes planned on their noise-free depth (`depth_clean`: the affordance, "
             "the plan and the metric cloud all come from it) and scored against the true surface; beside them "
             "the scenes planned on the sensed depth, scored against the same true surface.", "",
             *markdown_table(["Dataset", "gripper", "mode", "position vs true surface [m]",
                              "orientation vs true surface [deg]", "plane offset vs true surface [m]", "depth"], [])]
    for res in results:
        if not res.dataset.startswith("synthetic"):
            continue
        for g in grippers:
            for m in modes:
                s = summarise_table1(res, g, m)
                pos, ori, off = (s[f"{k}_true"] for k in ("position_error_m", "orientation_error_deg", "plane_offset_m"))
                if not np.isfinite(ori[0]):
                    continue
                verdict = "noise-free" if res.dataset == NOISE_FREE else "sensed"
                lines.append(f"| {res.dataset} | {g} | {m} | {pos[0]:.2e} ({pos[1]:.2e}) | {ori[0]:.2f} ({ori[1]:.2f}) | "
                             f"{off[0]:.2e} ({off[1]:.2e}) | {verdict} |")
    return lines + [""]

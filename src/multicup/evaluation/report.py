"""The Table 1 report: ``report.md`` (tables beside the paper's), error histograms, overlays, ``results.json``."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from multicup.evaluation.object_counts_report import boundary_rows, noise_free_section, object_rows, object_sections
from multicup.evaluation.table1 import PAPER_TABLE1, EvalResult, summarise_table1
from multicup.outputs import atomic_write_bytes, atomic_write_json, atomic_write_text, markdown_table

MODE_TITLES = {"paper": "paper-faithful (`--no-refine`: PlannerConfig.paper())", "refined": "ours (default planner, refined)",
               "search": "refined with the lateral search (`--refine-search`, off by default)"}


def _fmt_m(ms: tuple[float, float]) -> str:
    m, s = ms
    return "n/a" if not np.isfinite(m) else f"{m:.2e} ({s:.2e})"


def _fmt_deg(ms: tuple[float, float]) -> str:
    m, s = ms
    return "n/a" if not np.isfinite(m) else f"{m:.2f} ({s:.2f})"


def histogram_png(results: list[EvalResult], grippers: list[str], modes: list[str]) -> bytes:
    """Histograms of the per-cup position error, orientation error and plane offset."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [("position_error_m", 1e3, "position error [mm]"), ("orientation_error_deg", 1.0, "orientation error [deg]"),
            ("plane_offset_m", 1e3, "plane offset [mm]")]
    fig, axes = plt.subplots(len(results), 3, figsize=(12, 3 * len(results)), squeeze=False)
    for r, res in enumerate(results):
        for c, (key, scale, label) in enumerate(keys):
            ax = axes[r, c]
            for g in grippers:
                for m in modes:
                    x = np.array([cup[key] for cup in res.cups if cup["gripper"] == g and cup["mode"] == m]) * scale
                    if len(x):
                        ax.hist(x, bins=30, histtype="step", label=f"{g}, {m}")
            ax.set_xlabel(label)
            ax.set_title(res.dataset, fontsize=9)
            if c == 0:
                ax.set_ylabel("cups")
        axes[r, 0].legend(fontsize=7)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return buf.getvalue()


def write_report(out: Path, results: list[EvalResult], grippers: list[str], modes: list[str], command: str,
                 overlays: dict[str, str]) -> None:
    """Write ``report.md``, ``errors.png`` and ``results.json`` into ``out`` (atomically).

    Results with object counts, boundary matches or of the noise-free condition add their sections
    (:mod:`multicup.evaluation.object_counts_report`) and the ``object_counts`` / ``boundary_head`` keys of
    ``results.json``; without them the report is today's.
    """
    lines = ["# Table 1: pose accuracy of planned multi-cup grasps", "", f"Command: `{command}`", "",
             "Per active cup of the top 20 ranked grasps of every frame: position error (Eq. 4, "
             "`| |cp - TCP| - d0 |`), orientation error (Eq. 3, `arccos(n_cp . n_g)`) and plane offset "
             "(`|(cp - C) . n_g|`). The contact point `cp` is the scene point nearest to the cup centre; its "
             "normal is the plane fitted to the scene within one cup radius of it (the cup's footprint), not a "
             "normal from a handful of neighbours, which would measure sensor noise rather than the grasp.", ""]
    truth_rows: dict[tuple[int, int, int], str] = {}  # (dataset, gripper, mode) -> row, against the true surface
    for mi, mode in enumerate(modes):
        lines += [f"## {MODE_TITLES.get(mode, mode)}", "",
                  *markdown_table(["Dataset", "gripper", "position error, mean (SD) [m]",
                                   "orientation error, mean (SD) [deg]", "plane offset, mean (SD) [m]", "paper: position",
                                   "paper: orientation", "frames", "multi-cup rate", "objects / grasp",
                                   "active cups / grasp", "refined", "plan time [s]"], [])]
        for ri, res in enumerate(results):
            for gi, g in enumerate(grippers):
                s = summarise_table1(res, g, mode)
                if np.isfinite(s["orientation_error_deg_true"][0]):
                    truth_rows[ri, gi, mi] = (
                        f"| {res.dataset} | {g} | {mode} | {_fmt_deg(s['orientation_error_deg'])} | "
                        f"{_fmt_deg(s['orientation_error_deg_true'])} | {_fmt_m(s['position_error_m_true'])} | "
                        f"{_fmt_m(s['plane_offset_m_true'])} |")
                paper = PAPER_TABLE1.get((res.dataset, g))
                pp = f"{paper[0]:.2e} ({paper[1]:.2e})" if paper else "-"
                po = f"{paper[2]:.2f} ({paper[3]:.2f})" if paper else "-"
                lines.append(
                    f"| {res.dataset} | {g} | {_fmt_m(s['position_error_m'])} | {_fmt_deg(s['orientation_error_deg'])} | "
                    f"{_fmt_m(s['plane_offset_m'])} | {pp} | {po} | {s['frames']} | {s['multi_rate']:.2f} | "
                    f"{s['objects_per_grasp']:.2f} | {s['active_cups_per_grasp']:.2f} | {s['refined_fraction']:.2f} | "
                    f"{s['plan_time_s']:.2f} |")
        lines.append("")
    if truth_rows:
        lines += ["## Against the noise-free surface (frames that have one)", "",
                  "The same grasps scored on the scene's noise-free depth (`depth_clean` of a synthetic scene) "
                  "instead of the sensed one: what the gripper meets, not what the sensor saw.", "",
                  *markdown_table(["Dataset", "gripper", "mode", "orientation vs sensed cloud [deg]",
                                   "orientation vs true surface [deg]", "position vs true surface [m]",
                                   "plane offset vs true surface [m]"], [])]
        lines += [truth_rows[k] for k in sorted(truth_rows)] + [""]
    lines += noise_free_section(results, grippers, modes) + object_sections(results, grippers, modes)
    notes = [n for res in results for n in res.notes]
    skipped = [sk for res in results for sk in res.skipped]
    if notes or skipped:
        lines += ["## Data notes", ""] + [f"- {n}" for n in notes] + [f"- skipped {sk['frame']}: {sk['reason']}" for sk in skipped] + [""]
    lines += ["## Error histograms", "", "![errors](errors.png)", ""]
    if overlays:
        lines += ["## Overlays (best grasp: large dots = active cups, small = disabled; orange = alternatives)", ""]
        lines += [f"![{name}]({path})" for name, path in overlays.items()] + [""]
    atomic_write_bytes(out / "errors.png", histogram_png(results, grippers, modes))
    record = {"command": command, "results": [r.to_dict() for r in results]}
    if counts := object_rows(results, grippers, modes):
        record["object_counts"] = counts
    if boundary := boundary_rows(results):
        record["boundary_head"] = boundary
    atomic_write_json(out / "results.json", record)
    atomic_write_text(out / "report.md", "\n".join(lines))

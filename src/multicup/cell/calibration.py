"""Calibrating the planner's seal score against the cell's outcomes (``multicup calibrate-seals``).

Every executed attempt's record holds the planner's seal check of its cups (``planned_seal``:
:class:`multicup.types.SealReport`) and whether each active cup sealed in the cell (``sealed_cups``).
From runs on validation seeds (never the seeds a report uses) this module

* collects one ``(score, reason, sealed)`` per executed active cup (:func:`cup_outcomes`);
* chooses the check's gates (the ring radius, the lip's stroke ``seal_max_offset_m`` and the tilt
  tolerance) on the raw ring measurements the records carry (``seal_probe``, at several ring radii):
  the setting whose pass / fail best separates the cups that sealed from those that did not
  (balanced accuracy, ties to the cell's suction model) (:func:`sweep_gates`);
* fits the logistic curve ``P(sealed | score, tilt) = 1 / (1 + exp(-(a + b score + c tilt_deg)))`` to the
  cups that pass the chosen gates (the planner gives the others probability 0) by maximum likelihood
  with a small ridge and the physical signs (:func:`fit_seal_probability`);
* chooses ``seal_min_score``: the lowest score whose calibrated probability reaches one half (a cup
  more likely to leak than to seal is switched off), 0 when every score does;
* tabulates the observed seal rate per score bin and per reason of the check, beside the fit.

:func:`write_calibration` writes ``calibration.json`` (the fit, the gates, the tables),
``calibration_data.csv`` (one line per cup: the outcome and the ring's measurements at the chosen
radius), ``calibration.md`` and ``calibration.png`` (the curve) into a folder, atomically as a set.
"""

from __future__ import annotations

import itertools
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from multicup.cell.report import read_jsonl
from multicup.errors import InputError
from multicup.outputs import write_output_set

#: The gate settings :func:`sweep_gates` tries: ring radius (fraction of the cup radius), lip stroke
#: (metres) and tilt tolerance (degrees); the first of each is the cell's suction model.
RIM_FRACTIONS = ("0.9", "1", "1.1", "1.25")
MAX_OFFSETS_M = (0.006, 0.002, 0.003, 0.004, 0.005, 0.008)
MAX_TILTS_DEG = (15.0, 5.0, 7.5, 10.0, 12.5)
#: The standoff spreads tried (metres; 1.0: no such gate, the cell's suction model has none).
MAX_STANDOFFS_M = (1.0, 0.002, 0.003, 0.004, 0.005, 0.006, 0.008)

#: Bin edges of the calibration table by rim tilt (degrees).
TILT_BINS = (0.0, 2.0, 4.0, 6.0, 8.0, 10.0, 12.5, 15.0, 90.0)

#: Bin edges of the calibration table (seal score).
BINS = (0.0, 0.2, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0 + 1e-9)


@dataclass(frozen=True)
class CupOutcomes:
    """One row per executed active cup.

    Attributes
    ----------
    scores : (N,) float64 in [0, 1], the planner's seal score
    reasons : tuple of N str, the planner's check (``sealed`` = passed its gates)
    sealed : (N,) bool, the cup sealed in the cell
    objects : tuple of N str, the object set of the attempt
    """

    scores: np.ndarray
    reasons: tuple[str, ...]
    sealed: np.ndarray
    objects: tuple[str, ...]

    def __len__(self) -> int:
        return int(len(self.scores))


def cup_outcomes(records: Iterable[dict]) -> CupOutcomes:
    """The active cups of the executed attempts whose record carries ``planned_seal``."""
    scores, reasons, sealed, objects = [], [], [], []
    for r in records:
        seal = r.get("planned_seal")
        if not r.get("executed") or not seal:
            continue
        for k, (on, ok) in enumerate(zip(r["active_cups"], r["sealed_cups"], strict=True)):
            if on and seal["scores"][k] is not None:
                scores.append(float(seal["scores"][k]))
                reasons.append(str(seal["reasons"][k]))
                sealed.append(bool(ok))
                objects.append(str(r.get("objects", "")))
    return CupOutcomes(np.asarray(scores, np.float64), tuple(reasons), np.asarray(sealed, bool), tuple(objects))


@dataclass(frozen=True)
class ProbedCups:
    """The raw ring measurements of executed active cups at each probed ring radius (``seal_probe``).

    Attributes
    ----------
    sealed : (N,) bool, the cup sealed in the cell
    measures : dict fraction -> dict of (N,) arrays: ``score``, ``complete``, ``other_object``,
        ``max_offset_m``, ``tilt_deg``
    """

    sealed: np.ndarray
    measures: dict


#: The measurements of a ``seal_probe`` entry, with the value that stands in where an older record lacks
#: one (records before the standoff gate have no ``spread_m``: 0 passes that gate).
PROBE_KEYS = {"score": None, "complete": None, "other_object": None, "max_offset_m": None, "tilt_deg": None,
              "spread_m": 0.0}


def probed_cups(records: Iterable[dict]) -> ProbedCups:
    """The active cups of the executed attempts whose record carries ``seal_probe``.

    Raises
    ------
    InputError
        When the records probe different ring radii, or a record lacks a measurement that has no
        stand-in (:data:`PROBE_KEYS`): records of incompatible versions.
    """
    sealed: list[bool] = []
    cols: dict = {}
    fractions = None
    for r in records:
        probe = r.get("seal_probe")
        if not r.get("executed") or not probe:
            continue
        if fractions is None:
            fractions = sorted(probe)
        elif sorted(probe) != fractions:
            raise InputError(f"attempt records probe different ring radii ({', '.join(fractions)} and "
                             f"{', '.join(sorted(probe))}): calibrate on runs made with one version")
        act = [k for k, on in enumerate(r["active_cups"]) if on]
        sealed.extend(bool(r["sealed_cups"][k]) for k in act)
        for f, m in probe.items():
            d = cols.setdefault(f, {})
            for key, stand_in in PROBE_KEYS.items():
                if key in m:
                    vals = m[key]
                elif stand_in is not None:
                    vals = [stand_in] * len(act)
                else:
                    raise InputError(f"an attempt record's seal_probe lacks {key!r} (objects {r.get('objects')}, "
                                     f"trial {r.get('trial')}, attempt {r.get('attempt')})")
                if len(vals) != len(act):
                    raise InputError(f"an attempt record's seal_probe {key!r} has {len(vals)} values for "
                                     f"{len(act)} active cups (attempt {r.get('attempt')})")
                d.setdefault(key, []).extend(vals)
    return ProbedCups(np.asarray(sealed, bool), {f: {k: np.asarray(v) for k, v in d.items()} for f, d in cols.items()})


def gate_pass(m: dict, max_offset_m: float, max_tilt_deg: float, max_standoff_m: float = 1.0) -> np.ndarray:
    """(N,) bool, the cups whose measurements ``m`` (one ring radius of :class:`ProbedCups`) pass the
    gates of :func:`multicup.planner.seal.judge` (``weak`` aside; records without ``spread_m`` pass
    the standoff gate)."""
    spread = m.get("spread_m")
    ok_spread = np.ones(len(m["tilt_deg"]), bool) if spread is None else (np.asarray(spread) <= max_standoff_m)
    return (m["complete"].astype(bool) & ~m["other_object"].astype(bool) & (m["max_offset_m"] <= max_offset_m)
            & ok_spread & (m["tilt_deg"] <= max_tilt_deg))


def sweep_gates(cups: ProbedCups) -> list[dict]:
    """Every gate setting of :data:`RIM_FRACTIONS` x :data:`MAX_OFFSETS_M` x :data:`MAX_TILTS_DEG` with its
    true-positive rate (sealed cups passed), true-negative rate (leaking cups failed), precision (passed
    cups that sealed) and balanced accuracy, best first (ties keep the order of the tuples, whose first
    entries are the cell's suction model)."""
    y = cups.sealed
    rows = []
    for f in RIM_FRACTIONS:
        if f not in cups.measures:
            continue
        standoffs = MAX_STANDOFFS_M if "spread_m" in cups.measures[f] else (1.0,)
        for off, tilt, stand in itertools.product(MAX_OFFSETS_M, MAX_TILTS_DEG, standoffs):
            ok = gate_pass(cups.measures[f], off, tilt, stand)
            tpr = float((ok & y).sum() / max(y.sum(), 1))
            tnr = float((~ok & ~y).sum() / max((~y).sum(), 1))
            prec = float((ok & y).sum() / max(ok.sum(), 1))
            rows.append({"rim_fraction": float(f), "max_offset_m": off, "max_tilt_deg": tilt,
                         "max_standoff_m": stand, "tpr": tpr,
                         "tnr": tnr, "precision": prec, "balanced_accuracy": (tpr + tnr) / 2,
                         "passed": int(ok.sum())})
    return sorted(rows, key=lambda r: -round(r["balanced_accuracy"], 9))


def fit_logistic(x: np.ndarray, y: np.ndarray, ridge: float = 1e-3, iterations: int = 50) -> tuple[float, ...]:
    """Maximum-likelihood ``(a, b_1, ..., b_F)`` of ``P(y | x) = 1 / (1 + exp(-(a + x . b)))`` (Newton's
    method, an L2 penalty ``ridge``); ``x`` is (N,) or (N, F).

    >>> x = np.array([0.0, 0.0, 1.0, 1.0]); y = np.array([0, 1, 1, 1])
    >>> a, b = fit_logistic(x, y, ridge=0.0)
    >>> round(float(1 / (1 + np.exp(-a))), 3)
    0.5
    """
    x = np.asarray(x, np.float64)
    x = x[:, None] if x.ndim == 1 else x
    y = np.asarray(y, np.float64)
    if len(x) == 0:
        raise InputError("no cups to calibrate on: the records carry no planned_seal of an executed attempt")
    X = np.concatenate([np.ones((len(x), 1)), x], axis=1)
    w = np.zeros(X.shape[1])
    for _ in range(iterations):
        p = 1.0 / (1.0 + np.exp(-(X @ w)))
        g = X.T @ (y - p) - ridge * w
        Hm = (X * (p * (1 - p))[:, None]).T @ X + ridge * np.eye(len(w))
        step = np.linalg.solve(Hm + 1e-12 * np.eye(len(w)), g)
        w = w + step
        if np.abs(step).max() < 1e-10:
            break
    return tuple(float(v) for v in w)


def fit_seal_probability(score: np.ndarray, tilt_deg: np.ndarray, sealed: np.ndarray) -> tuple[float, float, float]:
    """``(a, b, c)`` of ``P(sealed) = 1 / (1 + exp(-(a + b score + c tilt_deg)))`` on passing cups, with the
    signs physics demands (a better score never lowers the probability, ``b >= 0``; a steeper rim never
    raises it, ``c <= 0``): a coefficient of the wrong sign is set to 0 and the rest fitted again."""
    feats = {"b": np.asarray(score, np.float64), "c": np.asarray(tilt_deg, np.float64)}
    use = ["b", "c"]
    while True:
        w = fit_logistic(np.stack([feats[k] for k in use], axis=1), sealed) if use else fit_logistic(
            np.zeros((len(sealed), 0)), sealed)
        coef = dict(zip(use, w[1:], strict=True))
        wrong = [k for k in use if (k == "b" and coef[k] < 0) or (k == "c" and coef[k] > 0)]
        if not wrong:
            return w[0], coef.get("b", 0.0), coef.get("c", 0.0)
        use = [k for k in use if k not in wrong]


def min_score(a: float, b: float) -> float:
    """The lowest score in [0, 1] with ``P >= 0.5`` under ``(a, b)`` (a square rim, tilt 0): ``-a / b``
    clipped (1 when none)."""
    if a >= 0:
        return 0.0
    if b <= 0:
        return 1.0
    return float(min(max(-a / b, 0.0), 1.0))


def calibrate(outcomes: CupOutcomes, probed: ProbedCups | None = None) -> dict:
    """The chosen gates (with ``probed``), the fit, the chosen ``seal_min_score`` and the tables (a
    JSON-ready dict). With ``probed``, the fit uses the cups that pass the chosen gates, with the score
    at the chosen ring radius; without, the cups that passed the planner's check as recorded."""
    gates = None
    tilt = np.zeros(len(outcomes))
    pre = None  # the cups past every gate but the tilt's
    if probed is not None and len(probed.sealed):
        sweep = sweep_gates(probed)
        if not sweep:
            raise InputError(f"the records probe none of the ring radii {', '.join(RIM_FRACTIONS)}")
        gates = sweep[0]
        m = probed.measures[f"{gates['rim_fraction']:g}"]
        gated = gate_pass(m, gates["max_offset_m"], gates["max_tilt_deg"], gates["max_standoff_m"])
        tilt = np.asarray(m["tilt_deg"], np.float64)
        pre = gate_pass(m, gates["max_offset_m"], np.inf, gates["max_standoff_m"])
        outcomes = CupOutcomes(np.asarray(m["score"], np.float64),
                               tuple("sealed" if g else "gated" for g in gated), probed.sealed, outcomes.objects)
    gated = np.array([r == "sealed" for r in outcomes.reasons], bool)
    a, b, c_tilt = fit_seal_probability(outcomes.scores[gated], tilt[gated], outcomes.sealed[gated])
    rows = []
    for lo, hi in zip(BINS[:-1], BINS[1:], strict=True):
        m = gated & (outcomes.scores >= lo) & (outcomes.scores < hi)
        if m.any():
            mid = float(outcomes.scores[m].mean())
            rows.append({"bin": [lo, min(hi, 1.0)], "cups": int(m.sum()), "sealed": int(outcomes.sealed[m].sum()),
                         "rate": float(outcomes.sealed[m].mean()), "mean_score": mid,
                         "fitted": float(np.mean(1.0 / (1.0 + np.exp(-(a + b * outcomes.scores[m] + c_tilt * tilt[m])))))})
    by_reason = {}
    for reason in sorted(set(outcomes.reasons)):
        m = np.array([r == reason for r in outcomes.reasons], bool)
        by_reason[reason] = {"cups": int(m.sum()), "sealed": int(outcomes.sealed[m].sum()),
                             "rate": float(outcomes.sealed[m].mean())}
    tilt_rows = []
    for lo, hi in zip(TILT_BINS[:-1], TILT_BINS[1:], strict=True):
        m = (gated if pre is None else pre) & (tilt >= lo) & (tilt < hi)
        if m.any():
            tilt_rows.append({"bin": [lo, hi], "cups": int(m.sum()), "sealed": int(outcomes.sealed[m].sum()),
                              "rate": float(outcomes.sealed[m].mean()),
                              "fitted": float(np.mean(1.0 / (1.0 + np.exp(-(a + b * outcomes.scores[m] + c_tilt * tilt[m])))))})
    out = {"seal_logit_intercept": a, "seal_logit_slope": b, "seal_logit_tilt": c_tilt, "seal_min_score": min_score(a, b),
           "tilt_bins": tilt_rows, "mean_passing_score": float(outcomes.scores[gated].mean()) if gated.any() else 0.0,
           "cups": len(outcomes), "cups_passing_gates": int(gated.sum()), "bins": rows, "by_reason": by_reason}
    if gates is not None:
        out |= {"seal_rim_fraction": gates["rim_fraction"], "seal_max_offset_m": gates["max_offset_m"],
                "seal_max_tilt_deg": gates["max_tilt_deg"], "seal_max_standoff_m": gates["max_standoff_m"],
                "gates": gates, "sweep_top": sweep[:10],
                "cell_model_gates": next((r for r in sweep if r["rim_fraction"] == 0.9 and r["max_offset_m"] == 0.006
                                          and r["max_tilt_deg"] == 15.0 and r["max_standoff_m"] == 1.0), None)}
    return out


def write_calibration(run_dirs: Sequence[str | Path], out_dir: str | Path) -> dict:
    """Calibrate on the attempt records of ``run_dirs`` and write ``calibration.json``, ``calibration.md``
    and ``calibration.png`` into ``out_dir`` (as a set); returns the calibration dict."""
    records = []
    for d in run_dirs:
        path = Path(d) / "attempts.jsonl"
        if not path.is_file():
            raise InputError(f"run folder {str(d)!r} has no attempts.jsonl")
        records.extend(read_jsonl(path))
    outcomes = cup_outcomes(records)
    probed = probed_cups(records)
    if len(probed.sealed) and len(probed.sealed) != len(outcomes):
        raise InputError(f"{len(outcomes)} executed cups carry planned_seal but {len(probed.sealed)} carry seal_probe: "
                         "calibrate on runs made with one version")
    result = calibrate(outcomes, probed if len(probed.sealed) else None)
    result["runs"] = [str(d) for d in run_dirs]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    blobs = {"calibration.json": (json.dumps(result, indent=1) + "\n").encode(),
             "calibration_data.csv": _data_csv(result, outcomes, probed).encode(),
             "calibration.md": _markdown(result).encode(), "calibration.png": _plot(result)}
    write_output_set({out / name: (lambda f, b=blob: f.write(b)) for name, blob in blobs.items()})
    return result


def _data_csv(c: dict, outcomes: CupOutcomes, probed: ProbedCups) -> str:
    """One line per executed active cup: the object set, whether it sealed in the cell, and the ring's
    measurements at the chosen ring radius (or the recorded score and reason without a probe)."""
    if "gates" not in c:
        rows = ["objects,sealed,score,reason"]
        rows += [f"{o},{int(y)},{x:.4f},{r}" for o, y, x, r in zip(outcomes.objects, outcomes.sealed, outcomes.scores,
                                                                     outcomes.reasons, strict=True)]
        return "\n".join(rows) + "\n"
    m = probed.measures[f"{c['seal_rim_fraction']:g}"]
    spread = m.get("spread_m", np.zeros(len(probed.sealed)))
    rows = ["objects,rim_fraction,sealed,score,complete,other_object,max_offset_m,tilt_deg,spread_m"]
    for i in range(len(probed.sealed)):
        rows.append(f"{outcomes.objects[i]},{c['seal_rim_fraction']:g},{int(probed.sealed[i])},{float(m['score'][i]):.4f},"
                    f"{int(m['complete'][i])},"
                    f"{int(m['other_object'][i])},{float(m['max_offset_m'][i]):.5f},{float(m['tilt_deg'][i]):.2f},"
                    f"{float(spread[i]):.5f}")
    return "\n".join(rows) + "\n"


def read_calibration_data(path: str | Path) -> tuple[dict, np.ndarray, float]:
    """The ``calibration_data.csv`` of :func:`write_calibration` (with a probe) as one radius of
    :class:`ProbedCups` measurements, the outcomes and that ring radius (cup radii):
    ``(measures, sealed, rim_fraction)``."""
    lines = Path(path).read_text(encoding="utf-8").splitlines()
    head = lines[0].split(",")
    cols = {k: [] for k in head}
    for line in lines[1:]:
        for k, v in zip(head, line.split(","), strict=True):
            cols[k].append(v)
    measures = {"score": np.asarray(cols["score"], float), "complete": np.asarray(cols["complete"], int).astype(bool),
                "other_object": np.asarray(cols["other_object"], int).astype(bool),
                "max_offset_m": np.asarray(cols["max_offset_m"], float), "tilt_deg": np.asarray(cols["tilt_deg"], float),
                "spread_m": np.asarray(cols["spread_m"], float)}
    return measures, np.asarray(cols["sealed"], int).astype(bool), float(cols["rim_fraction"][0])


def _markdown(c: dict) -> str:
    lines = []
    if "gates" in c:
        g, m = c["gates"], c["cell_model_gates"] or {"tpr": np.nan, "tnr": np.nan, "precision": np.nan}
        stand = "none" if g["max_standoff_m"] >= 1.0 else f"{1000 * g['max_standoff_m']:.1f} mm"
        lines += [f"Gates chosen: ring at {g['rim_fraction']:g} cup radii, lip stroke {1000 * g['max_offset_m']:.1f} mm, "
                  f"standoff spread {stand}, tilt {g['max_tilt_deg']:g} deg: sealed cups passed {100 * g['tpr']:.0f} %, leaking cups failed "
                  f"{100 * g['tnr']:.0f} %, passed cups that sealed {100 * g['precision']:.0f} % (the cell's suction "
                  f"model's gates: {100 * m['tpr']:.0f} % / {100 * m['tnr']:.0f} % / {100 * m['precision']:.0f} %).", ""]
    lines += [f"Fit: P(sealed | s, t) = 1 / (1 + exp(-({c['seal_logit_intercept']:.3f} + {c['seal_logit_slope']:.3f} s "
              f"{c['seal_logit_tilt']:+.3f} t))), s the seal score, t the rim's tilt in degrees; "
              f"seal_min_score = {c['seal_min_score']:.3f}; {c['cups']} cups, {c['cups_passing_gates']} past the gates.",
              "", "| seal score | cups | sealed | rate | fitted |", "| --- | --- | --- | --- | --- |"]
    for r in c["bins"]:
        lines.append(f"| {r['bin'][0]:.1f}-{r['bin'][1]:.1f} | {r['cups']} | {r['sealed']} | {r['rate']:.2f} | {r['fitted']:.2f} |")
    lines += ["", "Cups past every gate but the tilt's, by the tilt of the sensed rim plane (fitted: the curve, also "
              "beyond the gate, where the planner gives 0):", "",
              "| rim tilt (deg) | cups | sealed | rate | fitted |", "| --- | --- | --- | --- | --- |"]
    for r in c["tilt_bins"]:
        lines.append(f"| {r['bin'][0]:g}-{r['bin'][1]:g} | {r['cups']} | {r['sealed']} | {r['rate']:.2f} | {r['fitted']:.2f} |")
    lines += ["", "| planner's check | cups | sealed in the cell | rate |", "| --- | --- | --- | --- |"]
    for reason, r in c["by_reason"].items():
        lines.append(f"| {reason} | {r['cups']} | {r['sealed']} | {r['rate']:.2f} |")
    return "\n".join(lines) + "\n"


def _plot(c: dict) -> bytes:
    """The fitted probability against the rim tilt (at the passing cups' mean score), beside the observed
    seal rate per tilt bin, and the tilt gate."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s_mean = c["mean_passing_score"]
    fig, ax = plt.subplots(figsize=(5, 3.4), dpi=100)
    t = np.linspace(0, 15, 151)
    z = c["seal_logit_intercept"] + c["seal_logit_slope"] * s_mean + c["seal_logit_tilt"] * t
    ax.plot(t, 1 / (1 + np.exp(-z)), label=f"fitted (seal score {s_mean:.2f})")
    rows = [r for r in c["tilt_bins"] if r["bin"][1] <= 15.0]
    ax.plot([(r["bin"][0] + r["bin"][1]) / 2 for r in rows], [r["rate"] for r in rows], "o",
            label="observed, cups past the other gates")
    if "seal_max_tilt_deg" in c:
        ax.axvline(c["seal_max_tilt_deg"], color="grey", ls=":", label="tilt gate")
    ax.set_xlabel("tilt of the sensed rim plane to the gripper axis (deg)")
    ax.set_ylabel("cups sealed in the cell")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()

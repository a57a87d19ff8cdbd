"""Calibrating the planner's seal check against the cell's outcomes (``multicup calibrate-seals``).

Every executed attempt's record holds the raw ring measurements of its active cups at several ring
radii (``seal_probe``, :func:`multicup.cell.policy.seal_probe`) and whether each cup sealed in the cell
(``sealed_cups``). From runs on validation seeds (never the seeds a report uses; ``multi-j`` runs,
whose cups were never switched off) this module

* collects one row of measurements per executed active cup (:func:`probed_cups`);
* fits, at each probed ring radius, the logistic model of the planner's check
  (:meth:`multicup.planner.seal.SealSettings.probability`: the seal score, rim tilt, largest ring
  offset, standoff spread, incomplete ring and another object under the ring) by maximum likelihood
  with a small ridge and the physical signs (:func:`fit_seal_model`), and keeps the radius whose fit
  explains the outcomes best (mean log-likelihood);
* tabulates observed against predicted seal rates (by predicted probability and by rim tilt), and what
  the decision rule ``p >= seal_min_probability`` does to the cups that sealed and those that leaked.

:func:`write_calibration` writes ``calibration.json`` (the fit and the tables), ``calibration_data.csv``
(one line per cup: the outcome and the measurements at the chosen radius), ``calibration.md`` and
``calibration.png`` (observed against predicted) into a folder, atomically as a set.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from multicup.errors import InputError
from multicup.outputs import markdown_table, read_jsonl, write_output_set
from multicup.planner.seal import FEATURES, CupMeasures, feature_matrix, seal_probability

#: The ring radii (fractions of the cup radius) the probe measures, as the records name them.
RIM_FRACTIONS = ("0.9", "1", "1.1", "1.25")
#: The sign each coefficient must have (+1: >= 0, -1: <= 0), per :data:`multicup.planner.seal.FEATURES`.
SIGNS = tuple(sign for _, _, sign in FEATURES)
#: Bin edges of the tables (predicted probability; rim tilt in degrees).
P_BINS = (0.0, 0.5, 0.7, 0.8, 0.9, 0.95, 0.98, 1.0 + 1e-9)
TILT_BINS = (0.0, 2.0, 4.0, 6.0, 8.0, 10.0, 12.5, 15.0, 90.0)
#: The config field of each coefficient (intercept first).
CONFIG_KEYS = ("seal_logit_intercept", *(field for _, field, _ in FEATURES))


@dataclass(frozen=True)
class ProbedCups:
    """The raw ring measurements of executed active cups at each probed ring radius (``seal_probe``).

    Attributes
    ----------
    sealed : (N,) bool, the cup sealed in the cell
    measures : dict fraction -> dict of (N,) arrays: ``score``, ``complete``, ``other_object``,
        ``max_offset_m``, ``tilt_deg``, ``spread_m``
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


def features(m: dict) -> np.ndarray:
    """(N, 6) float64, the model's measurements (:func:`multicup.planner.seal.feature_matrix`) from one
    ring radius of :class:`ProbedCups` measurements (whose standoff is recorded as its spread)."""
    n = len(m["score"])
    cups = CupMeasures(np.asarray(m["score"], np.float64), np.asarray(m["complete"]).astype(bool),
                       np.asarray(m["other_object"]).astype(bool), np.asarray(m["max_offset_m"], np.float64),
                       np.asarray(m["tilt_deg"], np.float64), np.full(n, np.nan))
    return feature_matrix(cups, np.asarray(m["spread_m"], np.float64))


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


def fit_seal_model(X: np.ndarray, sealed: np.ndarray) -> tuple[float, tuple[float, ...]]:
    """``(intercept, coefficients)`` of the logistic seal model on (N, 6) measurements, with the signs of
    :data:`SIGNS`: a coefficient of the wrong sign is set to 0 and the rest fitted again (a better seal
    score never lowers the probability; more tilt, offset, standoff, an incomplete ring or another object
    never raise it)."""
    use = list(range(X.shape[1]))
    while True:
        w = fit_logistic(X[:, use], sealed)
        coef = dict(zip(use, w[1:], strict=True))
        wrong = [k for k in use if coef[k] * SIGNS[k] < 0]
        if not wrong:
            return w[0], tuple(float(coef.get(k, 0.0)) for k in range(X.shape[1]))
        use = [k for k in use if k not in wrong]


def log_likelihood(p: np.ndarray, y: np.ndarray) -> float:
    """Mean log-likelihood of outcomes ``y`` under probabilities ``p``."""
    p = np.clip(p, 1e-12, 1 - 1e-12)
    return float(np.mean(np.where(y, np.log(p), np.log(1 - p))))


def calibrate(probed: ProbedCups, min_probability: float = 0.5) -> dict:
    """The fit at every probed radius, the chosen one, its tables and its decision at ``min_probability``
    (a JSON-ready dict; the config values under :data:`CONFIG_KEYS` and ``seal_rim_fraction``)."""
    y = probed.sealed
    if len(y) == 0:
        raise InputError("no cups to calibrate on: the records carry no seal_probe of an executed attempt")
    fits = []
    for f in RIM_FRACTIONS:
        if f in probed.measures:
            X = features(probed.measures[f])
            a, coef = fit_seal_model(X, y)
            fits.append({"rim_fraction": float(f), "intercept": a, "coefficients": list(coef),
                         "log_likelihood": log_likelihood(seal_probability(a, coef, X), y)})
    if not fits:
        raise InputError(f"the records probe none of the ring radii {', '.join(RIM_FRACTIONS)}")
    best = max(fits, key=lambda r: r["log_likelihood"])
    X = features(probed.measures[f"{best['rim_fraction']:g}"])
    p = seal_probability(best["intercept"], best["coefficients"], X)
    ok = p >= min_probability

    def rows(values: np.ndarray, edges: Sequence[float]) -> list[dict]:
        out = []
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            m = (values >= lo) & (values < hi)
            if m.any():
                out.append({"bin": [lo, min(hi, 1.0) if edges is P_BINS else hi], "cups": int(m.sum()),
                            "sealed": int(y[m].sum()), "rate": float(y[m].mean()), "fitted": float(p[m].mean())})
        return out

    out = {"seal_rim_fraction": best["rim_fraction"],
           **dict(zip(CONFIG_KEYS, [best["intercept"], *best["coefficients"]], strict=True)),
           "seal_min_probability": min_probability, "features": [name for name, _, _ in FEATURES],
           "cups": int(len(y)), "sealed": int(y.sum()), "fits": fits,
           "by_probability": rows(p, P_BINS), "by_tilt": rows(X[:, 1], TILT_BINS),
           "decision": {"passed": int(ok.sum()), "sealed_passed": float((ok & y).sum() / max(y.sum(), 1)),
                        "leaking_failed": float((~ok & ~y).sum() / max((~y).sum(), 1)),
                        "passed_sealed": float((ok & y).sum() / max(ok.sum(), 1)),
                        "failed_sealed": float((~ok & y).sum() / max((~ok).sum(), 1))}}
    return out


def write_calibration(run_dirs: Sequence[str | Path], out_dir: str | Path) -> dict:
    """Calibrate on the attempt records of ``run_dirs`` and write ``calibration.json``,
    ``calibration_data.csv``, ``calibration.md`` and ``calibration.png`` into ``out_dir`` (as a set);
    returns the calibration dict."""
    records = []
    objects = []
    for d in run_dirs:
        path = Path(d) / "attempts.jsonl"
        if not path.is_file():
            raise InputError(f"run folder {str(d)!r} has no attempts.jsonl")
        records.extend(read_jsonl(path))
    for r in records:
        if r.get("executed") and r.get("seal_probe"):
            objects.extend([str(r.get("objects", ""))] * sum(bool(x) for x in r["active_cups"]))
    probed = probed_cups(records)
    result = calibrate(probed)
    result["runs"] = [str(d) for d in run_dirs]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    blobs = {"calibration.json": (json.dumps(result, indent=1) + "\n").encode(),
             "calibration_data.csv": _data_csv(result, probed, objects).encode(),
             "calibration.md": _markdown(result).encode(), "calibration.png": _plot(result)}
    write_output_set({out / name: (lambda f, b=blob: f.write(b)) for name, blob in blobs.items()})
    return result


def _data_csv(c: dict, probed: ProbedCups, objects: list[str]) -> str:
    """One line per executed active cup: the object set, the ring radius, whether it sealed in the cell,
    and the model's six measurements at that radius."""
    X = features(probed.measures[f"{c['seal_rim_fraction']:g}"])
    rows = ["objects,rim_fraction,sealed," + ",".join(name for name, _, _ in FEATURES)]
    for i in range(len(probed.sealed)):
        rows.append(f"{objects[i]},{c['seal_rim_fraction']:g},{int(probed.sealed[i])}," + ",".join(f"{v:.5g}" for v in X[i]))
    return "\n".join(rows) + "\n"


def read_calibration_data(path: str | Path) -> tuple[np.ndarray, np.ndarray, float]:
    """The ``calibration_data.csv`` of :func:`write_calibration`: ``(X (N, 6), sealed (N,), rim_fraction)``."""
    lines = Path(path).read_text(encoding="utf-8").splitlines()
    head = lines[0].split(",")
    rows = [line.split(",") for line in lines[1:]]
    names = [name for name, _, _ in FEATURES]
    X = np.array([[float(r[head.index(n)]) for n in names] for r in rows], np.float64).reshape(-1, len(names))
    y = np.array([int(r[head.index("sealed")]) for r in rows], int).astype(bool)
    return X, y, float(rows[0][head.index("rim_fraction")])


def _markdown(c: dict) -> str:
    names = ", ".join(f"{n} {v:+.3f}" for n, v in zip(c["features"], [c[k] for k in CONFIG_KEYS[1:]], strict=True))
    d = c["decision"]
    lines = [f"Fit at {c['seal_rim_fraction']:g} cup radii (mean log-likelihood "
             + ", ".join(f"{f['rim_fraction']:g}: {f['log_likelihood']:.4f}" for f in c["fits"]) + "): "
             f"intercept {c['seal_logit_intercept']:+.3f}; {names}. {c['cups']} cups, {c['sealed']} sealed.", "",
             f"Decision p >= {c['seal_min_probability']:g}: {d['passed']} cups pass; sealed cups passed "
             f"{100 * d['sealed_passed']:.0f} %, leaking cups failed {100 * d['leaking_failed']:.0f} %; passed cups "
             f"that sealed {100 * d['passed_sealed']:.0f} %, failed cups that sealed {100 * d['failed_sealed']:.0f} %.", "",
             *markdown_table(["predicted probability", "cups", "sealed", "observed rate", "mean predicted"], [])]
    lines += [f"| {r['bin'][0]:.2f}-{r['bin'][1]:.2f} | {r['cups']} | {r['sealed']} | {r['rate']:.2f} | {r['fitted']:.2f} |"
              for r in c["by_probability"]]
    lines += ["", *markdown_table(["rim tilt (deg)", "cups", "sealed", "observed rate", "mean predicted"], [])]
    lines += [f"| {r['bin'][0]:g}-{r['bin'][1]:g} | {r['cups']} | {r['sealed']} | {r['rate']:.2f} | {r['fitted']:.2f} |"
              for r in c["by_tilt"]]
    return "\n".join(lines) + "\n"


def _plot(c: dict) -> bytes:
    """Observed seal rate against the mean predicted probability per bin (a reliability diagram), and
    against the rim tilt."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(8, 3.4), dpi=100)
    r = c["by_probability"]
    ax1.plot([0, 1], [0, 1], color="grey", lw=0.8)
    ax1.scatter([x["fitted"] for x in r], [x["rate"] for x in r], s=[8 + x["cups"] / 4 for x in r])
    ax1.axvline(c["seal_min_probability"], color="grey", ls=":")
    ax1.set_xlabel("predicted probability of a seal")
    ax1.set_ylabel("cups sealed in the cell")
    t = c["by_tilt"]
    mid = [(x["bin"][0] + min(x["bin"][1], 20.0)) / 2 for x in t]
    ax2.plot(mid, [x["rate"] for x in t], "o", label="observed")
    ax2.plot(mid, [x["fitted"] for x in t], "-", label="predicted (mean)")
    ax2.set_xlabel("tilt of the sensed rim plane (deg)")
    ax2.legend(fontsize=8)
    for ax in (ax1, ax2):
        ax.set_ylim(-0.02, 1.02)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()

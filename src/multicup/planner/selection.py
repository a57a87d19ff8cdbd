"""From the ranking to the returned multi-cup grasps (paper Algorithm 1, the sorted ``rankingRes``): walk
the ranked candidates, check them exactly (Eq. 3, Eq. 4 and the disabled-cup check,
:func:`multicup.planner.checks.exact_checks`) in batches and keep the first that pass, diversified.

Diversity: at most ``PER_KEY`` grasps per set of contact labels, their TCPs at least ``MIN_SEP_VOXELS``
voxels apart. Candidates the diversity rule would drop are not checked. With refinement on, a pool of
``POOL`` times the returned number is collected, then refined and re-ranked
(:mod:`multicup.planner.finish`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from multicup.config import PlannerConfig
from multicup.planner.checks import CheckSettings, SceneSurface, exact_checks
from multicup.planner.ranking import Scores
from multicup.types import Candidates, CheckDiagnostics, Grasp

#: Ranked candidates checked exactly per batch.
CHECK_BATCH = 256
#: Alternatives kept per set of contact labels, and their minimum TCP separation (in voxels).
PER_KEY = 3
MIN_SEP_VOXELS = 2.0
#: With refinement on, candidates collected per returned grasp before the final re-ranking.
POOL = 3


@dataclass(frozen=True)
class Selection:
    """The outcome of :func:`select_grasps`.

    Attributes
    ----------
    grasps : list of Grasp, the kept candidates in rank order (mode "multi")
    checked : int, candidates checked exactly
    passed : int, candidates that passed (kept or not)
    """

    grasps: list[Grasp]
    checked: int
    passed: int


def pool_size(config: PlannerConfig) -> int:
    """Grasps collected before the final step: the best and ``max_alternatives``, times ``POOL`` with
    refinement on."""
    return (1 + config.max_alternatives) * (POOL if config.refine else 1)


def select_grasps(
    cands: Candidates,
    rank: Scores,
    order: np.ndarray,
    surface: SceneSurface,
    checks: CheckSettings,
    *,
    want: int,
    min_separation_m: float,
) -> Selection:
    """Walk ``order`` and keep the first ``want`` candidates that pass the exact checks, diversified.

    Parameters
    ----------
    cands : Candidates, N materialised candidates (world frame)
    rank : Scores of ``cands`` (``max_obj``, ``J`` and its terms, ``labels``, ``key``)
    order : (M,) int, indices into ``cands``, best first
    surface : SceneSurface, what the exact checks read
    checks : CheckSettings
    want : int, grasps to keep at most
    min_separation_m : float, metres, least TCP distance between two kept grasps with one set of labels
    """
    out: list[Grasp] = []
    kept: dict[int, list[list[float]]] = {}
    checked = passed = 0

    keys = rank.key.tolist()
    # keys that hold PER_KEY kept grasps refuse every later candidate: skipped in numpy, not one by one
    _, key_id = np.unique(rank.key, return_inverse=True)
    full = np.zeros(int(key_id.max()) + 1 if len(key_id) else 0, bool)
    P = cands.positions
    min_sep2 = min_separation_m * min_separation_m

    def admissible(i: int) -> bool:  # plain Python: it runs for every candidate walked that no full key refuses
        prev = kept.get(keys[i])
        if prev is None:
            return True
        if len(prev) >= PER_KEY:
            return False
        x, y, z = P[i].tolist()
        return all((x - a) ** 2 + (y - b) ** 2 + (z - c) ** 2 >= min_sep2 for a, b, c in prev)

    order = np.asarray(order, np.int64)
    n_order = len(order)
    pos = 0
    while pos < n_order and len(out) < want:
        batch = []
        while pos < n_order and len(batch) < CHECK_BATCH:
            chunk = order[pos:pos + 4 * CHECK_BATCH]
            live = np.flatnonzero(~full[key_id[chunk]])
            consumed = len(chunk)
            for j in live.tolist():
                i = int(chunk[j])
                if admissible(i):
                    batch.append(i)
                    if len(batch) >= CHECK_BATCH:
                        consumed = j + 1
                        break
            pos += consumed
        if not batch:
            break
        idx = np.asarray(batch)
        res = exact_checks(cands.take(idx), surface, checks)
        checked += len(idx)
        passed += int(res.ok.sum())
        for j in np.flatnonzero(res.ok):
            i = int(idx[j])
            if not admissible(i):
                continue
            kept.setdefault(keys[i], []).append(P[i].tolist())
            if len(kept[keys[i]]) >= PER_KEY:
                full[key_id[i]] = True
            act = cands.active[i]
            out.append(
                Grasp(
                    mode="multi", position=cands.positions[i].copy(), rotation=cands.rotations[i].copy(),
                    cup_centers=cands.cup_centers[i].copy(), active_cups=act.copy(),
                    n_objects=int(rank.max_obj[i]), contact_labels=tuple(int(x) for x in rank.labels[i][act]),
                    score=float(rank.J[i]), terms=rank.terms(i),
                    diagnostics=CheckDiagnostics(float(np.degrees(np.nanmax(res.angle_error[j]))),
                                                 float(np.nanmax(res.distance_error[j]))),
                )
            )
            if len(out) >= want:
                break
    return Selection(out, checked, passed)

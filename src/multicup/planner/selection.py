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

#: Ranked candidates checked exactly per batch, at most.
CHECK_BATCH = 256
#: Candidates the walk filters in numpy at a time.
WALK_CHUNK = 1024
#: A batch takes at most this many times the candidates a key still needs.
SPECULATE_MAX = 8
#: A batch holds at least this many candidates where the walk has them.
MIN_BATCH = 32
#: How far down the ranking a batch looks for its candidates.
LOOKAHEAD = 4096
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

    The walk is sequential (:func:`select_grasps_reference` is its literal form): a candidate is kept when
    the diversity rule admits it beside the grasps kept before it and it passes the checks. Two things
    make it fast without changing what it keeps:

    * the candidates the rule refuses are marked in numpy when a grasp is kept (its key's other
      candidates closer than ``min_separation_m``, and all of them once the key is full), since the kept
      set only grows;
    * the checks run in batches on candidates taken ahead of the walk (:func:`_batch`); a candidate
      the walk reaches unchecked starts the next batch. A candidate's checks do not depend on the
      others in its batch, so the batches decide only ``checked`` and ``passed``.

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
    rule = _Diversity(cands.positions, rank.key, min_separation_m)
    N = len(cands.positions)
    done = np.zeros(N, bool)  # checked
    ok = np.zeros(N, bool)
    ang = np.zeros(N)
    dist = np.zeros(N)
    kept: list[int] = []
    checked = passed = 0
    order = np.asarray(order, np.int64)
    pos = 0
    while pos < len(order) and len(kept) < want:
        chunk = order[pos:pos + WALK_CHUNK]
        live = np.flatnonzero(rule.open(chunk))
        for j in live.tolist():
            i = int(chunk[j])
            if not rule.admits(i):  # refused by a grasp kept earlier in this chunk
                continue
            if not done[i]:
                idx = _batch(rule, order, pos + j, done, CHECK_BATCH, passed / checked if checked else None)
                res = exact_checks(cands.take(idx), surface, checks)
                checked += len(idx)
                passed += int(res.ok.sum())
                done[idx] = True
                ok[idx] = res.ok
                ang[idx] = np.degrees(np.nanmax(res.angle_error, axis=1))
                dist[idx] = np.nanmax(res.distance_error, axis=1)
            if ok[i]:
                rule.keep(i)
                kept.append(i)
                if len(kept) >= want:
                    break
        pos += len(chunk)
    out = [_grasp(cands, rank, i, ang[i], dist[i]) for i in kept]
    return Selection(out, checked, passed)


def select_grasps_reference(cands: Candidates, rank: Scores, order: np.ndarray, surface: SceneSurface,
                            checks: CheckSettings, *, want: int, min_separation_m: float) -> Selection:
    """The literal walk that :func:`select_grasps` computes: one candidate at a time, the diversity rule
    in plain Python, each admitted candidate checked alone. For the tests."""
    kept: dict = {}
    out: list[Grasp] = []
    checked = passed = 0
    for i in np.asarray(order, np.int64).tolist():
        if len(out) >= want:
            break
        prev = kept.get(rank.key[i].item(), [])
        p = cands.positions[i]
        if len(prev) >= PER_KEY or any(float(np.sum((p - q) ** 2)) < min_separation_m ** 2 for q in prev):
            continue
        res = exact_checks(cands.take(np.array([i])), surface, checks)
        checked += 1
        if not res.ok[0]:
            continue
        passed += 1
        kept.setdefault(rank.key[i].item(), []).append(p)
        out.append(_grasp(cands, rank, i, float(np.degrees(np.nanmax(res.angle_error[0]))),
                          float(np.nanmax(res.distance_error[0]))))
    return Selection(out, checked, passed)


def _grasp(cands: Candidates, rank: Scores, i: int, angle_deg: float, distance_m: float) -> Grasp:
    """Candidate ``i`` as a multi-cup :class:`Grasp` with its exact checks' worst errors."""
    act = cands.active[i]
    return Grasp(
        mode="multi", position=cands.positions[i].copy(), rotation=cands.rotations[i].copy(),
        cup_centers=cands.cup_centers[i].copy(), active_cups=act.copy(), n_objects=int(rank.max_obj[i]),
        contact_labels=tuple(int(x) for x in rank.labels[i][act]), score=float(rank.J[i]), terms=rank.terms(i),
        diagnostics=CheckDiagnostics(float(angle_deg), float(distance_m)),
    )


class _Diversity:
    """The diversity rule's state: how many grasps each set of contact labels (``key``) has kept, and the
    candidates the rule now refuses (closer than the separation to a kept grasp of their key, or of a
    full key), as numpy masks."""

    def __init__(self, positions: np.ndarray, key: np.ndarray, min_separation_m: float) -> None:
        self.P = positions
        _, kid = np.unique(key, return_inverse=True)
        self.kid = kid.reshape(-1)
        n_keys = int(self.kid.max()) + 1 if len(self.kid) else 0
        self.members = np.argsort(self.kid, kind="stable")  # candidates grouped by key
        self.starts = np.searchsorted(self.kid[self.members], np.arange(n_keys + 1))
        self.n_kept = np.zeros(n_keys, np.int64)
        self.refused = np.zeros(len(self.kid), bool)
        self.min_sep2 = min_separation_m * min_separation_m

    def open(self, idx: np.ndarray) -> np.ndarray:
        """(len(idx),) bool: candidates ``idx`` the rule admits now."""
        return ~self.refused[idx]

    def admits(self, i: int) -> bool:
        """The rule admits candidate ``i`` beside the grasps kept so far."""
        return not self.refused[i]

    def keep(self, i: int) -> None:
        """Record candidate ``i`` as kept: refuse its key's candidates within the separation (all of them
        once the key holds ``PER_KEY``)."""
        k = self.kid[i]
        m = self.members[self.starts[k]:self.starts[k + 1]]
        self.n_kept[k] += 1
        if self.n_kept[k] >= PER_KEY:
            self.refused[m] = True
        else:
            d2 = ((self.P[m] - self.P[i]) ** 2).sum(axis=1)
            self.refused[m[d2 < self.min_sep2]] = True


def _batch(rule: _Diversity, order: np.ndarray, start: int, done: np.ndarray, size: int,
           pass_rate: float | None) -> np.ndarray:
    """The next batch to check: ``order[start]``, then unchecked candidates after it that the walk may
    reach, at most ``size`` in all. They are guessed from the pass rate seen so far: each key takes as
    many as it still needs (``PER_KEY`` less those kept) over that rate (at most ``SPECULATE_MAX`` times
    as many); a batch short of ``MIN_BATCH`` is topped up with the next candidates in order (a check has
    a fixed cost). It looks at most ``LOOKAHEAD`` candidates down the ranking. The guess decides what is
    checked, never what is kept."""
    mult = 2 if pass_rate is None else int(min(SPECULATE_MAX, np.ceil(1.0 / max(float(pass_rate), 1e-9))))
    rest = order[start + 1:start + 1 + LOOKAHEAD]  # (bounded: a long walk of failing candidates stays linear)
    cand = rest[rule.open(rest) & ~done[rest]]
    k = rule.kid[cand]
    # each candidate's rank among the candidates of its key, in walk order (the first counts for its key)
    srt = np.argsort(k, kind="stable")
    ks = k[srt]
    head = np.flatnonzero(np.concatenate(([True], ks[1:] != ks[:-1])))
    rank = np.empty(len(k), np.int64)
    rank[srt] = np.arange(len(k)) - np.repeat(head, np.diff(np.append(head, len(k))))
    first = order[start]
    need = rule.n_kept[k] + rank + (k == rule.kid[first]) < PER_KEY * mult
    pick = np.flatnonzero(need)[: size - 1]
    if len(pick) < MIN_BATCH - 1:
        spare = np.flatnonzero(~need)[: MIN_BATCH - 1 - len(pick)]
        pick = np.sort(np.concatenate((pick, spare)))
    return np.concatenate(([first], cand[pick]))

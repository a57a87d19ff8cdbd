"""Ranking of multi-cup candidates (paper Sec. 5.8, Algorithm 5).

For each candidate the contact label of every active cup is the cluster label of its contact voxel
(the majority label of the voxel's affordable points; the cup centre lies in that voxel). Then

* ``maxObj`` = the number of distinct contact labels (objects grasped at once);
* ``J = J_dist + J_var + J_orient``, every term dimensionless and **higher is better**:

  - ``J_dist = -(1/maxObj) sum_labels d_label / s``, with ``d_label`` the 3-D distance from the mean of
    the label's cup centres to the cluster centre and ``s = max(d_c^0)`` the gripper's largest cup
    distance (the paper reads ``M_dist`` at the mean cup pixel; the 3-D mean is the quantity that map
    stores, without the risk of the mean pixel falling between two objects);
  - ``J_var = -(1/maxObj) sum_labels (d_label / s - mean)^2``, which balances the cups of different
    objects;
  - ``J_orient = mean over labels with >= 2 cups of |u_poly . u_cluster|``, the alignment of the cup
    polygon (first to last cup of that label, in cup order) with the cluster's long axis; 0 if no label
    has two cups.

Beyond the paper, the default adds ``J_align`` (:func:`normal_alignment`), which prefers contacts that
face the gripper squarely; ``rank_normal_alignment=False`` (paper mode) leaves it out.

Candidates are sorted by ``maxObj`` (descending), then ``J`` (descending): the result of the paper's
key-level sorting followed by the global selection. By default, between the two, more active cups rank
higher (a firmer hold on the same objects); ``prefer_more_cups=False`` gives the paper's order.

Ranking runs twice: on every candidate with the contact voxels' centroids standing in for the cup
centres (cheap, lattice level, in chunks), then exactly, on the materialised top of the ranking, with
the true cup centres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from multicup.types import ScoreTerms


@dataclass(frozen=True)
class Scores:
    """Scores of candidates.

    Attributes
    ----------
    max_obj : (N,) int64
    n_active : (N,) int64, active cups with a contact label
    J, J_dist, J_var, J_orient : (N,) float64
    labels : (N, K) int64, contact label per cup (-1 for disabled cups)
    key : (N,) int64, a hash of the candidate's set of contact labels
    J_align : (N,) float64 or None, the normal-alignment term (None when it is not ranked by)
    """

    max_obj: np.ndarray
    n_active: np.ndarray
    J: np.ndarray
    J_dist: np.ndarray
    J_var: np.ndarray
    J_orient: np.ndarray
    labels: np.ndarray
    key: np.ndarray
    J_align: np.ndarray | None = None

    def terms(self, i: int) -> ScoreTerms:
        """The terms of ``J`` of candidate ``i``, as a grasp carries them."""
        return ScoreTerms(float(self.J_dist[i]), float(self.J_var[i]), float(self.J_orient[i]),
                          float(self.J_align[i]) if self.J_align is not None else None)

    def primary(self, *, prefer_more_cups: bool = True) -> np.ndarray:
        """Integer rank key before ``J``: ``maxObj`` (then active cups): (N,) int64, higher is better."""
        K = self.labels.shape[1] if self.labels.ndim == 2 else 0
        return primary_key(self.max_obj, self.n_active, K, prefer_more_cups=prefer_more_cups)


def primary_key(max_obj, n_active, n_cups: int, *, prefer_more_cups: bool = True):
    """The rank key before ``J``: ``maxObj`` first, then (``prefer_more_cups``) the active cups with a
    contact label; integer(s), higher is better. Shared by every stage that orders candidates."""
    return max_obj * (n_cups + 1) + (n_active if prefer_more_cups else 0)


def normal_alignment(contact_normals: np.ndarray, active: np.ndarray, axis: np.ndarray, eps1: float) -> np.ndarray:
    """``J_align`` (beyond the paper): ``-(1/n_active) sum (1 - cos a_i) / (1 - cos eps1)`` over the active
    cups, with ``a_i`` the angle between cup ``i``'s contact normal and the gripper axis: 0 when every
    contact faces the gripper squarely, -1 when all sit at the ``eps1`` limit.

    Parameters
    ----------
    contact_normals : (N, K, 3) float, unit ; active : (N, K) bool ; axis : (N, 3) float, unit
    """
    cos = np.einsum("nkc,nc->nk", contact_normals, axis)
    dev = np.where(active, (1.0 - cos) / (1.0 - np.cos(eps1)), 0.0)
    return -dev.sum(axis=1) / np.maximum(active.sum(axis=1), 1)


def normal_alignment_sums(normal_sum: np.ndarray, n_active: np.ndarray, axis: np.ndarray, eps1: float) -> np.ndarray:
    """:func:`normal_alignment` from the sum of the active cups' contact normals: the mean of
    ``1 - cos a_i`` is ``1 - (sum_i n_i) . axis / n_active``, so candidates that share their contacts
    (the orientation groups of one kernel hit) need one (3,) sum instead of K normals each.

    Parameters
    ----------
    normal_sum : (N, 3) float, sum of the active cups' unit contact normals ; n_active : (N,) int
    axis : (N, 3) float, unit
    """
    n = np.maximum(n_active, 1)
    mean_cos = np.einsum("nc,nc->n", normal_sum, axis) / n
    return -np.where(n_active > 0, 1.0 - mean_cos, 0.0) / (1.0 - np.cos(eps1))


def score(labels: np.ndarray, active: np.ndarray, cup_points: np.ndarray, centres: np.ndarray, axes: np.ndarray, scale: float,
          *, J_align: np.ndarray | None = None) -> Scores:
    """``maxObj`` and ``J`` of candidates.

    Parameters
    ----------
    labels : (N, K) int, contact label of each cup (ignored where not active; -1 = no label)
    active : (N, K) bool
    cup_points : (N, K, 3) float, metres, world: cup centres (or their stand-ins)
    centres : (L, 3) float, cluster centres; axes : (L, 3) float, cluster long axes
    scale : float, metres, ``s``
    """
    N, K = active.shape
    act = active & (labels >= 0)
    lab = np.where(act, labels, -1)
    C = np.asarray(cup_points, dtype=np.float64)
    # Per cup i (loops over the K cups, vectorised over candidates): same[i, j] = both active with one
    # label; cup i is the first of its label when no earlier cup shares it; cnt, the sum of the label's
    # cup points and its last cup give the label's mean point and cup polygon.
    actT = np.ascontiguousarray(act.T)  # (K, N): one contiguous row per cup
    labT = np.ascontiguousarray(lab.T)
    CT = np.ascontiguousarray(C.transpose(1, 2, 0))  # (K, 3, N)
    firstT = np.empty((K, N), bool)
    cntT = np.zeros((K, N), np.int64)
    sumT = np.zeros((K, 3, N))
    lastT = np.zeros((K, N), np.int64)
    for i in range(K):
        earlier = np.zeros(N, bool)
        for j in range(K):
            same = actT[i] & actT[j] & (labT[i] == labT[j])
            if j < i:
                earlier |= same
            cntT[i] += same
            sumT[i] += CT[j] * same
            lastT[i][same] = j
        firstT[i] = actT[i] & ~earlier
    first, cnt, last = firstT.T, cntT.T, lastT.T
    sum_c = sumT.transpose(2, 0, 1)
    max_obj = first.sum(axis=1)
    mean_c = sum_c / np.maximum(cnt, 1)[..., None]
    safe = np.maximum(lab, 0)
    diff = mean_c - centres[safe]
    d = np.sqrt(np.einsum("nkc,nkc->nk", diff, diff)) / scale
    n_lab = np.maximum(max_obj, 1)
    d_mean = np.where(first, d, 0.0).sum(axis=1) / n_lab
    J_dist = -d_mean
    J_var = -np.where(first, (d - d_mean[:, None]) ** 2, 0.0).sum(axis=1) / n_lab
    poly = np.take_along_axis(C, last[..., None], axis=1) - C
    plen = np.sqrt(np.einsum("nkc,nkc->nk", poly, poly))
    multi = first & (cnt >= 2) & (plen > 0)
    align = np.abs(np.einsum("nkc,nkc->nk", poly, axes[safe])) / np.maximum(plen, 1e-12)
    n_multi = multi.sum(axis=1)
    J_orient = np.where(n_multi > 0, np.where(multi, align, 0.0).sum(axis=1) / np.maximum(n_multi, 1), 0.0)
    # a hash of the sorted set of first-cup labels: the key of the paper's rankingRes dictionary
    srt = np.sort(np.where(first, lab, -1), axis=1)
    key = np.zeros(N, np.int64)
    for k in range(K):
        key = key * np.int64(1_000_003) + (srt[:, k] + 1)
    J = J_dist + J_var + J_orient + (J_align if J_align is not None else 0.0)
    return Scores(max_obj.astype(np.int64), act.sum(axis=1).astype(np.int64), J, J_dist, J_var, J_orient, lab.astype(np.int64), key, J_align)


def rank_order(scores: Scores, *, prefer_more_cups: bool = True) -> np.ndarray:
    """Candidate indices best first: by primary key (descending), then ``J`` (descending), then index."""
    n = len(scores.J)
    return np.lexsort((np.arange(n), -scores.J, -scores.primary(prefer_more_cups=prefer_more_cups)))


def lattice_scores(
    contacts: np.ndarray,
    active: np.ndarray,
    voxel_label: np.ndarray,
    voxel_centroid: np.ndarray,
    centres: np.ndarray,
    axes: np.ndarray,
    scale: float,
    *,
    prefer_more_cups: bool = True,
    chunk: int = 262_144,
) -> tuple[np.ndarray, np.ndarray]:
    """Lattice-level primary key and ``J`` of kernel hits (the contact voxels' centroids stand in for the
    cup centres). Hits are shared by every orientation group of their kernel, so this runs once per hit.

    Parameters
    ----------
    contacts : (M, K) int, occupied-voxel id under each cup (-1 inactive)
    active : (M, K) bool
    voxel_label : (P_occ,) int, cluster label per occupied voxel
    voxel_centroid : (P_occ, 3) float, mean affordable point per occupied voxel

    Returns
    -------
    primary : (M,) int64 ; J : (M,) float64

    The score is a function of the ordered tuple of contact voxels (with ``active`` = contact >= 0),
    so rows with the same tuple (other kernels and cells touching the same voxels) are scored once.
    """
    M = len(contacts)
    if M and np.array_equal(active, contacts >= 0):
        base = int(contacts.max()) + 2
        K = contacts.shape[1]
        if base ** K < 2**62:
            key = np.zeros(M, np.int64)
            for k in range(K):
                key = key * base + (contacts[:, k] + 1)
            _, first, inv = np.unique(key, return_index=True, return_inverse=True)
            p, j = _score_rows(contacts[first], active[first], voxel_label, voxel_centroid, centres, axes, scale,
                               prefer_more_cups=prefer_more_cups, chunk=chunk)
            inv = inv.reshape(-1)
            return p[inv], j[inv]
    return _score_rows(contacts, active, voxel_label, voxel_centroid, centres, axes, scale,
                       prefer_more_cups=prefer_more_cups, chunk=chunk)


def _score_rows(contacts, active, voxel_label, voxel_centroid, centres, axes, scale, *, prefer_more_cups, chunk):
    """:func:`lattice_scores` of every row, in chunks."""
    M = len(contacts)
    prim = np.empty(M, np.int64)
    J = np.empty(M)
    for c0 in range(0, M, chunk):
        ids = np.maximum(contacts[c0 : c0 + chunk], 0)
        s = score(voxel_label[ids], active[c0 : c0 + chunk], voxel_centroid[ids], centres, axes, scale)
        prim[c0 : c0 + chunk] = s.primary(prefer_more_cups=prefer_more_cups)
        J[c0 : c0 + chunk] = s.J
    return prim, J


def lattice_primary(contacts: np.ndarray, voxel_label: np.ndarray, *, prefer_more_cups: bool = True) -> np.ndarray:
    """The primary key of :func:`lattice_scores` alone, cheaply: (M,) int64 (``maxObj`` = distinct
    contact labels, then active cups with a label)."""
    M, K = contacts.shape
    lab = np.where(contacts >= 0, voxel_label[np.maximum(contacts, 0)], -1)
    srt = np.sort(lab, axis=1)
    new = srt >= 0
    new[:, 1:] &= srt[:, 1:] != srt[:, :-1]
    max_obj = new.sum(axis=1).astype(np.int64)
    return primary_key(max_obj, (lab >= 0).sum(axis=1), K, prefer_more_cups=prefer_more_cups)


def primary_threshold(primary: np.ndarray, n_top: int) -> int | None:
    """The lowest primary key among the best ``n_top`` (by primary key) of ``primary``, or None when
    they are all kept: candidates below it cannot enter the top ``n_top`` whatever their ``J``."""
    if len(primary) <= n_top:
        return None
    return int(np.partition(primary, len(primary) - n_top)[len(primary) - n_top])


def top_candidates(primary: np.ndarray, J: np.ndarray, n_top: int) -> np.ndarray:
    """Indices of the best ``n_top`` of candidates with the given keys, best first.

    Order: ``primary`` descending, then ``J`` descending, then index.
    """
    N = len(J)
    if N > n_top:
        # composite: the primary key dominates (|J| is far below 1e4 for any real scene)
        comp = primary * 1e4 + np.clip(J, -5e3, 5e3)
        v = np.partition(-comp, n_top - 1)[n_top - 1]  # the n_top-th best composite
        better = np.flatnonzero(-comp < v)
        tied = np.flatnonzero(-comp == v)  # ties at the boundary: the lowest indices, so that the
        sel = np.concatenate([better, tied[: n_top - len(better)]])  # choice never depends on the rest
    else:
        sel = np.arange(N)
    order = np.lexsort((sel, -J[sel], -primary[sel]))
    return sel[order]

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

Candidates are sorted by ``maxObj`` (descending), then ``J`` (descending): the result of the paper's
key-level sorting followed by the global selection. The key (the set of contact labels) is returned
too, so alternatives can be spread over keys.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from multicup.types import Candidates


@dataclass(frozen=True)
class Ranking:
    """Scores of every candidate and the ranked order.

    Attributes
    ----------
    order : (N,) int64, candidate indices, best first
    max_obj : (N,) int64
    J, J_dist, J_var, J_orient : (N,) float64
    labels : (N, K) int64, contact label per cup (-1 for disabled cups)
    key : (N,) int64, id of the candidate's set of contact labels
    """

    order: np.ndarray
    max_obj: np.ndarray
    J: np.ndarray
    J_dist: np.ndarray
    J_var: np.ndarray
    J_orient: np.ndarray
    labels: np.ndarray
    key: np.ndarray


def score_candidates(
    cands: Candidates, voxel_label: np.ndarray, centres: np.ndarray, axes: np.ndarray, scale: float
) -> Ranking:
    """Compute ``maxObj`` and ``J`` of every candidate and rank them."""
    N, K = cands.active.shape
    act = cands.active
    lab = np.where(act, voxel_label[np.maximum(cands.contact_voxels, 0)], -1)
    act = act & (lab >= 0)
    same = (lab[:, :, None] == lab[:, None, :]) & act[:, :, None] & act[:, None, :]
    cnt = same.sum(axis=2)  # (N, K)
    tri = np.tril(np.ones((K, K), bool), k=-1)  # j < k
    first = act & ~np.any(same & tri[None], axis=2)
    max_obj = first.sum(axis=1)
    C = cands.cup_centers
    mean_c = np.einsum("nkj,njc->nkc", same.astype(np.float64), C) / np.maximum(cnt, 1)[..., None]
    d = np.linalg.norm(mean_c - centres[np.maximum(lab, 0)], axis=-1) / scale
    n_lab = np.maximum(max_obj, 1)
    d_mean = np.where(first, d, 0.0).sum(axis=1) / n_lab
    J_dist = -d_mean
    J_var = -np.where(first, (d - d_mean[:, None]) ** 2, 0.0).sum(axis=1) / n_lab
    last_idx = np.where(same, np.arange(K)[None, None, :], -1).max(axis=2)  # (N, K)
    poly = C[np.arange(N)[:, None], np.maximum(last_idx, 0)] - C
    plen = np.linalg.norm(poly, axis=-1)
    multi = first & (cnt >= 2) & (plen > 0)
    align = np.abs(np.einsum("nkc,nkc->nk", poly / np.maximum(plen, 1e-12)[..., None], axes[np.maximum(lab, 0)]))
    n_multi = multi.sum(axis=1)
    J_orient = np.where(n_multi > 0, np.where(multi, align, 0.0).sum(axis=1) / np.maximum(n_multi, 1), 0.0)
    J = J_dist + J_var + J_orient
    big = np.iinfo(np.int64).max
    key_rows = np.sort(np.where(first, lab, big), axis=1)
    _, key = np.unique(key_rows, axis=0, return_inverse=True) if N else (None, np.zeros(0, np.int64))
    order = np.lexsort((np.arange(N), -J, -max_obj))
    return Ranking(order, max_obj.astype(np.int64), J, J_dist, J_var, J_orient, lab.astype(np.int64), key.reshape(-1).astype(np.int64))

"""From convolution hits to grasp candidates (paper Algorithm 4, lines 11-15).

The activation ``A`` is decoded from the convolution sums inside the backends
(:func:`multicup.planner.kernels.decode`). Here the hits become TCP positions ``S_P = m l + B_min``,
orientations and cup centres ``S_C = S_O C^0 + S_P``.

Orientations that share the gripper-axis bin *and* the integer kernel give the same convolution
result at every cell and the same normal-check outcome (the check compares the contact voxels with the
shared axis), differing only in a sub-voxel rotation about the axis. They are merged into one
*orientation group*, represented by its member whose gamma is closest to the group's circular mean.
The raw per-orientation count of the paper is still reported (``counts["decoded_raw"]``, over the
hits the planner decodes: those left by its normal filters and primary-key tiers, see
``docs/algorithm.md``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from multicup.geometry.voxels import VoxelGrid
from multicup.planner.convolution import ConvHits
from multicup.planner.kernels import KernelSet
from multicup.planner.orientations import OrientationSamples
from multicup.types import Candidates


@dataclass(frozen=True)
class OrientationGroups:
    """Orientations merged by (gripper-axis bin, integer kernel).

    Attributes
    ----------
    of_orientation : (O,) int64, group of each orientation
    axis_index : (G,) int64, unique-direction index of the group's gripper axis
    kernel : (G,) int64, index into ``KernelSet.offsets``
    representative : (G,) int64, orientation index representing the group
    size : (G,) int64, orientations in the group
    """

    of_orientation: np.ndarray
    axis_index: np.ndarray
    kernel: np.ndarray
    representative: np.ndarray
    size: np.ndarray

    def __len__(self) -> int:
        return int(self.kernel.shape[0])


def group_orientations(samples: OrientationSamples, kernels: KernelSet) -> OrientationGroups:
    """Merge orientations with the same gripper-axis bin and integer kernel."""
    O = len(samples)
    if O == 0:
        z = np.zeros(0, np.int64)
        return OrientationGroups(z, z, z, z, z)
    key = samples.axis_index * max(1, kernels.n_kernels) + kernels.orientation_kernel
    uniq, of_o = np.unique(key, return_inverse=True)
    of_o = of_o.reshape(-1)
    G = len(uniq)
    cx = np.bincount(of_o, weights=np.cos(samples.gamma), minlength=G)
    sx = np.bincount(of_o, weights=np.sin(samples.gamma), minlength=G)
    mean = np.arctan2(sx, cx)
    dist = np.abs(np.angle(np.exp(1j * (samples.gamma - mean[of_o]))))
    order = np.lexsort((np.arange(O), dist, of_o))
    first = np.ones(O, bool)
    first[1:] = of_o[order][1:] != of_o[order][:-1]
    rep = order[first]
    size = np.bincount(of_o, minlength=G)
    return OrientationGroups(of_o, samples.axis_index[rep], kernels.orientation_kernel[rep], rep, size)


def _expand(kernel_of_row: np.ndarray, n_kernels: int, group_kernel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For every group, the rows of its kernel: returns (group index, row index) of the expansion."""
    order = np.argsort(kernel_of_row, kind="stable")
    counts = np.bincount(kernel_of_row, minlength=n_kernels)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    lengths = counts[group_kernel]
    total = int(lengths.sum())
    g = np.repeat(np.arange(len(group_kernel)), lengths)
    within = np.arange(total) - np.repeat(np.cumsum(lengths) - lengths, lengths)
    rows = order[starts[group_kernel][g] + within]
    return g, rows


def kernel_level(hits: ConvHits, kernels: KernelSet, grid: VoxelGrid) -> ConvHits:
    """Per-orientation hits (the dense layout) folded to one row per (kernel, cell), sorted.

    Orientations with the same integer kernel have identical hits, so this loses nothing.
    """
    if hits.per == "kernel":
        return hits.sorted()
    kern = kernels.orientation_kernel[hits.source]
    X, Y, Z = grid.shape
    key = ((kern * X + hits.cell[:, 0]) * Y + hits.cell[:, 1]) * Z + hits.cell[:, 2]
    _, first = np.unique(key, return_index=True)
    return replace(hits.take(first), source=kern[first], per="kernel").sorted()


@dataclass(frozen=True)
class CandidateIndex:
    """Candidates before materialisation: one row per (orientation group, kernel hit).

    Attributes
    ----------
    group : (N,) int64, orientation group
    row : (N,) int64, row in the kernel-level hits
    """

    group: np.ndarray
    row: np.ndarray

    def __len__(self) -> int:
        return int(self.group.shape[0])

    def take(self, mask: np.ndarray) -> "CandidateIndex":
        return CandidateIndex(self.group[mask], self.row[mask])


def contact_voxels(hits: ConvHits, kernels: KernelSet, grid: VoxelGrid) -> np.ndarray:
    """Occupied-voxel id under each cup of each kernel-level hit: (n_hits, K) int64, -1 if inactive.

    Read from ``hits.contacts`` when the backend filled it in (sparse), else gathered from the grid."""
    if hits.contacts is not None:
        return hits.contacts
    vid = grid.id_grid
    cup_cells = hits.cell[:, None, :] + kernels.offsets[hits.source]
    inside = np.all((cup_cells >= 0) & (cup_cells < np.array(grid.shape)), axis=-1)
    cc = np.where(inside[..., None], cup_cells, 0)
    return np.where(hits.active & inside, vid[cc[..., 0], cc[..., 1], cc[..., 2]], -1)


def axis_bit_rows(table: np.ndarray) -> np.ndarray:
    """Pack a boolean (R, A) table along A into (R, ceil(A / 64)) uint64 bitsets (bit a of word a // 64)."""
    R, A = table.shape
    W = max(1, -(-A // 64))
    padded = np.zeros((R, W * 64), bool)
    padded[:, :A] = table
    return np.packbits(padded, axis=1, bitorder="little").view(np.uint64).reshape(R, W)


def normal_prefilter(
    hits: ConvHits, contacts: np.ndarray, groups: OrientationGroups, group_axis_slot: np.ndarray, table: np.ndarray
) -> np.ndarray:
    """Rows of kernel-level hits that pass the voxel normal check for at least one group of their kernel.

    The voxel normal check (:func:`multicup.planner.checks.voxel_normal_check`) of candidate
    (group ``g``, row ``r``) passes when ``table[contacts[r, k], slot[g]]`` holds for every active cup
    ``k``. Here the check runs once per row on bitsets over all axis slots (the AND over cups of the
    contact voxels' rows of ``table``), against the bitset of the slots the row's kernel is used with,
    so that rows no group can accept are dropped before the expansion into candidates. The final check
    per candidate is unchanged; this only skips work (tested for equality).

    Parameters
    ----------
    contacts : (N, K) int, occupied-voxel id per cup, -1 inactive
    group_axis_slot : (G,) int, column of ``table`` of each group's gripper axis
    table : (P_occ + 1, A) bool, voxel normal within eps1 of axis slot; the last row (inactive) all True

    Returns
    -------
    (N,) bool
    """
    if len(hits) == 0:
        return np.zeros(0, bool)
    n_vox = table.shape[0] - 1
    bits = axis_bit_rows(table)
    ids = np.where(contacts >= 0, contacts, n_vox)
    used = np.zeros((int(hits.source.max()) + 1, table.shape[1]), bool)
    sel = groups.kernel <= hits.source.max()
    used[groups.kernel[sel], group_axis_slot[sel]] = True
    # start from the slots each row's kernel is used with, AND in one cup at a time, and keep
    # working only on the rows that still have a slot left (most rows drop out at the first cups)
    alive = np.arange(len(hits))
    rb = np.take(axis_bit_rows(used), hits.source, axis=0)
    for k in range(ids.shape[1]):
        rb &= np.take(bits, np.take(ids[:, k], alive), axis=0)
        still = rb.any(axis=1)
        alive, rb = alive[still], rb[still]
    keep = np.zeros(len(hits), bool)
    keep[alive] = True
    return keep


def kernel_voxel_ok(n_kernels: int, groups: OrientationGroups, group_axis_slot: np.ndarray, table: np.ndarray) -> np.ndarray:
    """(n_kernels, P_occ) bool: occupied voxel ``v`` faces at least one gripper axis kernel ``u`` is used
    with (``table[v, slot]`` for some group of ``u``). A cup on a voxel that is False here fails the
    voxel normal check of every candidate of that kernel."""
    n_vox = table.shape[0] - 1
    out = np.zeros((n_kernels, n_vox), bool)
    if len(groups) == 0 or n_vox == 0:
        return out
    order = np.argsort(groups.kernel, kind="stable")
    kern = groups.kernel[order]
    packed = np.packbits(np.ascontiguousarray(table[:n_vox].T), axis=1)  # (A, ceil(P_occ / 8)) uint8
    cols = packed[group_axis_slot[order]]  # (G, .) grouped by kernel
    starts = np.flatnonzero(np.r_[True, kern[1:] != kern[:-1]])
    merged = np.bitwise_or.reduceat(cols, starts, axis=0)  # (bitwise on packed bytes: far faster than bool)
    out[kern[starts]] = np.unpackbits(merged, axis=1, count=n_vox).view(bool)
    return out


def expand_candidates(hits: ConvHits, kernels: KernelSet, groups: OrientationGroups) -> tuple[CandidateIndex, int]:
    """Algorithm 4's candidate list, one row per (orientation group, hit of the group's kernel).

    Parameters
    ----------
    hits : kernel-level ConvHits (see :func:`kernel_level`)

    Returns
    -------
    index : CandidateIndex
    n_raw : int, the number of per-orientation candidates the paper's decode would list
    """
    if len(hits) == 0 or len(groups) == 0:
        z = np.zeros(0, np.int64)
        return CandidateIndex(z, z), 0
    per_kernel = np.bincount(hits.source, minlength=kernels.n_kernels)
    n_raw = int(per_kernel[kernels.orientation_kernel].sum())
    g, rows = _expand(hits.source, kernels.n_kernels, groups.kernel)
    return CandidateIndex(g.astype(np.int64), rows.astype(np.int64)), n_raw


def materialize(
    index: CandidateIndex,
    hits: ConvHits,
    contacts: np.ndarray,
    samples: OrientationSamples,
    groups: OrientationGroups,
    grid: VoxelGrid,
    cups: np.ndarray,
) -> Candidates:
    """TCP positions ``m l + B_min``, group rotations and cup centres of indexed candidates."""
    g, rows = index.group, index.row
    R = samples.rotations[groups.representative[g]]
    positions = grid.corner(hits.cell[rows])
    centres = positions[:, None, :] + np.einsum("nij,kj->nki", R, cups)
    return Candidates(positions, R, centres, hits.active[rows], contacts[rows], g)

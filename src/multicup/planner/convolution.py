"""The 3D convolution of the voxel grid with the encoded kernels (paper Sec. 5.6, Eq. 8), two backends.

Both return the convolution sum ``Res[n, m] = sum_k code_k V[m + off_nk]`` only at TCP cells ``m`` of the
grid where at least two cups touch an occupied voxel (``sum(A) >= 2``, Algorithm 4), as
:class:`ConvHits`. ``V`` is zero outside the grid, and ``m`` ranges over the grid (the 'same' output of
a zero-padded convolution).

* :func:`dense_convolution` is the literal reference: ``torch.nn.functional.conv3d`` of ``V`` with the
  (O, S, S, S) kernels, chunked over orientations so that memory stays bounded, on CPU or CUDA.
* :func:`sparse_convolution` (default) computes the same sums only where they can be non-zero: each
  kernel has K non-zero cells, so it gathers the occupied voxels at the K cup offsets, once per
  distinct integer kernel (many orientations round to the same kernel).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numpy as np

from multicup.errors import ConfigError
from multicup.geometry.voxels import VoxelGrid
from multicup.planner.kernels import KernelSet, decode, dense_kernels

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ConvHits:
    """Convolution results with at least two active cups.

    Attributes
    ----------
    source : (N,) int64
        Kernel index (sparse: into ``KernelSet.offsets``) or orientation index (dense), see ``per``.
    cell : (N, 3) int64
        TCP cell ``m`` in the grid.
    res : (N,) float64
        The convolution sum at that cell.
    active : (N, K) bool
        Decoded activation ``A``.
    per : "kernel" | "orientation"
    contacts : (N, K) int64 or None
        Occupied-voxel id (:attr:`VoxelGrid.id_grid`) under each active cup, -1 under inactive ones; the
        sparse backend fills it in as it gathers the activation (the dense one leaves it ``None``).
    """

    source: np.ndarray
    cell: np.ndarray
    res: np.ndarray
    active: np.ndarray
    per: str
    contacts: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.source.shape[0])

    def take(self, idx: np.ndarray) -> "ConvHits":
        """The rows ``idx`` (an index array or a boolean mask), in that order."""
        c = None if self.contacts is None else self.contacts[idx]
        return ConvHits(self.source[idx], self.cell[idx], self.res[idx], self.active[idx], self.per, c)

    def per_orientation(self, kernels: KernelSet) -> "ConvHits":
        """Expand kernel-level hits to one row per orientation (the dense layout), sorted."""
        if self.per == "orientation":
            return self.sorted()
        order = np.argsort(self.source, kind="stable")
        src = self.source[order]
        starts = np.searchsorted(src, np.arange(kernels.n_kernels), side="left")
        ends = np.searchsorted(src, np.arange(kernels.n_kernels), side="right")
        counts = ends - starts
        ok = kernels.orientation_kernel
        n_rows = counts[ok]
        rows = np.concatenate([np.arange(starts[u], ends[u]) for u in ok]) if len(ok) else np.zeros(0, np.int64)
        rows = order[rows.astype(np.int64)]
        orient = np.repeat(np.arange(len(ok)), n_rows)
        return replace(self.take(rows), source=orient, per="orientation").sorted()

    def sort_key(self) -> np.ndarray:
        """(N,) int64 whose ascending order is the lexicographic order of (source, cell x, y, z)."""
        if len(self) == 0:
            return np.zeros(0, np.int64)
        X, Y, Z = (int(v) + 1 for v in self.cell.max(axis=0))
        return ((self.source * X + self.cell[:, 0]) * Y + self.cell[:, 1]) * Z + self.cell[:, 2]

    def sorted(self) -> "ConvHits":
        """Rows sorted by (source, cell) (one int64 key: several times faster than a 4-key lexsort)."""
        return self.take(np.argsort(self.sort_key(), kind="stable"))


def _padded_ids(grid: VoxelGrid, pad: int) -> tuple[np.ndarray, tuple[int, int, int]]:
    """The grid's occupied-voxel ids (:attr:`VoxelGrid.id_grid`, -1 = empty) inside an empty border of
    ``pad`` cells, flattened; and the padded shape."""
    X, Y, Z = grid.shape
    shape = (X + 2 * pad, Y + 2 * pad, Z + 2 * pad)
    Ip = np.full(shape, -1, dtype=np.int32)
    Ip[pad : pad + X, pad : pad + Y, pad : pad + Z] = grid.id_grid
    return Ip.reshape(-1), shape


def sparse_convolution(grid: VoxelGrid, kernels: KernelSet, voxel_ok: np.ndarray | None = None) -> ConvHits:
    """Eq. 8 evaluated only at cells where at least two cups touch occupied voxels.

    A TCP cell ``m`` of kernel ``u`` is a hit when its first two active cups ``a < b`` both touch
    occupied voxels: ``p = m + off_ua`` and ``p + (off_ub - off_ua)`` are occupied. So, for every distinct
    cup-pair difference ``d`` the occupied voxels ``p`` with ``p + d`` occupied are listed once; each
    (kernel, cup pair) then emits its list as TCP cells ``m = p - off_ua``, whose full activation is
    gathered from the K cup offsets; a cell is kept only from the pair that is its first two active
    cups, so each hit appears exactly once. The work grows with the number of hits, not with the
    number of (kernel, cell) pairs.

    ``voxel_ok`` (U, P_occ) bool, optional (the planner's :func:`multicup.planner.decode.kernel_voxel_ok`),
    drops, before their activation is gathered, the cells whose first two active cups touch a voxel
    that is False for the kernel: those cells can never pass the normal check, so the planner's
    result is unchanged, but the hits are then no longer the full Eq. 8 output (the literal-equality
    tests call it without).

    Returns
    -------
    ConvHits with ``per == "kernel"``
    """
    K = kernels.offsets.shape[1]
    occ = grid.occupied_indices()
    empty = ConvHits(np.zeros(0, np.int64), np.zeros((0, 3), np.int64), np.zeros(0), np.zeros((0, K), bool), "kernel",
                     np.zeros((0, K), np.int64))
    if kernels.n_kernels == 0 or len(occ) < 2:
        return empty
    pad = 2 * kernels.half + 1  # p + off_k - off_a stays inside the padded grid
    Ip, pshape = _padded_ids(grid, pad)
    Vp = Ip >= 0
    strides = np.array([pshape[1] * pshape[2], pshape[2], 1], dtype=np.int64)
    occ_lin = (occ + pad) @ strides  # (P,)
    off_lin = kernels.offsets @ strides  # (U, K)
    pa, pb = np.triu_indices(K, k=1)  # cup pairs a < b
    diff = off_lin[:, pb] - off_lin[:, pa]  # (U, n_pairs)
    d_uniq, d_inv = np.unique(diff, return_inverse=True)
    d_inv = d_inv.reshape(diff.shape)
    # For every distinct difference: the occupied voxels p whose partner p + d is occupied.
    partner = Vp[occ_lin[None, :] + d_uniq[:, None]]  # (n_d, P) bool
    d_of, p_of = np.divmod(np.flatnonzero(partner), partner.shape[1])  # sorted by d (np.nonzero's order, ~3x faster)
    counts = np.bincount(d_of, minlength=len(d_uniq))
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    # Expand every (kernel, pair) into its list of p.
    lengths = counts[d_inv].ravel()  # (U * n_pairs,)
    total = int(lengths.sum())
    if total == 0:
        return empty
    owner = np.repeat(np.arange(lengths.size), lengths)
    first = np.repeat(np.cumsum(lengths) - lengths, lengths)
    within = np.arange(total) - first
    p_idx = p_of[starts[d_inv.ravel()][owner] + within]
    u_idx = owner // len(pa)
    pair = owner % len(pa)
    a, b = pa[pair], pb[pair]
    if voxel_ok is not None:
        # the partner voxel of every listed p, once per difference, then the kernel's verdict on both
        q_of = Ip[occ_lin[p_of] + d_uniq[d_of]].astype(np.int64)
        q_idx = q_of[starts[d_inv.ravel()][owner] + within]
        n_vox = voxel_ok.shape[1]
        flat = voxel_ok.reshape(-1)
        good = flat[u_idx * n_vox + p_idx] & flat[u_idx * n_vox + q_idx]
        p_idx, u_idx, pair, a, b = p_idx[good], u_idx[good], pair[good], a[good], b[good]
    m_lin = occ_lin[p_idx] - off_lin[u_idx, a]
    # occupied-voxel id under every cup: the activation and the contacts in one gather
    # keep the cell only from its first two active cups (a, b): no other active cup below b
    bits = np.zeros(len(m_lin), np.int64)
    ids = np.empty((len(m_lin), K), np.int32)
    for k in range(K):
        ids[:, k] = Ip[m_lin + off_lin[u_idx, k]]
        bits |= (ids[:, k] >= 0).astype(np.int64) << k
    before_b = ((np.int64(1) << pb) - 1) & ~(np.int64(1) << pa)  # per pair: cups < b other than a
    keep = (bits & before_b[pair]) == 0
    # and only TCP cells inside the grid (the padded border holds none)
    X, Y, Z = grid.shape
    inner = np.zeros(pshape, bool)
    inner[pad : pad + X, pad : pad + Y, pad : pad + Z] = True
    keep &= inner.reshape(-1)[m_lin]
    u_idx, m_lin, ids = u_idx[keep], m_lin[keep], ids[keep].astype(np.int64)
    act = ids >= 0
    cx = m_lin // strides[0]
    rem = m_lin - cx * strides[0]
    cy = rem // strides[1]
    cell = np.stack([cx, cy, rem - cy * strides[1]], axis=-1) - pad
    res = act.astype(np.float64) @ kernels.codes  # the convolution sum, accumulated in cup order
    active = decode(res, K, kernels.encoding)
    return ConvHits(u_idx.astype(np.int64), cell, res, active, "kernel", np.where(active, ids, -1))


def check_device(device: str) -> None:
    """Check that the torch ``device`` of the dense backend exists here.

    Raises
    ------
    ConfigError
        A malformed name, no CUDA (or MPS) on this machine, or a CUDA index beyond the GPUs present.
    """
    import torch

    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError, ValueError):
        raise ConfigError(f"device must be 'cpu', 'cuda', 'cuda:N' or 'mps', got {device!r}") from None
    if dev.type == "cuda":
        n = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if n == 0:
            raise ConfigError(f"device {device!r}: CUDA is not available on this machine (use device 'cpu')")
        if dev.index is not None and dev.index >= n:
            raise ConfigError(f"device {device!r}: this machine has {n} CUDA device(s), cuda:0 to cuda:{n - 1}")
    elif dev.type == "mps" and not (getattr(torch.backends, "mps", None) and torch.backends.mps.is_available()):
        raise ConfigError(f"device {device!r}: MPS is not available on this machine (use device 'cpu')")
    elif dev.type not in ("cpu", "cuda", "mps"):
        raise ConfigError(f"device must be 'cpu', 'cuda', 'cuda:N' or 'mps', got {device!r}")


def dense_convolution(
    grid: VoxelGrid,
    kernels: KernelSet,
    orientation_idx: np.ndarray | None = None,
    device: str = "cpu",
    max_chunk_cells: int = 50_000_000,
) -> ConvHits:
    """The literal reference: ``conv3d`` of ``V`` with every orientation's dense encoded kernel.

    Parameters
    ----------
    orientation_idx : (n,) int, optional
        Orientations to convolve (default all); used to benchmark a reduced set.
    device : "cpu" | "cuda" | torch device string
    max_chunk_cells : int
        Orientations per chunk are chosen so that ``n_chunk * X * Y * Z`` stays below this.

    Returns
    -------
    ConvHits with ``per == "orientation"`` (orientation indices refer to the full sample set).
    """
    import torch
    import torch.nn.functional as F

    check_device(device)
    K = kernels.offsets.shape[1]
    if orientation_idx is None:
        orientation_idx = np.arange(len(kernels.orientation_kernel))
    orientation_idx = np.asarray(orientation_idx, dtype=np.int64)
    dtype_np = np.float64 if (kernels.encoding == "decimal" or K > 24) else np.float32
    dtype_t = torch.float64 if dtype_np == np.float64 else torch.float32
    X, Y, Z = grid.shape
    V = torch.as_tensor(grid.occupancy, dtype=dtype_t, device=device)[None, None]
    n_chunk = max(1, int(max_chunk_cells // max(1, X * Y * Z)))
    h = kernels.half
    min_code = float(kernels.codes.min())
    out_src, out_cell, out_res, out_act = [], [], [], []
    for c0 in range(0, len(orientation_idx), n_chunk):
        idx = orientation_idx[c0 : c0 + n_chunk]
        Kt = torch.as_tensor(dense_kernels(kernels, idx, dtype=dtype_np), device=device)[:, None]
        with torch.no_grad():
            res = F.conv3d(V, Kt, padding=h)[0]  # (n, X, Y, Z): cross-correlation = Eq. 8
        nz = torch.nonzero(res > 0.5 * min_code, as_tuple=False)
        if nz.shape[0] == 0:
            continue
        vals = res[nz[:, 0], nz[:, 1], nz[:, 2], nz[:, 3]].double().cpu().numpy()
        nz = nz.cpu().numpy()
        act = decode(vals, K, kernels.encoding)
        keep = act.sum(axis=1) >= 2
        out_src.append(idx[nz[keep, 0]])
        out_cell.append(nz[keep, 1:].astype(np.int64))
        out_res.append(vals[keep])
        out_act.append(act[keep])
    if not out_src:
        return ConvHits(np.zeros(0, np.int64), np.zeros((0, 3), np.int64), np.zeros(0), np.zeros((0, K), bool), "orientation")
    return ConvHits(
        np.concatenate(out_src), np.concatenate(out_cell), np.concatenate(out_res), np.concatenate(out_act), "orientation"
    )

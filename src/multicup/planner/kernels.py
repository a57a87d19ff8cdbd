"""Encoded gripper kernels (paper Sec. 5.5, Algorithm 3).

For each sampled orientation ``R`` the cup centres ``C = R C^0`` (metres, relative to the TCP) fall into
the kernel cells ``floor(C / l) + h``. The kernel must hold a cup anywhere up to ``max(d_c)`` from the
TCP on either side, so its side is ``S = 2 h + 1`` with ``h = ceil(max(d_c) / l)``; the paper's
``floor(max(d_c) / l)`` side with a ``floor(max(d_c) / 2 l)`` offset would cut off cups (see
docs/algorithm.md). The TCP sits at the kernel centre ``(h, h, h)``.

Each cup's cell holds the cup's code:

* ``bitmask`` (default): cup ``i`` -> ``2^i``; the convolution sum is an integer whose bit ``i`` says
  whether cup ``i`` touches an occupied voxel; exact for up to 24 cups in float32, 52 in float64;
* ``decimal`` (the paper's): cup ``i`` (0-based) -> ``10^-(i+1)``, read back digit by digit.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numpy as np

from multicup.errors import EncodingError

Encoding = Literal["bitmask", "decimal"]

#: Largest cup count each encoding decodes exactly (float64 accumulation).
MAX_CUPS_BITMASK = 52


@dataclass(frozen=True)
class KernelSet:
    """The integer kernels of a set of orientations, with duplicates merged.

    Attributes
    ----------
    offsets : (U, K, 3) int64, cells
        Cup cell offsets from the TCP cell, ``floor(R C^0 / l)``, one row per unique kernel.
    orientation_kernel : (O,) int64
        Index of each orientation's kernel in ``offsets``.
    half : int
        ``h``: the kernel side is ``2 h + 1`` cells and the TCP is at its centre.
    codes : (K,) float64
        Cup codes of the encoding.
    encoding : "bitmask" | "decimal"
    """

    offsets: np.ndarray
    orientation_kernel: np.ndarray
    half: int
    codes: np.ndarray
    encoding: str

    @property
    def n_kernels(self) -> int:
        """``U``, the number of distinct integer kernels."""
        return int(self.offsets.shape[0])

    @property
    def side(self) -> int:
        """Kernel side ``S = 2 h + 1`` in cells."""
        return 2 * self.half + 1


def cup_codes(n_cups: int, encoding: Encoding) -> np.ndarray:
    """Codes of cups ``0 .. K-1``: ``2^i`` (bitmask) or ``10^-(i+1)`` (decimal). Validates K."""
    if encoding == "bitmask":
        if n_cups > MAX_CUPS_BITMASK:
            raise EncodingError(f"bitmask encoding decodes at most {MAX_CUPS_BITMASK} cups exactly, got {n_cups}")
        return 2.0 ** np.arange(n_cups)
    if encoding == "decimal":
        check_decimal_exact(n_cups)
        return 10.0 ** -(np.arange(n_cups) + 1.0)
    raise EncodingError(f"unknown encoding {encoding!r}: use 'bitmask' or 'decimal'")


@lru_cache(maxsize=64)
def _decimal_exact(n_cups: int) -> bool:
    # Exhaustive: every subset sum of 10^-(i+1), accumulated in float64 in ascending and descending cup
    # order (the orders a convolution may use), must decode back to that subset.
    if n_cups > 16:
        return False
    codes = 10.0 ** -(np.arange(n_cups) + 1.0)
    subsets = ((np.arange(2**n_cups)[:, None] >> np.arange(n_cups)) & 1).astype(bool)
    for order in (np.arange(n_cups), np.arange(n_cups)[::-1]):
        res = np.zeros(len(subsets))
        for i in order:
            res = res + np.where(subsets[:, i], codes[i], 0.0)
        if not np.array_equal(decode_decimal(res, n_cups), subsets):
            return False
    return True


def check_decimal_exact(n_cups: int) -> None:
    """Raise :class:`EncodingError` if the decimal encoding cannot decode ``n_cups`` cups exactly."""
    if n_cups < 1 or not _decimal_exact(int(n_cups)):
        raise EncodingError(
            f"the decimal (10^-i) cup encoding cannot decode {n_cups} cups exactly in float64 arithmetic; "
            "use the bitmask encoding"
        )


def decode_decimal(res: np.ndarray, n_cups: int) -> np.ndarray:
    """The paper's decoding ``a_i = floor(10^(i+1) Res) mod 10`` (Algorithm 4, line 7).

    ``Res`` is first rounded to the nearest multiple of ``10^-K`` so that binary floating point cannot
    push a digit down (``0.1 + 0.001`` is ``0.10099999...`` in float64).

    Parameters
    ----------
    res : (...) float, convolution sums

    Returns
    -------
    (..., K) bool
    """
    scaled = np.rint(np.asarray(res, np.float64) * 10.0**n_cups).astype(np.int64)
    powers = 10 ** (n_cups - 1 - np.arange(n_cups, dtype=np.int64))
    return ((scaled[..., None] // powers) % 10) >= 1


def decode_bitmask(res: np.ndarray, n_cups: int) -> np.ndarray:
    """Bit ``i`` of the rounded integer sum: (...) float -> (..., K) bool."""
    scaled = np.rint(np.asarray(res, np.float64)).astype(np.int64)
    return ((scaled[..., None] >> np.arange(n_cups, dtype=np.int64)) & 1).astype(bool)


def decode(res: np.ndarray, n_cups: int, encoding: Encoding) -> np.ndarray:
    """Activation ``A`` from convolution sums: (...) -> (..., K) bool."""
    if encoding == "bitmask":
        return decode_bitmask(res, n_cups)
    if encoding == "decimal":
        return decode_decimal(res, n_cups)
    raise EncodingError(f"unknown encoding {encoding!r}")


def kernel_half(cups: np.ndarray, voxel_size: float) -> int:
    """``h = ceil(max(d_c) / l)``: half-size of the kernel in cells."""
    return int(np.ceil(np.linalg.norm(cups, axis=1).max() / voxel_size - 1e-12))


def build_kernels(rotations: np.ndarray, cups: np.ndarray, voxel_size: float, encoding: Encoding = "bitmask") -> KernelSet:
    """Integer cup offsets of every orientation, with identical kernels merged.

    Parameters
    ----------
    rotations : (O, 3, 3) float, orientation samples ``S_O``
    cups : (K, 3) float, metres, cup centres ``C^0`` in the gripper frame
    voxel_size : float, metres (``l``)
    encoding : "bitmask" | "decimal"

    Returns
    -------
    KernelSet
    """
    codes = cup_codes(len(cups), encoding)
    half = kernel_half(cups, voxel_size)
    K = len(cups)
    if len(rotations) == 0:
        return KernelSet(np.zeros((0, K, 3), np.int64), np.zeros(0, np.int64), half, codes, encoding)
    centres = np.einsum("oij,kj->oki", rotations, cups)
    offsets = np.floor(centres / voxel_size).astype(np.int64)
    flat = offsets.reshape(len(offsets), -1)
    # One integer key per kernel (offsets lie in [-h, h]): a 1-D unique is much faster than rows.
    base = 2 * half + 2
    if (3 * K) * np.log2(base) < 62:
        key = (flat + half) @ (base ** np.arange(3 * K, dtype=np.int64)[::-1])
        _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
        uniq = flat[first]
    else:
        uniq, inverse = np.unique(flat, axis=0, return_inverse=True)
    return KernelSet(uniq.reshape(-1, K, 3), inverse.reshape(-1).astype(np.int64), half, codes, encoding)


def dense_kernels(kernels: KernelSet, orientation_idx: np.ndarray, dtype=np.float32) -> np.ndarray:
    """The literal Algorithm 3 kernels of some orientations: (n, S, S, S) arrays with the cup codes.

    Two cups of one orientation never share a cell when the cups are further apart than
    ``sqrt(3) l``; if they do, their codes add (and still decode correctly for bitmask and decimal).
    """
    S = kernels.side
    offs = kernels.offsets[kernels.orientation_kernel[np.asarray(orientation_idx)]] + kernels.half
    out = np.zeros((len(offs), S, S, S), dtype=dtype)
    n = np.arange(len(offs))
    for k, code in enumerate(kernels.codes):
        np.add.at(out, (n, offs[:, k, 0], offs[:, k, 1], offs[:, k, 2]), dtype(code))
    return out

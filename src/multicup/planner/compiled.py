"""Compiled (numba) kernels of the planner; each is held equal to its numpy reference in the tests.

The numpy forms stay beside the code they serve (named ``*_reference``) as the tests' reference, on
known answers, the real frames and hypothesis-drawn inputs; the library calls the compiled form only.
``cache=True``: the first call after an install compiles, later processes load the machine code.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def table_all(table: np.ndarray, ids: np.ndarray, slot: np.ndarray) -> np.ndarray:
    """``out[n] = all(table[ids[n, k], slot[n]] for k)``: (N,) bool from a (R, A) bool table, (N, K) int
    row ids and (N,) int column ids (every id within the table). One pass, stopping at the first False
    of each row; equal to the loop of fancy-indexed gathers in
    :func:`multicup.planner.checks.voxel_normal_check_reference`."""
    N, K = ids.shape
    out = np.ones(N, np.bool_)
    for n in range(N):
        a = slot[n]
        for k in range(K):
            if not table[ids[n, k], a]:
                out[n] = False
                break
    return out

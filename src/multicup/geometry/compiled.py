"""Compiled (numba) kernels of the geometry layer; each is held equal to a numpy reference in the tests.

The numpy forms stay beside the code they serve (named ``*_reference``) and are what the tests compare
against, on known answers, the real frames and hypothesis-drawn inputs; the library calls the compiled
form only. ``cache=True``: the first call after an install compiles (about a second per kernel) and
writes the machine code next to this file (or to ``NUMBA_CACHE_DIR``); later processes load it.
"""

from __future__ import annotations

import heapq

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def priority_flood(height: np.ndarray) -> np.ndarray:
    """Every basin of a height map (H, W) float64 filled to its spill level, 8-connected, draining over
    the border: the lowest height at which water at a cell could leave the map (Barnes et al.'s priority
    flood, ``O(N log N)``). Equal to grayscale reconstruction by erosion from the border (the reference,
    :func:`multicup.geometry.height_grid.fill_basins_reference`)."""
    H, W = height.shape
    out = height.copy()
    if H <= 2 or W <= 2:
        return out
    done = np.zeros((H, W), np.bool_)
    heap = [(0.0, 0)]
    heap.pop()
    for r in range(H):
        for c in range(W):
            if r == 0 or c == 0 or r == H - 1 or c == W - 1:
                done[r, c] = True
                heap.append((height[r, c], r * W + c))
    heapq.heapify(heap)
    while len(heap) > 0:
        level, k = heapq.heappop(heap)
        r, c = k // W, k % W
        for dr in range(-1, 2):
            for dc in range(-1, 2):
                rr, cc = r + dr, c + dc
                if rr < 0 or cc < 0 or rr >= H or cc >= W or done[rr, cc]:
                    continue
                done[rr, cc] = True
                v = height[rr, cc]
                if v < level:
                    v = level
                out[rr, cc] = v
                heapq.heappush(heap, (v, rr * W + cc))
    return out


@njit(cache=True, nogil=True)
def cell_sums(depth: np.ndarray, g: int, max_range_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Per g x g cell of a depth image (H, W) float metres: the sum of its valid readings (finite, > 0,
    below ``max_range_m``) and their count, both (ceil(H / g), ceil(W / g)) float64. One pass over the
    image; equal to the numpy form in :func:`multicup.geometry.height_grid.grid_cloud_reference`."""
    H, W = depth.shape
    h, w = -(-H // g), -(-W // g)
    s = np.zeros((h, w), np.float64)
    n = np.zeros((h, w), np.float64)
    for r in range(H):
        rr = r // g
        for c in range(W):
            z = depth[r, c]
            if z > 0 and z < max_range_m:  # (False for NaN)
                cc = c // g
                s[rr, cc] += z
                n[rr, cc] += 1.0
    return s, n

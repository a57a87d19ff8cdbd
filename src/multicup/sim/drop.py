"""Dropping objects into a bin: start poses above it (:func:`plan_drop`) and settling (:func:`settle`).

Frames: world z up, the bin's floor top at z = 0; positions in metres, orientations ``quaternion_xyzw``.
Everything random comes from a passed ``np.random.Generator``.
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np

from multicup.sim.bullet_client import SimClient
from multicup.sim.object_specs import ObjectSpec
from multicup.sim.world import BinSpec


def random_quaternions(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` uniformly random unit quaternions, (n, 4) float64, ``xyzw``."""
    q = rng.standard_normal((n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def plan_drop(
    rng: np.random.Generator, specs: Sequence[ObjectSpec], bin_spec: BinSpec
) -> tuple[np.ndarray, np.ndarray]:
    """Start poses above the bin: random x, y inside it (about its centre), stacked so that no two
    bounding spheres overlap.

    Each object starts with its bounding sphere above the rim, as low as the ones placed before allow;
    its centre is at least 0.75 bounding radii from the walls (or within the middle quarter of the bin).

    Returns
    -------
    positions : (N, 3) float64, world, metres
    quaternions_xyzw : (N, 4) float64
    """
    ix, iy, h = bin_spec.inner_size_m
    cx, cy = bin_spec.center_xy_m
    placed: list[tuple[float, float, float, float]] = []
    positions = np.zeros((len(specs), 3))
    for i, spec in enumerate(specs):
        r = spec.bounding_radius_m
        mx = max(ix / 2 - 0.75 * r, ix / 8)
        my = max(iy / 2 - 0.75 * r, iy / 8)
        x, y = rng.uniform(-mx, mx), rng.uniform(-my, my)
        # Heights at which this sphere would overlap an earlier one are intervals; take the lowest free
        # height above the rim (one pass over the intervals sorted by their lower end suffices).
        blocked = []
        for px, py, pz, pr in placed:
            reach2 = (r + pr + 0.002) ** 2
            d2 = (x - px) ** 2 + (y - py) ** 2
            if d2 < reach2:
                half = math.sqrt(reach2 - d2)
                blocked.append((pz - half, pz + half))
        z = h + r + 0.01
        for lo, hi in sorted(blocked):
            if lo < z < hi:
                z = hi
        placed.append((x, y, z, r))
        positions[i] = (cx + x, cy + y, z)
    return positions, random_quaternions(rng, len(specs))


def settle(
    client: SimClient,
    body_ids: Sequence[int],
    *,
    max_steps: int = 2000,
    min_steps: int = 60,
    check_every: int = 10,
    linear_speed_mps: float = 0.005,
    angular_speed_rps: float = 0.05,
    out_of_play: Callable[[np.ndarray], bool] | None = None,
) -> tuple[int, bool, list[int]]:
    """Step the simulation until every body is slower than the thresholds, or ``max_steps``.

    Parameters
    ----------
    client : SimClient
    body_ids : sequence of int
        Bodies to watch.
    max_steps, min_steps, check_every : int, keyword-only
        Step cap, steps before the first check, steps between checks.
    linear_speed_mps, angular_speed_rps : float, keyword-only
        "At rest" thresholds (m/s, rad/s) for every watched body.
    out_of_play : callable, optional, keyword-only
        ``out_of_play(position_world (3,)) -> bool``; such bodies are removed from the client at the next
        check (for example objects that fell out of the bin) and no longer watched.

    Returns
    -------
    steps : int
        Simulation steps taken (simulated time = steps x the client's time step).
    settled : bool
        False when the step cap was hit first.
    removed : list of int
        Body ids removed by ``out_of_play``.
    """
    p, cid = client.p, client.id
    watched = list(body_ids)
    removed: list[int] = []
    steps = 0
    while steps < max_steps:
        n = min(check_every, max_steps - steps)
        for _ in range(n):
            p.stepSimulation(physicsClientId=cid)
        steps += n
        if out_of_play is not None:
            for b in list(watched):
                pos, _ = p.getBasePositionAndOrientation(b, physicsClientId=cid)
                if out_of_play(np.asarray(pos)):
                    p.removeBody(b, physicsClientId=cid)
                    watched.remove(b)
                    removed.append(b)
        if steps < min_steps:
            continue
        lin = ang = 0.0
        for b in watched:
            v, w = p.getBaseVelocity(b, physicsClientId=cid)
            lin = max(lin, math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2))
            ang = max(ang, math.sqrt(w[0] ** 2 + w[1] ** 2 + w[2] ** 2))
        if lin < linear_speed_mps and ang < angular_speed_rps:
            return steps, True, removed
    return steps, False, removed

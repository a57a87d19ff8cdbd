"""The shared edge machinery: ``normal_creases`` against a literal copy of the cell's former ``_creases``."""

import math

import numpy as np
import pytest

from multicup.errors import InputError
from multicup.geometry.edges import mark_pairs, neighbour_pairs, normal_creases


def _creases_before(normals: np.ndarray, crease_deg: float, step: int = 2) -> np.ndarray:
    """Literal copy of ``cell/picking.py`` ``_creases`` as of commit 027bd39."""
    cos_t = math.cos(math.radians(crease_deg))
    n = np.nan_to_num(normals, nan=0.0)
    out = ~np.isfinite(normals[..., 0])
    right = np.sum(n[:, :-step] * n[:, step:], axis=-1) < cos_t
    down = np.sum(n[:-step] * n[step:], axis=-1) < cos_t
    out[:, :-step] |= right
    out[:, step:] |= right
    out[:-step] |= down
    out[step:] |= down
    return out


def _random_normals(rng: np.random.Generator, shape: tuple[int, int], dtype) -> np.ndarray:
    # piecewise-smooth fields: a few planes plus noise, with NaN holes
    n = np.zeros(shape + (3,))
    n[..., 2] = 1.0
    for _ in range(4):
        r0, c0 = rng.integers(0, shape[0]), rng.integers(0, shape[1])
        v = rng.normal(size=3)
        n[r0 : r0 + rng.integers(1, shape[0] + 1), c0 : c0 + rng.integers(1, shape[1] + 1)] = v
    n += rng.normal(scale=0.2, size=n.shape)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    n[rng.random(shape) < 0.05] = np.nan
    n[rng.random(shape) < 0.02, 1] = np.nan  # a NaN in another component only
    return n.astype(dtype)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("step", [1, 2, 3])
@pytest.mark.parametrize("angle", [5.0, 25.0, 30.0, 89.0, 120.0])
def test_normal_creases_equals_the_former_cell_rule(dtype, step, angle):
    rng = np.random.default_rng(step * 1000 + int(angle))
    for shape in ((40, 57), (3, 2), (1, 9)):
        n = _random_normals(rng, shape, dtype)
        np.testing.assert_array_equal(normal_creases(n, angle, step=step), _creases_before(n, angle, step))


def test_normal_creases_shape_and_known_answer():
    n = np.zeros((5, 6, 3), np.float32)
    n[..., 2] = 1.0
    assert not normal_creases(n, 10.0).any()
    n[:, 3:] = [0.0, 1.0, 0.0]  # a 90 deg fold between columns 2 and 3
    out = normal_creases(n, 10.0)
    assert out.shape == (5, 6) and out.dtype == bool
    assert out[:, 2:4].all() and not out[:, [0, 1, 4, 5]].any()
    n[0, 0] = np.nan
    assert normal_creases(n, 10.0)[0, :2].all()


def test_normal_creases_rejects_bad_input():
    with pytest.raises(InputError, match="normals"):
        normal_creases(np.zeros((4, 4)), 10.0)
    with pytest.raises(InputError, match="step"):
        normal_creases(np.zeros((4, 4, 3)), 10.0, step=0)


def test_neighbour_pairs_and_mark_pairs():
    img = np.arange(12).reshape(3, 4)
    pairs = list(neighbour_pairs(img.shape, step=2))
    assert [axis for axis, _, _ in pairs] == [0, 1]
    assert list(neighbour_pairs((2, 4), step=2)) == pairs[1:]  # 2 rows: no pair 2 apart
    edges = np.zeros((3, 4), bool)
    for axis, a, b in neighbour_pairs(img.shape, step=1):
        assert img[a].shape == img[b].shape
        assert np.all(img[b] - img[a] == (4 if axis == 0 else 1))
        mark_pairs(edges, (img[a] == 5) & (axis == 1), a, b)
    assert edges.sum() == 2 and edges[1, 1] and edges[1, 2]


# --- the callers keep their own rules: random inputs against literal copies of the code before --------


def _segment_edges_before(p, n, fx, fy, params):
    """The edge image of ``affordance/analytic.py`` ``segment_from_depth`` as of commit 027bd39 (literal)."""
    from scipy import ndimage

    z = p[..., 2]
    edge = ~(np.isfinite(p).all(axis=-1) & np.isfinite(n).all(axis=-1))
    slope = math.tan(math.radians(params.jump_slope_deg))
    cos_crease = np.float32(math.cos(math.radians(params.crease_angle_deg)))
    k = params.normal_step
    creases = np.zeros_like(edge)
    with np.errstate(invalid="ignore"):
        for axis, focal in ((0, fy), (1, fx)):
            a = [slice(None)] * 2
            b = [slice(None)] * 2
            a[axis], b[axis] = slice(None, -1), slice(1, None)
            za, zb = z[tuple(a)], z[tuple(b)]
            allowed = np.float32(params.depth_jump) + np.float32(slope / focal) * np.fmin(za, zb)
            jump = ~(np.abs(zb - za) <= allowed)
            edge[tuple(a)] |= jump
            edge[tuple(b)] |= jump
            if p.shape[axis] > k:
                a[axis], b[axis] = slice(None, -k), slice(k, None)
                cos = np.einsum("hwc,hwc->hw", n[tuple(a)], n[tuple(b)])
                crease = ~(cos >= cos_crease)
                creases[tuple(a)] |= crease
                creases[tuple(b)] |= crease
    band = params.normal_window // 2 + params.normal_step + 1
    near_jump = ndimage.binary_dilation(edge, iterations=band)
    edge |= creases & ~near_jump
    labels, _ = ndimage.label(~edge)
    return labels.astype(np.int32, copy=False)


def _random_cloud(rng, shape):
    z = 0.5 + 0.02 * rng.random(shape)
    z[rng.random(shape) < 0.1] += 0.05  # steps
    z[rng.random(shape) < 0.03] = np.nan
    v, u = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float64)
    p = np.stack([(u - shape[1] / 2) * z / 300.0, (v - shape[0] / 2) * z / 300.0, z], axis=-1)
    return p.astype(np.float32), _random_normals(rng, shape, np.float32)


@pytest.mark.parametrize("shape", [(30, 41), (1, 12), (12, 1), (2, 2), (3, 5)])
@pytest.mark.parametrize("normal_step", [1, 2, 3])
def test_segment_from_depth_unchanged(shape, normal_step):
    from multicup.affordance.params import AnalyticParams
    from multicup.affordance.segmentation import segment_from_depth
    from multicup.geometry.camera import Intrinsics

    rng = np.random.default_rng(normal_step * 100 + shape[0])
    p, n = _random_cloud(rng, shape)
    K = Intrinsics(300.0, 290.0, shape[1] / 2, shape[0] / 2, shape[1], shape[0])
    params = AnalyticParams(normal_step=normal_step, crease_angle_deg=20.0)
    np.testing.assert_array_equal(segment_from_depth(p, n, K, params), _segment_edges_before(p, n, 300.0, 290.0, params))


def _cluster_boundary_before(cloud_f, normals_f, surf, jump_m, crease_deg):
    """The boundary of ``planner/clustering.py`` ``cluster_affordable`` as of commit 027bd39 (literal)."""
    h, w = surf.shape
    cos_t = np.cos(np.deg2rad(crease_deg))
    boundary = np.zeros((h, w), bool)
    for axis in (0, 1):
        a = [slice(None)] * 2
        b = [slice(None)] * 2
        a[axis] = slice(0, -1)
        b[axis] = slice(1, None)
        pa, pb = cloud_f[tuple(a)], cloud_f[tuple(b)]
        na, nb = normals_f[tuple(a)], normals_f[tuple(b)]
        both = surf[tuple(a)] & surf[tuple(b)]
        with np.errstate(invalid="ignore"):
            diff = pa - pb
            gap = (diff[..., 0] ** 2 + diff[..., 1] ** 2 + diff[..., 2] ** 2) > jump_m**2
            crease = (na[..., 0] * nb[..., 0] + na[..., 1] * nb[..., 1] + na[..., 2] * nb[..., 2]) < cos_t
        cut = both & (gap | crease)
        boundary[tuple(a)] |= cut
        boundary[tuple(b)] |= cut
    return boundary


@pytest.mark.parametrize("shape", [(30, 41), (4, 25), (25, 4)])
def test_cluster_affordable_unchanged(shape):
    # (a mask whose pixels all end up unlabelled, possible in a 1-pixel-wide image, makes the function
    # fail in its centre computation, before and after this refactor; not exercised here)
    from scipy import ndimage

    from multicup.planner.clustering import cluster_affordable

    rng = np.random.default_rng(shape[0])
    p, n = _random_cloud(rng, shape)
    surf = np.isfinite(p).all(-1) & np.isfinite(n).all(-1)
    mask = surf & (rng.random(shape) < 0.7)
    got = cluster_affordable(mask, p.astype(np.float64), n.astype(np.float64), surface=surf, jump_m=0.03, crease_deg=40.0,
                             margin_px=0)
    # the label map of the former code, from the literal boundary (the rest of the function is unchanged)
    labels, _ = ndimage.label(surf & ~_cluster_boundary_before(p, n, surf, 0.03, 40.0))
    for _ in range(2):
        fill = surf & (labels == 0)
        grown = ndimage.maximum_filter(labels, size=3)
        labels[fill] = grown[fill]
    lab_m = np.where(mask, labels, 0)
    used = np.unique(lab_m[lab_m > 0])
    remap = np.zeros(labels.max() + 1, np.int32) - 1
    remap[used] = np.arange(len(used), dtype=np.int32)
    np.testing.assert_array_equal(got.label_map, np.where(lab_m > 0, remap[lab_m], -1))

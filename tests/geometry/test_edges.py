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

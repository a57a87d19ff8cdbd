import numpy as np
import pytest

from multicup.errors import EncodingError
from multicup.geometry.rotations import angle_between, direction_from_angles
from multicup.planner.kernels import build_kernels, check_decimal_exact, cup_codes, decode, dense_kernels, kernel_half
from multicup.planner.orientations import direction_bins, normal_bins, orientation_map, sample_orientations


def test_bins_cover_the_whole_azimuth_and_merge_the_pole():
    b = direction_bins(5.0)
    assert b.n_theta == 72 and b.n_phi == 19
    assert len(b.directions) == 1 + 72 * 18
    assert np.sum(b.phi == 0) == 1
    # normals facing +y and -y both land in a bin pointing their way (the paper's half range could not)
    for n in ([0, 0.5, 0.866], [0, -0.5, 0.866]):
        i = normal_bins(np.array([n]), b)[0]
        assert angle_between(b.directions[i], np.array(n) / np.linalg.norm(n)) < np.deg2rad(2.6)


def test_map_is_exactly_the_eps1_cone():
    m = orientation_map(5.0, 11.5)
    ang = np.degrees(np.arccos(np.clip(m.bins.directions @ m.bins.directions.T, -1, 1)))
    assert np.array_equal(m.feasible, ang < 11.5)


def test_samples_stay_within_eps1_of_an_entry_normal():
    rng = np.random.default_rng(0)
    n = direction_from_angles(rng.uniform(-np.pi, np.pi, 500), rng.uniform(0, 0.5, 500))
    S = sample_orientations(n, 5.0, 11.5, 0.1)
    entries = direction_bins(5.0).directions[S.entry_bins]
    axes = S.rotations[:, :, 2]
    best = np.degrees(np.arccos(np.clip(axes @ entries.T, -1, 1))).min(axis=1)
    assert len(S) > 0 and best.max() < 11.5
    assert len(np.unique(S.gamma)) == 72


def test_decimal_encoding_refuses_what_it_cannot_decode():
    check_decimal_exact(4)
    with pytest.raises(EncodingError, match="cannot decode 17 cups"):
        cup_codes(17, "decimal")
    with pytest.raises(EncodingError, match="bitmask"):
        cup_codes(53, "bitmask")


@pytest.mark.parametrize("enc", ["bitmask", "decimal"])
@pytest.mark.parametrize("K", [2, 3, 4, 8])
def test_every_subset_decodes(enc, K):
    codes = cup_codes(K, enc)
    subsets = ((np.arange(2**K)[:, None] >> np.arange(K)) & 1).astype(bool)
    res = subsets.astype(float) @ codes
    assert np.array_equal(decode(res, K, enc), subsets)


def test_kernel_spans_the_farthest_cup():
    cups = np.array([[0.025, 0, 0], [-0.025, 0, 0]])
    assert kernel_half(cups, 0.005) == 5
    th = np.linspace(-np.pi, np.pi, 73)
    R = np.stack([np.array([[np.cos(t), -np.sin(t), 0], [np.sin(t), np.cos(t), 0], [0, 0, 1]]) for t in th])
    ks = build_kernels(R, cups, 0.005, "bitmask")
    dk = dense_kernels(ks, np.arange(len(R)))
    assert dk.shape == (73, 11, 11, 11)
    # every kernel holds both codes, so no cup fell outside
    assert np.allclose(dk.reshape(73, -1).sum(axis=1), 3.0)
    assert ks.n_kernels < len(R)  # orientations that round alike share one kernel


def test_map_rows_are_the_rows_of_the_whole_table():
    m = orientation_map(5.0, 11.5)
    rows = np.array([0, 5, 700, 1296, 5])
    assert np.array_equal(m.rows(rows), m.feasible[rows])
    assert m.rows(np.zeros(0, np.int64)).shape == (0, len(m.bins.directions))

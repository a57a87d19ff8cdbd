"""``read_instances``: instance label images (PNG 8/16-bit or palette, integer .npy), checked."""

import numpy as np
import pytest
from PIL import Image

from multicup.datasets.files import read_instances
from multicup.errors import InputError


def _lab():
    lab = np.zeros((6, 8), np.uint16)
    lab[1:3, 1:4] = 3
    lab[4:, 5:] = 700
    return lab


def test_png_8_and_16_bit_and_palette(tmp_path):
    lab = _lab()
    Image.fromarray(lab).save(tmp_path / "16.png")
    small = np.where(lab == 700, 9, lab).astype(np.uint8)
    Image.fromarray(small).save(tmp_path / "8.png")
    Image.fromarray(small).convert("P").save(tmp_path / "p.png")
    got16 = read_instances(tmp_path / "16.png", (6, 8))
    assert got16.dtype == np.int64 and np.array_equal(got16, lab)
    assert np.array_equal(read_instances(tmp_path / "8.png", (6, 8)), small)
    assert set(np.unique(read_instances(tmp_path / "p.png", (6, 8)))) == {0, 3, 9}


def test_npy_integer(tmp_path):
    np.save(tmp_path / "l.npy", _lab().astype(np.int32))
    assert np.array_equal(read_instances(tmp_path / "l.npy", (6, 8)), _lab())


@pytest.mark.parametrize(
    "arr, words",
    [
        (np.zeros((6, 8), np.float64), "integer labels"),
        (np.zeros((6, 8), bool), "integer labels"),
        (np.full((6, 8), -1, np.int32), "negative"),
        (np.zeros((6, 9), np.int32), "6x9, the depth is 6x8"),
        (np.zeros((2, 6, 8), np.int32), "single-channel"),
    ],
)
def test_bad_arrays(tmp_path, arr, words):
    np.save(tmp_path / "b.npy", arr)
    with pytest.raises(InputError, match=words):
        read_instances(tmp_path / "b.npy", (6, 8))


def test_bad_files(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_instances(tmp_path / "none.png", (6, 8))
    (tmp_path / "x.png").write_bytes(b"not a png")
    with pytest.raises(InputError, match="cannot read instances"):
        read_instances(tmp_path / "x.png", (6, 8))
    Image.fromarray(np.zeros((6, 8, 3), np.uint8)).save(tmp_path / "rgb.png")
    with pytest.raises(InputError, match="single-channel"):
        read_instances(tmp_path / "rgb.png", (6, 8))
    with pytest.raises(InputError, match="unsupported"):
        read_instances(tmp_path / "x.tif", (6, 8)) if (tmp_path / "x.tif").write_bytes(b"") is not None else None

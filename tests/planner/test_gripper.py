import numpy as np
import pytest

from multicup.errors import ConfigError
from multicup.gripper import bundled_grippers, gripper_from_dict, load_gripper


def test_every_bundled_gripper_loads():
    names = bundled_grippers()
    assert {"two-cup", "four-cup"} <= set(names)
    for name in names:
        g = load_gripper(name)
        assert g.n_cups >= 2 and g.cup_radius_m > 0


def test_bundled_dimensions():
    two, four = load_gripper("two-cup"), load_gripper("four-cup")
    np.testing.assert_allclose(two.cup_distances, [0.025, 0.025])
    np.testing.assert_allclose(four.cup_distances, [0.025 * np.sqrt(2)] * 4)
    assert two.symmetry_order(5.0) == 2 and four.symmetry_order(5.0) == 4


GOOD = {"name": "x", "cup_radius_m": 0.01, "cups_m": [[0.02, 0, 0], [-0.02, 0, 0]]}


@pytest.mark.parametrize(
    "change, words",
    [
        ({"cups_m": [[0.02, 0, 0]]}, "at least 2 cups"),
        ({"cups_m": [[0.02, 0, 0.01], [-0.02, 0, 0]]}, "coplanar"),
        ({"cups_m": [[0.02, 0, 0], [0.02, 0, 0]]}, "duplicates"),
        ({"cup_radius_m": 0.0}, "cup_radius_m must be > 0"),
        ({"cup_radius_m": -1.0}, "cup_radius_m must be > 0"),
        ({"cup_radus_m": 0.01}, "cup_radus_m"),
    ],
)
def test_bad_gripper_is_rejected_with_a_clear_message(change, words):
    data = dict(GOOD, **change)
    with pytest.raises(ConfigError, match=words):
        gripper_from_dict(data)


def test_bad_yaml_file(tmp_path):
    f = tmp_path / "g.yaml"
    f.write_text("name: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_gripper(f)
    with pytest.raises(ConfigError, match="unknown gripper"):
        load_gripper("seven-cup")
    with pytest.raises(ConfigError, match="cannot read"):
        load_gripper(tmp_path / "missing.yaml")

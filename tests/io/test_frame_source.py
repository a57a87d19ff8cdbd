"""Frames in: a FrameSource names the files, load_frame reads them, and plan.json's inputs read them again."""

from __future__ import annotations

import numpy as np
import pytest

from multicup.errors import InputError
from multicup.io.frame_source import FrameSource, load_frame, read_observation
from tests.conftest import write_frame_files


def test_load_frame_reads_the_files_and_records_them(tmp_path):
    d = write_frame_files(tmp_path)
    src = FrameSource(depth=str(d / "depth.npy"), intrinsics=str(d / "K.txt"), camera_pose=str(d / "pose.txt"),
                      affordance=str(d / "aff.npy"))
    frame = load_frame(src)
    obs = frame.observation
    assert np.array_equal(obs.depth, np.load(d / "depth.npy"))
    assert np.allclose(obs.intrinsics.matrix, np.loadtxt(d / "K.txt"))
    assert np.allclose(obs.T_world_camera, np.loadtxt(d / "pose.txt"))
    assert np.allclose(frame.maps.affordance, np.load(d / "aff.npy"))
    rec = frame.inputs.to_dict()
    assert list(rec) == ["depth", "depth_sha256", "intrinsics", "depth_scale", "camera_pose", "intrinsics_matrix",
                         "image_size", "affordance", "weights", "mask", "background"]
    assert rec["depth"] == str((d / "depth.npy").resolve()) and rec["image_size"] == [obs.intrinsics.width, obs.intrinsics.height]
    again = FrameSource.from_record(rec)
    assert again == frame.inputs.source  # the record names the same (absolute) files
    assert np.array_equal(load_frame(again).observation.depth, obs.depth)


def test_a_16_bit_depth_needs_its_scale_and_the_record_keeps_it(tmp_path):
    d = write_frame_files(tmp_path)
    with pytest.raises(InputError, match="depth scale"):
        read_observation(FrameSource(depth=str(d / "depth.png"), intrinsics=str(d / "K.txt")))
    obs, rec = read_observation(FrameSource(depth=str(d / "depth.png"), intrinsics=str(d / "K.txt"), depth_scale=1e-4))
    assert rec.depth_scale == 1e-4
    assert np.abs(obs.depth - np.load(d / "depth.npy")).max() <= 0.5e-4 + 1e-7


def test_a_changed_or_missing_file_is_refused_when_read_again(tmp_path):
    d = write_frame_files(tmp_path)
    rec = load_frame(FrameSource(depth=str(d / "depth.npy"), intrinsics=str(d / "K.txt"),
                                 affordance=str(d / "aff.npy"))).inputs.to_dict()
    np.save(d / "depth.npy", np.load(d / "depth.npy") + 0.01)
    with pytest.raises(InputError, match="has changed since"):
        FrameSource.from_record(rec, d / "plan.json")
    (d / "K.txt").unlink()
    with pytest.raises(InputError, match="records the intrinsics .* which no longer exists"):
        FrameSource.from_record(rec, d / "plan.json")


@pytest.mark.parametrize("kwargs, msg", [
    ({"depth": "d.npy"}, "give intrinsics"),
    ({}, "give depth and intrinsics"),
    ({"bag": "b.bag", "depth": "d.npy", "depth_topic": "/d", "info_topic": "/i"}, "drop depth"),
    ({"bag": "b.bag", "depth_topic": "/d"}, "bag needs info_topic"),
    ({"bag": "b.bag", "depth_topic": "/d", "info_topic": "/i", "index": 1, "stamp": 2.0}, "not both"),
    ({"depth": "d.npy", "intrinsics": "K.txt", "index": 3}, "index is for a bag"),
    ({"depth": "d.npy", "intrinsics": "K.txt", "affordance": "analytic", "weights": "w.pt"}, "weights apply"),
    ({"depth": 3, "intrinsics": "K.txt"}, "depth must be a path"),
])
def test_a_bad_source_names_the_field(kwargs, msg):
    with pytest.raises(InputError, match=msg):
        FrameSource(**kwargs)


def test_a_missing_affordance_file_fails_before_the_network(tmp_path):
    d = write_frame_files(tmp_path)
    with pytest.raises(InputError, match="affordance file not found"):
        load_frame(FrameSource(depth=str(d / "depth.npy"), intrinsics=str(d / "K.txt"), affordance=str(d / "no.npy")))

"""ROS bags as input (issue 19): bags written here with rosbags (the ``ros`` extra), read by
:mod:`multicup.datasets.rosbag` and by ``multicup plan --bag``."""

import json

import numpy as np
import pytest

pytest.importorskip("rosbags", reason="the ros extra (rosbags) is not installed: pip install -e '.[ros]'")

from rosbags.rosbag2 import StoragePlugin, Writer  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from multicup.cli import main  # noqa: E402
from multicup.datasets.rosbag import bag_topics, read_bag_frame  # noqa: E402
from multicup.errors import InputError  # noqa: E402
from tests.conftest import write_frame_files  # noqa: E402

# every case here: no child process outlives it (tests/conftest.py no_process_left)
pytestmark = pytest.mark.usefixtures("no_process_left")

TS = get_typestore(Stores.ROS2_HUMBLE)
Image = TS.types["sensor_msgs/msg/Image"]
CameraInfo = TS.types["sensor_msgs/msg/CameraInfo"]
Header = TS.types["std_msgs/msg/Header"]
Time = TS.types["builtin_interfaces/msg/Time"]
RegionOfInterest = TS.types["sensor_msgs/msg/RegionOfInterest"]
String = TS.types["std_msgs/msg/String"]

DEPTH, INFO = "/camera/depth/image_rect_raw", "/camera/depth/camera_info"
T0 = 1_700_000_000


def _header(sec, nsec=0, frame="camera_depth_optical_frame"):
    return Header(stamp=Time(sec=sec, nanosec=nsec), frame_id=frame)


def depth_msg(depth_m: np.ndarray, sec: int, encoding="16UC1", pad=0):
    """A sensor_msgs/Image of ``depth_m`` (metres) in ``encoding``; ``pad`` bytes of padding per row."""
    H, W = depth_m.shape
    if encoding == "16UC1":
        arr = np.rint(depth_m * 1000).astype("<u2")
    elif encoding == "32FC1":
        arr = depth_m.astype("<f4")
    else:  # e.g. rgb8: three bytes per pixel
        arr = np.zeros((H, W, 3), np.uint8)
    rows = arr.reshape(H, -1).view(np.uint8)
    rows = np.concatenate([rows, np.zeros((H, pad), np.uint8)], axis=1)
    return Image(header=_header(sec), height=H, width=W, encoding=encoding, is_bigendian=0, step=rows.shape[1],
                 data=rows.ravel())


def info_msg(K: np.ndarray, W: int, H: int, sec: int):
    return CameraInfo(header=_header(sec), height=H, width=W, distortion_model="plumb_bob", d=np.zeros(5),
                      k=np.asarray(K, float).ravel(), r=np.eye(3).ravel(),
                      p=np.hstack([K, np.zeros((3, 1))]).ravel(), binning_x=0, binning_y=0,
                      roi=RegionOfInterest(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))


def write_bag(path, depths, K, *, encoding="16UC1", info=True, storage=StoragePlugin.SQLITE3, pad=0, extra=False):
    """A ROS 2 bag with one depth image per entry of ``depths`` (1 s apart) and one CameraInfo each."""
    H, W = depths[0].shape
    with Writer(path, version=9, storage_plugin=storage) as w:
        dc = w.add_connection(DEPTH, Image.__msgtype__, typestore=TS)
        ic = w.add_connection(INFO, CameraInfo.__msgtype__, typestore=TS) if info else None
        sc = w.add_connection("/chatter", String.__msgtype__, typestore=TS) if extra else None
        for i, d in enumerate(depths):
            t_ns = (T0 + i) * 1_000_000_000
            w.write(dc, t_ns, TS.serialize_cdr(depth_msg(d, T0 + i, encoding, pad), Image.__msgtype__))
            if ic is not None:
                w.write(ic, t_ns + 1000, TS.serialize_cdr(info_msg(K, W, H, T0 + i), CameraInfo.__msgtype__))
            if sc is not None:
                w.write(sc, t_ns + 2000, TS.serialize_cdr(String(data="hi"), String.__msgtype__))
    return path


@pytest.fixture(scope="module")
def frame(tmp_path_factory):
    d = write_frame_files(tmp_path_factory.mktemp("frame"))
    depth = np.load(d / "depth.npy")
    K = np.loadtxt(d / "K.txt")
    far = np.where(depth > 0, depth + 0.1, 0).astype(np.float32)  # frame 1: everything 10 cm further away
    write_bag(d / "bag", [depth, far], K)
    write_bag(d / "bag_mcap", [depth], K, encoding="32FC1", storage=StoragePlugin.MCAP, pad=8)
    return d


def test_reads_a_16uc1_frame_and_its_camera_info(frame):
    depth, K = np.load(frame / "depth.npy"), np.loadtxt(frame / "K.txt")
    fr = read_bag_frame(frame / "bag", DEPTH, INFO)
    assert fr.index == 0 and fr.count == 2 and fr.encoding == "16UC1" and fr.stamp_s == T0
    np.testing.assert_allclose(fr.depth, depth, atol=5e-4)  # millimetre quantisation
    np.testing.assert_allclose(fr.intrinsics.matrix, K)
    assert fr.frame_id == "camera_depth_optical_frame"


def test_index_stamp_and_the_storage_file(frame):
    depth = np.load(frame / "depth.npy")
    last = read_bag_frame(frame / "bag", DEPTH, INFO, index=-1)
    assert last.index == 1 and float(np.median(last.depth[depth > 0] - depth[depth > 0])) == pytest.approx(0.1, abs=1e-3)
    assert read_bag_frame(frame / "bag", DEPTH, INFO, stamp=T0 + 1.01).index == 1
    db3 = next((frame / "bag").glob("*.db3"))
    assert read_bag_frame(db3, DEPTH, INFO, index=1).index == 1
    assert set(bag_topics(frame / "bag")) == {DEPTH, INFO}


def test_reads_32fc1_with_row_padding_from_mcap(frame):
    fr = read_bag_frame(frame / "bag_mcap", DEPTH, INFO)
    assert fr.encoding == "32FC1"
    np.testing.assert_array_equal(fr.depth, np.load(frame / "depth.npy"))


def test_plan_on_a_bag(frame, tmp_path, capsys):
    out = tmp_path / "out"
    rc = main([str(a) for a in ["plan", "--bag", frame / "bag", "--depth-topic", DEPTH, "--info-topic", INFO,
                                "--index", 0, "--camera-pose", frame / "pose.txt", "--affordance", frame / "aff.npy",
                                "--out", out]])
    assert rc == 0, capsys.readouterr().err
    data = json.loads((out / "plan.json").read_text())
    assert data["mode"] == "multi" and data["best"]["n_objects"] == 2
    rec = data["inputs"]
    assert rec["bag"] == str((frame / "bag").resolve()) and rec["index"] == 0 and rec["depth_topic"] == DEPTH
    assert rec["image_size"] == [640, 480] and rec["encoding"] == "16UC1"


# --- exceptions ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def bad_bags(frame, tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    depth, K = np.load(frame / "depth.npy"), np.loadtxt(frame / "K.txt")
    return {"rgb": write_bag(d / "rgb", [depth], K, encoding="rgb8"),
            "noinfo": write_bag(d / "noinfo", [depth], K, info=False, extra=True),
            "zeroK": write_bag(d / "zeroK", [depth], np.zeros((3, 3))),
            "junk": _junk(d / "junk.db3"), "folder": _folder(d / "empty")}


def _junk(p):
    p.write_bytes(b"not a bag" * 100)
    return p


def _folder(p):
    p.mkdir()
    return p


@pytest.mark.parametrize("bag, kw, words", [
    ("bag", dict(depth_topic="/nope"), r"no topic '/nope' \(depth\); its topics: .*image_rect_raw"),
    ("bag", dict(info_topic=DEPTH), "carries sensor_msgs/msg/Image, not sensor_msgs/msg/CameraInfo"),
    ("bag", dict(index=2), r"--index 2 is out of range: .* has 2 messages \(0 \.\. 1\)"),
    ("bag", dict(index=-3), "out of range"),
    ("bag", dict(stamp=T0 + 5.0), "no depth message .* within 0.05 s"),
    ("rgb", {}, "encoding 'rgb8': use a depth image in 16UC1"),
    ("noinfo", {}, r"no topic '/camera/depth/camera_info' \(CameraInfo\)"),
    ("zeroK", {}, "uncalibrated"),
    ("junk", {}, "cannot read bag"),
    ("folder", {}, "without metadata.yaml"),
    ("missing", {}, "bag not found"),
])
def test_bad_bags(frame, bad_bags, bag, kw, words):
    path = frame / "bag" if bag == "bag" else bad_bags.get(bag, frame / "missing.db3")
    args = dict(depth_topic=DEPTH, info_topic=INFO) | kw
    with pytest.raises(InputError, match=words):
        read_bag_frame(path, args.pop("depth_topic"), args.pop("info_topic"), **args)


@pytest.mark.parametrize("extra, words", [
    (["--depth", "x.npy"], "--bag reads the depth and the intrinsics from the bag: drop --depth"),
    (["--index", "0", "--stamp", "1"], "--index or --stamp, not both"),
    (["--no-info"], "--bag needs --info-topic"),
])
def test_plan_refuses_bad_bag_options_in_one_line(frame, tmp_path, capsys, extra, words):
    args = ["plan", "--bag", str(frame / "bag"), "--depth-topic", DEPTH, "--info-topic", INFO]
    if extra == ["--no-info"]:
        args = args[:-2]
    else:
        args += extra
    out = tmp_path / "out"
    rc = main(args + ["--affordance", "analytic", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and words in err and "Traceback" not in err
    assert not out.exists()


def test_plan_needs_depth_or_bag(tmp_path, capsys):
    rc = main(["plan", "--affordance", "analytic", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "give --depth and --intrinsics (or --bag" in err
    rc = main(["plan", "--depth", "d.npy", "--intrinsics", "K.txt", "--index", "3", "--out", str(tmp_path / "o")])
    assert rc == 2 and "--index is for --bag" in capsys.readouterr().err


def test_reads_a_ros1_bag(frame, tmp_path):
    from rosbags.rosbag1 import Writer as Writer1

    ts1 = get_typestore(Stores.ROS1_NOETIC)
    T = ts1.types
    depth, K = np.load(frame / "depth.npy"), np.loadtxt(frame / "K.txt")
    H, W = depth.shape
    hdr = T["std_msgs/msg/Header"](seq=0, stamp=T["builtin_interfaces/msg/Time"](sec=T0, nanosec=500_000_000),
                                   frame_id="cam")
    img = T["sensor_msgs/msg/Image"](header=hdr, height=H, width=W, encoding="32FC1", is_bigendian=0, step=4 * W,
                                      data=depth.astype("<f4").view(np.uint8).ravel())
    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    info = T["sensor_msgs/msg/CameraInfo"](header=hdr, height=H, width=W, distortion_model="plumb_bob", D=np.zeros(5),
                                           K=K.ravel(), R=np.eye(3).ravel(), P=np.hstack([K, np.zeros((3, 1))]).ravel(),
                                           binning_x=0, binning_y=0, roi=roi)
    with Writer1(tmp_path / "frame.bag") as w:
        for topic, msg in ((DEPTH, img), (INFO, info)):
            c = w.add_connection(topic, msg.__msgtype__, typestore=ts1)
            w.write(c, T0 * 1_000_000_000, ts1.serialize_ros1(msg, msg.__msgtype__))
    fr = read_bag_frame(tmp_path / "frame.bag", DEPTH, INFO, stamp=T0 + 0.5)
    np.testing.assert_array_equal(fr.depth, depth)
    np.testing.assert_allclose(fr.intrinsics.matrix, K)
    assert fr.stamp_s == pytest.approx(T0 + 0.5)


def test_the_view_reads_a_bag_plan_again(frame, tmp_path):
    """plan.json records the bag, the topics and the message index; multicup view reads the same frame."""
    from multicup.cli.view import load_view

    out = tmp_path / "out"
    assert main([str(a) for a in ["plan", "--bag", frame / "bag", "--depth-topic", DEPTH, "--info-topic", INFO,
                                  "--stamp", T0 + 1, "--affordance", frame / "aff.npy", "--out", out]]) == 0
    scene, plan = load_view(out)
    assert plan["inputs"]["index"] == 1 and plan["inputs"]["stamp_s"] == T0 + 1
    depth = np.load(frame / "depth.npy")
    # frame 1 lies 10 cm further away: the cloud drawn is that frame's
    assert float(np.median(scene.points[0].positions[:, 2])) == pytest.approx(-float(np.median(depth[depth > 0])) - 0.1,
                                                                               abs=0.01)

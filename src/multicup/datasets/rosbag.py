"""Depth frames from ROS bags: ROS 2 (a bag folder with ``metadata.yaml``, or its ``.db3`` / ``.mcap``
storage file) and ROS 1 (``.bag``), read with the pure-Python ``rosbags`` package (the ``ros`` extra).

One frame is one ``sensor_msgs/Image`` message on the depth topic and the ``sensor_msgs/CameraInfo``
message on the info topic nearest to it in time (by header stamp). Depth encodings follow the ROS
convention (REP 118): ``16UC1`` in millimetres (``depth_scale`` overrides the 0.001 m per unit) and
``32FC1`` in metres; 0 and NaN are invalid pixels. The intrinsics are the CameraInfo's ``k`` matrix
(``K`` in ROS 1); its distortion is not applied (give a rectified depth topic,
e.g. ``/camera/aligned_depth_to_color/image_raw`` of a RealSense, whose model is ``plumb_bob`` with zero
coefficients). Camera poses (tf) are not read: pass ``T_world_camera`` separately.
"""

from __future__ import annotations

import logging
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from multicup.errors import InputError
from multicup.geometry.camera import Intrinsics
from multicup.images import validate_depth

log = logging.getLogger(__name__)

__all__ = ["BagFrame", "read_bag_frame", "bag_topics", "DEPTH_ENCODINGS"]

#: Depth encodings read, with their default metres per stored unit (REP 118).
DEPTH_ENCODINGS = {"16UC1": 1e-3, "32FC1": 1.0}
_IMAGE = "sensor_msgs/msg/Image"
_INFO = "sensor_msgs/msg/CameraInfo"
#: The most a ``stamp`` may lie from the nearest depth message's header stamp, seconds.
STAMP_TOLERANCE_S = 0.05


@dataclass(frozen=True)
class BagFrame:
    """One depth frame read from a bag.

    Attributes
    ----------
    depth : (H, W) float32, metres, 0 = invalid
    intrinsics : Intrinsics from the CameraInfo
    index : int, the message's position on the depth topic (0-based, in the bag's time order)
    stamp_s : float, the depth message's header stamp, seconds
    info_stamp_s : float, the CameraInfo's header stamp, seconds
    encoding : str, ``16UC1`` or ``32FC1``
    frame_id : str, the depth message's header frame (the camera's optical frame)
    count : int, depth messages on the topic
    """

    depth: np.ndarray
    intrinsics: Intrinsics
    index: int
    stamp_s: float
    info_stamp_s: float
    encoding: str
    frame_id: str
    count: int


def _any_reader(path: Path):
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:  # pragma: no cover - the extra is installed by make test
        raise InputError("reading ROS bags needs the rosbags package: pip install 'multicup[ros]'") from None
    store = Stores.ROS1_NOETIC if path.suffix.lower() == ".bag" else Stores.ROS2_HUMBLE
    return AnyReader([path], default_typestore=get_typestore(store))


def _open(path: str | Path):
    """An opened AnyReader on the bag ``path``; InputError for a missing or unreadable bag."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"bag not found: {p}")
    if p.is_file() and p.suffix.lower() not in (".bag", ".db3", ".mcap"):
        raise InputError(f"bag {p}: unsupported file type {p.suffix!r} (a ROS 2 bag folder, .db3, .mcap or a ROS 1 .bag)")
    if p.is_dir() and not (p / "metadata.yaml").exists():
        raise InputError(f"bag {p} is a folder without metadata.yaml (not a ROS 2 bag)")
    try:
        reader = _any_reader(p)
        reader.open()
    except InputError:
        raise
    except Exception as exc:  # rosbags raises its own error types, sqlite3 / mcap errors and OSError
        raise InputError(f"cannot read bag {p}: {type(exc).__name__}: {exc}") from None
    return reader


def bag_topics(path: str | Path) -> dict[str, str]:
    """``{topic: message type}`` of every topic in the bag."""
    reader = _open(path)
    try:
        return {c.topic: c.msgtype for c in reader.connections}
    finally:
        reader.close()


def _header_stamp(raw: bytes | memoryview, ros2: bool) -> float:
    """The header stamp (seconds) of a serialized message whose first field is ``std_msgs/Header``,
    read without deserializing the rest (an image is large)."""
    if ros2:  # CDR: 4-byte encapsulation header (byte 1: 1 = little endian), int32 sec, uint32 nanosec
        order = "<" if raw[1] == 1 else ">"
        sec, nsec = struct.unpack_from(order + "iI", raw, 4)
    else:  # ROS 1: uint32 seq, uint32 secs, uint32 nsecs, little endian
        sec, nsec = struct.unpack_from("<II", raw, 4)
    return sec + nsec * 1e-9


def _connections(reader, topic: str, what: str, msgtype: str, path: Path):
    conns = [c for c in reader.connections if c.topic == topic]
    if not conns:
        have = ", ".join(f"{c.topic} ({c.msgtype})" for c in reader.connections) or "none"
        raise InputError(f"bag {path} has no topic {topic!r} ({what}); its topics: {have}")
    bad = [c.msgtype for c in conns if c.msgtype != msgtype]
    if bad:
        hint = " (compressed depth is not read: record the raw depth topic)" if "Compressed" in bad[0] else ""
        raise InputError(f"bag {path}: {what} topic {topic!r} carries {bad[0]}, not {msgtype}{hint}")
    return conns


def _decode_depth(msg, topic: str, depth_scale: float | None) -> np.ndarray:
    enc = str(msg.encoding)
    if enc not in DEPTH_ENCODINGS:
        raise InputError(f"depth topic {topic!r} has encoding {enc!r}: use a depth image in 16UC1 (millimetres) "
                         "or 32FC1 (metres)")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    dtype = np.dtype(np.uint16 if enc == "16UC1" else np.float32).newbyteorder(">" if msg.is_bigendian else "<")
    data = np.frombuffer(np.asarray(msg.data, dtype=np.uint8).tobytes(), dtype=np.uint8)
    if h < 1 or w < 1 or step < w * dtype.itemsize or data.size < h * step:
        raise InputError(f"depth topic {topic!r}: a {w}x{h} {enc} image needs {h} rows of {step} >= "
                         f"{w * dtype.itemsize} bytes, the message holds {data.size} bytes")
    rows = data[: h * step].reshape(h, step)[:, : w * dtype.itemsize]
    arr = np.ascontiguousarray(rows).view(dtype).reshape(h, w).astype(np.float64)
    scale = DEPTH_ENCODINGS[enc] if depth_scale is None or enc == "32FC1" else depth_scale
    return validate_depth((arr * scale).astype(np.float32), name=f"depth topic {topic!r}")


def _intrinsics(msg, topic: str, width: int, height: int) -> Intrinsics:
    k = getattr(msg, "k", None)
    k = getattr(msg, "K", None) if k is None else k
    K = np.asarray(k, dtype=np.float64)
    if K.size != 9:
        raise InputError(f"CameraInfo on {topic!r}: k must hold 9 numbers, got {K.size}")
    if (int(msg.width), int(msg.height)) not in ((width, height), (0, 0)):
        raise InputError(f"CameraInfo on {topic!r} is for a {msg.width}x{msg.height} image, the depth is {width}x{height}")
    if not np.any(K):
        raise InputError(f"CameraInfo on {topic!r} is uncalibrated (k is all zeros)")
    try:
        return Intrinsics.from_matrix(K.reshape(3, 3), width, height)
    except InputError as exc:
        raise InputError(f"CameraInfo on {topic!r}: {exc}") from None


def read_bag_frame(path: str | Path, depth_topic: str, info_topic: str, *, index: int | None = None,
                   stamp: float | None = None, depth_scale: float | None = None) -> BagFrame:
    """Read one depth frame and its intrinsics from a ROS bag.

    Parameters
    ----------
    path : a ROS 2 bag folder (with ``metadata.yaml``), its ``.db3`` or ``.mcap`` file, or a ROS 1 ``.bag``
    depth_topic : ``sensor_msgs/Image`` topic, encoding ``16UC1`` (millimetres) or ``32FC1`` (metres)
    info_topic : ``sensor_msgs/CameraInfo`` topic of the same camera
    index : the depth message to take, 0-based in the bag's time order (default 0, the first); negative
        counts from the end
    stamp : instead of ``index``, the depth message whose header stamp (seconds) is nearest, within
        :data:`STAMP_TOLERANCE_S`
    depth_scale : metres per unit of a ``16UC1`` image (default 0.001, the ROS convention)

    Returns
    -------
    :class:`BagFrame`

    Raises
    ------
    InputError
        A missing or unreadable bag, a topic that is not there or carries another type, an encoding other
        than 16UC1 / 32FC1, no CameraInfo, an index out of range or a stamp with no message near it, a
        malformed image or CameraInfo.
    """
    p = Path(path)
    if index is not None and stamp is not None:
        raise InputError("give the frame's index or its stamp, not both")
    if depth_scale is not None and not (np.isfinite(depth_scale) and depth_scale > 0):
        raise InputError(f"depth scale must be > 0, got {depth_scale}")
    reader = _open(p)
    try:
        ros2 = bool(reader.is2)
        dconns = _connections(reader, depth_topic, "depth", _IMAGE, p)
        iconns = _connections(reader, info_topic, "CameraInfo", _INFO, p)
        count = sum(int(c.msgcount) for c in dconns)
        if count == 0:
            raise InputError(f"bag {p}: depth topic {depth_topic!r} has no message")
        try:
            if stamp is not None:  # the header stamps only: no image is kept
                stamps = [_header_stamp(raw, ros2) for _, _, raw in reader.messages(connections=dconns)]
                diffs = np.abs(np.array(stamps) - float(stamp))
                i = int(np.argmin(diffs))
                if diffs[i] > STAMP_TOLERANCE_S:
                    raise InputError(
                        f"bag {p}: no depth message on {depth_topic!r} within {STAMP_TOLERANCE_S} s of stamp {stamp:.6f} "
                        f"(nearest {stamps[i]:.6f}; stamps {min(stamps):.6f} .. {max(stamps):.6f})")
            else:
                i = 0 if index is None else int(index)
                if not -count <= i < count:
                    raise InputError(f"--index {i} is out of range: depth topic {depth_topic!r} of bag {p} has {count} "
                                     f"message{'s' if count != 1 else ''} (0 .. {count - 1})")
                i %= count
            bag_time, raw = next((t, bytes(r)) for k, (_, t, r) in enumerate(reader.messages(connections=dconns)) if k == i)
        except InputError:
            raise
        except Exception as exc:
            raise InputError(f"cannot read depth topic {depth_topic!r} of bag {p}: {type(exc).__name__}: {exc}") from None
        try:
            msg = reader.deserialize(raw, _IMAGE)
        except Exception as exc:
            raise InputError(f"cannot decode depth message {i} on {depth_topic!r}: {type(exc).__name__}: {exc}") from None
        depth = _decode_depth(msg, depth_topic, depth_scale)
        depth_stamp = float(msg.header.stamp.sec) + float(msg.header.stamp.nanosec) * 1e-9
        infos = []
        for conn, _, r in reader.messages(connections=iconns):
            try:
                infos.append(reader.deserialize(r, conn.msgtype))
            except Exception as exc:
                raise InputError(f"cannot decode CameraInfo on {info_topic!r}: {type(exc).__name__}: {exc}") from None
        if not infos:
            raise InputError(f"bag {p}: CameraInfo topic {info_topic!r} has no message")

        def _s(m):
            return float(m.header.stamp.sec) + float(m.header.stamp.nanosec) * 1e-9

        info = min(infos, key=lambda m: abs(_s(m) - depth_stamp))
        H, W = depth.shape
        intr = _intrinsics(info, info_topic, W, H)
        log.info("bag %s: depth message %d of %d at %.6f s (bag time %d ns)", p, i, count, depth_stamp, bag_time)
        return BagFrame(depth, intr, i, depth_stamp, _s(info), str(msg.encoding), str(msg.header.frame_id), count)
    finally:
        reader.close()

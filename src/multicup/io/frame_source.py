"""Frames in: where a frame comes from (:class:`FrameSource`) and :func:`load_frame`, which reads it.

A frame is a depth image with its intrinsics, either two files (``depth`` and ``intrinsics``) or one
message pair of a ROS bag (``bag`` with ``depth_topic`` and ``info_topic``), and what goes with it: the
camera pose, the affordance (a backend, ``model`` or ``analytic``, or a file), network weights, a
workspace mask, an empty-bin background and an instance label image. ``multicup plan``, ``view`` and
the evaluation read frames through here, and ``plan.json``'s ``inputs`` entry (:class:`InputsRecord`) holds
what :meth:`FrameSource.from_record` needs to read the same frame again.

Paths are as given; :func:`load_frame` records them absolute. Depth files hold metres (float) or units
of ``depth_scale`` metres (integer images; a GraspNet ``meta.mat`` as the intrinsics sets it).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from multicup.affordance.source import BACKENDS, SourceMaps, compute_maps, loaded_affordance_fn
from multicup.errors import InputError
from multicup.geometry.camera import Intrinsics
from multicup.outputs import file_sha256
from multicup.types import Observation

#: The path fields of a source, as ``plan.json``'s ``inputs`` names them.
PATH_FIELDS = ("depth", "intrinsics", "bag", "camera_pose", "weights", "mask", "background", "instances")


@dataclass(frozen=True)
class FrameSource:
    """Where one frame and its side inputs come from (files; nothing is read here).

    Attributes
    ----------
    depth, intrinsics : path or None
        A depth image (``.png`` 16-bit, ``.npy``, ``.exr``...) and its intrinsics (``.json``, ``.txt`` 3x3,
        or a GraspNet ``meta.mat``); both, or neither with ``bag``.
    bag : path or None
        A ROS 1 or ROS 2 bag; with ``depth_topic`` and ``info_topic`` (the depth image and its CameraInfo),
        and at most one of ``index`` (the message pair's index) and ``stamp`` (seconds).
    depth_scale : float or None
        Metres per unit of integer depth (None: what the inputs set, else an error for integer images).
    camera_pose : path or None
        ``T_world_camera`` (4, 4) as ``.json`` / ``.txt`` / ``.npy`` (None: the default pose).
    affordance : str
        ``"model"`` (default), ``"analytic"`` or the path of an affordance image of the depth's shape.
    weights : path or None, network weights for ``affordance="model"`` (a ``.onnx`` graph runs with
        onnxruntime)
    mask : path or None, workspace mask (non-zero = inside)
    background : path or None, depth of the empty bin (same format and scale as the depth)
    instances : path or None, instance labels (0 = no object) of the depth's shape
    """

    depth: str | None = None
    intrinsics: str | None = None
    bag: str | None = None
    depth_topic: str | None = None
    info_topic: str | None = None
    index: int | None = None
    stamp: float | None = None
    depth_scale: float | None = None
    camera_pose: str | None = None
    affordance: str = "model"
    weights: str | None = None
    mask: str | None = None
    background: str | None = None
    instances: str | None = None

    def __post_init__(self) -> None:
        for name in PATH_FIELDS:
            v = getattr(self, name)
            if v is not None and not isinstance(v, (str, Path)):
                raise InputError(f"{name} must be a path, got {type(v).__name__}")
            if isinstance(v, Path):
                object.__setattr__(self, name, str(v))
        if self.bag is not None:
            given = [n for n in ("depth", "intrinsics") if getattr(self, n)]
            if given:
                raise InputError(f"bag holds the depth and the intrinsics: drop {' and '.join(given)}")
            missing = [n for n in ("depth_topic", "info_topic") if not getattr(self, n)]
            if missing:
                raise InputError(f"bag needs {' and '.join(missing)} (the depth image and its CameraInfo)")
            if self.index is not None and self.stamp is not None:
                raise InputError("give index or stamp of a bag frame, not both")
        else:
            extra = [n for n in ("depth_topic", "info_topic", "index", "stamp") if getattr(self, n) is not None]
            if extra:
                raise InputError(f"{', '.join(extra)} {'is' if len(extra) == 1 else 'are'} for a bag: give bag")
            missing = [n for n in ("depth", "intrinsics") if not getattr(self, n)]
            if missing:
                raise InputError(f"give {' and '.join(missing)} (or a bag with depth_topic and info_topic)")
        if not isinstance(self.affordance, str) or not self.affordance:
            raise InputError(f"affordance must be 'model', 'analytic' or a file, got {self.affordance!r}")
        if self.weights and self.affordance != "model":
            raise InputError("weights apply to the affordance 'model' only")

    @classmethod
    def from_record(cls, record: dict[str, Any], where: str | Path = "plan.json") -> FrameSource:
        """The source that ``plan.json``'s ``inputs`` entry records (:meth:`InputsRecord.to_dict`),
        checked: every recorded file must exist and the depth must still have its recorded SHA-256.

        Raises
        ------
        InputError
            Naming ``where`` and the file that is gone or changed.
        """
        for key in ("depth", "intrinsics", "camera_pose", "mask", "background", "weights", "bag"):
            v = record.get(key)
            if v and not Path(v).exists():
                raise InputError(f"{where} records the {key.replace('_', ' ')} {v}, which no longer exists")
        if record.get("depth") and record.get("depth_sha256") and file_sha256(record["depth"]) != record["depth_sha256"]:
            raise InputError(f"the depth {record['depth']} has changed since the plan in {Path(where).parent} was "
                             "made (its sha256 differs): plan again")
        bag = record.get("bag")
        return cls(depth=record.get("depth"), intrinsics=record.get("intrinsics"), bag=bag,
                   depth_topic=record.get("depth_topic"), info_topic=record.get("info_topic"),
                   index=record.get("index") if bag else None, depth_scale=record.get("depth_scale"),
                   camera_pose=record.get("camera_pose"), affordance=record.get("affordance", "model"),
                   weights=record.get("weights"), mask=record.get("mask"), background=record.get("background"))


@dataclass(frozen=True)
class InputsRecord:
    """What ``plan.json``'s ``inputs`` entry keeps of a frame read by :func:`load_frame`: the source with
    absolute paths, the depth file's SHA-256, the bag frame that was read, the depth scale used, the
    intrinsics matrix and the image size (width, height), pixels.

    ``origin`` names the program (``"multicup plan"``), ``gripper`` the gripper planned with (a preset
    name or a YAML's absolute path; None: not recorded); both are set by the caller.
    """

    source: FrameSource
    depth_scale: float | None
    intrinsics_matrix: list[list[float]]
    image_size: tuple[int, int]
    depth_sha256: str | None = None
    bag_frame: dict[str, Any] = field(default_factory=dict)
    origin: str | None = None
    gripper: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """The ``inputs`` entry (key order as ``plan.json`` has always had it)."""
        s = self.source
        out: dict[str, Any] = {} if self.origin is None else {"source": self.origin}
        if s.bag is not None:
            out.update(bag=s.bag, depth_topic=s.depth_topic, info_topic=s.info_topic)
            out.update(self.bag_frame)
        else:
            out.update(depth=s.depth, depth_sha256=self.depth_sha256, intrinsics=s.intrinsics)
        out.update(depth_scale=self.depth_scale, camera_pose=s.camera_pose,
                   intrinsics_matrix=self.intrinsics_matrix, image_size=list(self.image_size),
                   affordance=s.affordance, weights=s.weights, mask=s.mask, background=s.background)
        if self.gripper is not None:
            out["gripper"] = self.gripper
        return out


@dataclass(frozen=True)
class LoadedFrame:
    """A frame read by :func:`load_frame`.

    Attributes
    ----------
    observation : Observation (depth in metres)
    maps : SourceMaps, the affordance (H, W) float32 in [0, 1] and, from a network with the boundary
        head, its boundary map
    inputs : InputsRecord
    affordance_source : str, a description of where the affordance came from
    instances : (H, W) int64 or None, the instance labels (0 = no object)
    """

    observation: Observation
    maps: SourceMaps
    inputs: InputsRecord
    affordance_source: str
    instances: np.ndarray | None = None


def _absolute(source: FrameSource) -> FrameSource:
    paths = {n: str(Path(v).expanduser().resolve()) for n in PATH_FIELDS if (v := getattr(source, n)) is not None}
    if source.affordance not in BACKENDS:
        paths["affordance"] = str(Path(source.affordance).expanduser().resolve())
    return replace(source, **paths)


def read_observation(source: FrameSource) -> tuple[Observation, InputsRecord]:
    """Read the depth, intrinsics and pose of ``source`` (nothing else).

    Raises
    ------
    InputError
        For a file that is missing or unreadable, or a depth without a known scale.
    """
    from multicup.datasets.files import intrinsics_depth_scale, read_camera_pose, read_depth, read_intrinsics
    from multicup.geometry.transforms import default_T_world_camera

    T = read_camera_pose(source.camera_pose) if source.camera_pose else default_T_world_camera()
    depth_scale, sha, bag_frame = source.depth_scale, None, {}
    if source.bag is not None:
        from multicup.datasets.rosbag import read_bag_frame

        fr = read_bag_frame(source.bag, source.depth_topic, source.info_topic, index=source.index,
                            stamp=source.stamp, depth_scale=source.depth_scale)
        depth, intr = fr.depth, fr.intrinsics
        bag_frame = {"index": fr.index, "stamp_s": fr.stamp_s, "encoding": fr.encoding, "frame_id": fr.frame_id,
                     "messages": fr.count}
    else:
        if depth_scale is None:
            depth_scale = intrinsics_depth_scale(source.intrinsics)
        depth = read_depth(source.depth, depth_scale)
        H, W = depth.shape
        intr = read_intrinsics(source.intrinsics, W, H)
        sha = file_sha256(source.depth)
    record = InputsRecord(_absolute(source), depth_scale, intr.matrix.tolist(), (intr.width, intr.height),
                          depth_sha256=sha, bag_frame=bag_frame)
    return Observation(depth, intr, T), record


def load_frame(source: FrameSource) -> LoadedFrame:
    """Read the frame of ``source`` and compute or read its affordance.

    The instance labels are read before the affordance is computed, so that a bad file fails before the
    network runs. A workspace mask and a background limit the affordance
    (:func:`multicup.affordance.source.compute_maps`).

    Raises
    ------
    InputError
        For a missing or unreadable file, or an affordance that is neither a backend nor a file.
    ModelError, ConfigError
        From the network.
    """
    from multicup.datasets.files import read_instances, read_workspace

    obs, record = read_observation(source)
    shape = obs.depth.shape
    instances = read_instances(source.instances, shape) if source.instances else None
    mask, background = read_workspace(source.mask, source.background, shape, record.depth_scale)
    if source.affordance not in BACKENDS and not Path(source.affordance).exists():
        raise InputError(f"affordance file not found: {source.affordance} (or use 'model' or 'analytic')")
    maps, desc = frame_maps(source.affordance, obs.depth, obs.intrinsics, obs.T_world_camera, mask=mask,
                            background=background, weights=source.weights)
    return LoadedFrame(obs, maps, record, desc, instances)


def frame_maps(source: str | Path, depth: np.ndarray, intrinsics: Intrinsics, T_world_camera: np.ndarray | None = None,
               *, mask: np.ndarray | None = None, background: np.ndarray | None = None,
               weights: str | Path | None = None) -> tuple[SourceMaps, str]:
    """The affordance (and, from a network with the boundary head, the boundary map) of a depth image from
    a backend (:func:`multicup.affordance.source.compute_maps`) or from a map file (PNG, ``.npy`` or the
    Suction FCN ``.h5`` output, resized to the depth: :func:`multicup.datasets.files.read_affordance`;
    no boundary map).

    Parameters
    ----------
    source : "model" (the shipped SG-U-Net++, or ``weights``), "analytic", or a path to a map file
    depth : (H, W) float32, metres, 0 = invalid
    intrinsics : Intrinsics
    T_world_camera : (4, 4) float, optional
    mask : (H, W) bool, optional workspace (bin) region
    background : (H, W) float32, metres, optional depth of the empty bin (pixels within 2 cm of it are not
        affordable)
    weights : path, optional, network weights for ``model``

    Returns
    -------
    maps : SourceMaps (``affordance`` (H, W) float32 in [0, 1], ``boundary`` or None)
    description : str, what produced it
    """
    from multicup.datasets.files import read_affordance

    if isinstance(source, str) and source in BACKENDS:
        return compute_maps(source, depth, intrinsics, T_world_camera, mask=mask, background=background, weights=weights)
    fn = loaded_affordance_fn(read_affordance(source, depth.shape), mask=mask, background=background)
    return SourceMaps(fn(depth, intrinsics, T_world_camera)), f"file {Path(source).name}"



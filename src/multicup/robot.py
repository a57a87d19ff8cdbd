"""A plan in the robot's conventions: the ``robot`` object of each grasp in the plan document
(:mod:`multicup.io.plan_document`).

The planner's gripper frame (:mod:`multicup.gripper`) has its z axis along the gripper axis ``n_g``,
pointing **out of** the grasped surface: the gripper approaches along -z. Robot controllers, GraspGen and
Contact-GraspNet use a TCP frame that approaches along **+z** (z out of the flange, into the work). Each
grasp of ``plan.json`` therefore carries a ``robot`` object:

* ``tcp_z_approach``: the TCP pose in the +z-approach convention, ``T_world_tcp @ diag(1, -1, -1)`` (a
  half turn about the TCP's x axis: x, the cup row, is kept; y and z flip);
* ``tcp_mm_euler_zyx_deg``: that pose as ``x, y, z`` in millimetres and ``a, b, c`` in degrees with
  ``R = Rz(a) Ry(b) Rx(c)`` (yaw, pitch, roll about the world's fixed axes: the KUKA A, B, C order;
  ``b`` in [-90, 90] deg, at ``|b| = 90`` deg ``c = 0``);
* ``flange``: the robot flange's pose, ``T_world_flange = T_world_tcpz @ inv(T_flange_tcpz)``, from the
  gripper YAML's ``flange`` (:class:`~multicup.gripper.FlangeSpec`; the TCP at the flange by default);
* ``active_cups_bitmask``: bit ``k`` set when cup ``k`` (``cups_m`` order) is on, and
  ``active_channels``: the names of their output channels when the YAML gives ``cup_channels``;
* with a wrist range (the gripper's ``yaw_range_deg``): ``yaw_turn_deg``, the turn about the gripper's
  axis by its symmetry that brought the yaw ``a`` into the range (the cups relabelled:
  :mod:`multicup.planner.wrist`), and ``yaw_in_range`` (false where no equivalent pose fits).

Poses are world frame, metres, with ``quaternion_xyzw`` beside each rotation.
"""

from __future__ import annotations

import numpy as np

from multicup.geometry.rotations import FLIP_Z, euler_zyx_deg, quaternion_xyzw_of_rows, rpy_matrix
from multicup.geometry.transforms import pose_matrix
from multicup.gripper import GripperSpec
from multicup.types import Grasp


def tcp_z_approach(grasp: Grasp) -> np.ndarray:
    """(4, 4) world pose of the grasp's TCP in the +z-approach convention."""
    return pose_matrix(grasp.position, np.asarray(grasp.rotation, np.float64) @ FLIP_Z)


def tcp_in_flange(gripper: GripperSpec) -> np.ndarray:
    """(4, 4) pose of the +z-approach TCP in the flange frame (``gripper.flange``)."""
    f = gripper.flange
    return pose_matrix(np.asarray(f.tcp_xyz_m, np.float64), rpy_matrix(*f.tcp_rpy_deg))


def flange_pose(grasp: Grasp, gripper: GripperSpec) -> np.ndarray:
    """(4, 4) world pose of the robot flange when the TCP is at ``grasp`` (``gripper.flange``)."""
    return tcp_z_approach(grasp) @ np.linalg.inv(tcp_in_flange(gripper))


def active_cups_bitmask(active_cups) -> int:
    """``sum(2**k)`` over the active cups ``k`` (cup 0 is bit 0)."""
    return sum(1 << k for k, a in enumerate(np.asarray(active_cups, bool).tolist()) if a)


def robot_fields(grasp: Grasp, gripper: GripperSpec) -> dict:
    """The ``robot`` object of one grasp in ``plan.json`` (module docstring)."""
    return robot_fields_of([grasp], gripper)[0]


def robot_fields_of(grasps: list[Grasp], gripper: GripperSpec) -> list[dict]:
    """:func:`robot_fields` of several grasps, in one batch: the poses stacked, the flange offset inverted
    once; the dicts, Euler angles and quaternions made from Python lists."""
    if not grasps:
        return []
    inv = np.linalg.inv(tcp_in_flange(gripper))
    G = len(grasps)
    Tz = np.zeros((G, 4, 4))
    Tz[:, 3, 3] = 1.0
    Tz[:, :3, :3] = np.array([g.rotation for g in grasps], np.float64) @ FLIP_Z  # (a product: no -0.0)
    Tz[:, :3, 3] = np.array([g.position for g in grasps], np.float64)
    Tf = Tz @ inv
    tz, tf = Tz.tolist(), Tf.tolist()
    out = []
    for i, g in enumerate(grasps):  # (Python floats from here: a dozen numpy calls per grasp cost more)
        T = tz[i]
        a, b, c = euler_zyx_deg(T)  # (a pose's rotation block)
        active = np.asarray(g.active_cups, bool).tolist()
        d = {
            "tcp_z_approach": _pose_lists(T),
            "tcp_mm_euler_zyx_deg": {"x": T[0][3] * 1e3, "y": T[1][3] * 1e3, "z": T[2][3] * 1e3, "a": a, "b": b, "c": c},
            "flange": _pose_lists(tf[i]),
            "active_cups_bitmask": active_cups_bitmask(active),
        }
        if gripper.cup_channels is not None:
            d["active_channels"] = [gripper.cup_channels[k] for k, on in enumerate(active) if on]
        if g.yaw_in_range is not None:  # (a wrist range was set: multicup.planner.wrist)
            d["yaw_turn_deg"] = float(g.yaw_turn_deg or 0.0)
            d["yaw_in_range"] = bool(g.yaw_in_range)
        out.append(d)
    return out


def _pose_lists(T: list) -> dict:
    """The pose object of ``plan.json`` from a (4, 4) pose as nested lists."""
    R = [T[0][:3], T[1][:3], T[2][:3]]
    return {"position": [T[0][3], T[1][3], T[2][3]], "rotation": R, "quaternion_xyzw": quaternion_xyzw_of_rows(R)}

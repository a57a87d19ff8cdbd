"""A Python client of ``multicup serve`` (ZeroMQ REQ, msgpack: :mod:`multicup.service.wire`).

>>> from multicup.service.client import Client                                    # doctest: +SKIP
>>> with Client("tcp://127.0.0.1:5557", timeout_s=5) as c:               # doctest: +SKIP
...     print(c.health()["status"])
...     plan = c.plan(depth, K, gripper="two-cup")                        # the plan.json document
...     plan["best"]["robot"]["tcp_z_approach"], plan["active_cups_bitmask"]

An error reply raises :class:`~multicup.errors.ServiceError` with the reply's ``type``; a reply that
does not come within ``timeout_s`` raises it with the type ``"Timeout"``. After a timeout, the socket is
closed and a fresh one connects: a REQ socket cannot send again before it has its reply.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from multicup.errors import InputError, ServiceError
from multicup.service.wire import encode_array, pack, unpack


def _zmq():
    try:
        import zmq
    except ImportError:
        raise ServiceError("Setup", "multicup.service.client needs pyzmq and msgpack: pip install 'multicup[serve]'") from None
    return zmq


def _intrinsics(intrinsics) -> dict:
    """An Intrinsics (or anything with fx, fy, cx, cy) or a 3x3 camera matrix -> the wire map."""
    if all(hasattr(intrinsics, k) for k in ("fx", "fy", "cx", "cy")):
        return {k: float(getattr(intrinsics, k)) for k in ("fx", "fy", "cx", "cy")}
    K = np.asarray(intrinsics, np.float64)
    if K.shape != (3, 3):
        raise InputError(f"intrinsics must be an Intrinsics or a 3x3 camera matrix, got shape {K.shape}")
    return {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2])}


class Client:
    """A connection to a planning service.

    Parameters
    ----------
    address : str, e.g. ``"tcp://127.0.0.1:5557"``
    timeout_s : float, seconds to wait for each reply
    """

    def __init__(self, address: str, timeout_s: float = 10.0) -> None:
        if not (isinstance(timeout_s, (int, float)) and not isinstance(timeout_s, bool) and timeout_s > 0):
            raise InputError(f"timeout_s must be a positive number of seconds, got {timeout_s!r}")
        self.address = address
        self.timeout_s = float(timeout_s)
        self._zmq = _zmq()
        self._ctx = self._zmq.Context()
        self._sock = None
        self._connect()

    def _connect(self) -> None:
        zmq = self._zmq
        self._sock = self._ctx.socket(zmq.REQ)
        self._sock.setsockopt(zmq.LINGER, 0)
        self._sock.setsockopt(zmq.RCVTIMEO, int(self.timeout_s * 1000))
        self._sock.setsockopt(zmq.SNDTIMEO, int(self.timeout_s * 1000))
        self._sock.connect(self.address)

    def _reset(self) -> None:
        """A REQ socket without its reply cannot send again: close it and connect a fresh one."""
        self._sock.close(0)
        self._connect()

    def close(self) -> None:
        """Close the socket (also on leaving a ``with`` block)."""
        if self._sock is not None:
            self._sock.close(0)
            self._sock = None
        self._ctx.term()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def request(self, message: dict, frames: list | None = None) -> dict:
        """Send one request map (and ``frames``, the buffers of the arrays it sends in frames of their own,
        :func:`multicup.service.wire.encode_array`) and return its reply map (raises ServiceError for an error
        reply)."""
        zmq = self._zmq
        raw = pack(message)
        try:
            if frames:  # (copy=False: ZeroMQ sends the arrays' own bytes; a REQ socket waits for the reply)
                self._sock.send_multipart([raw, *frames], copy=False)
            else:
                self._sock.send(raw)
            reply = unpack(self._sock.recv())
        except zmq.Again:
            self._reset()
            raise ServiceError("Timeout", f"no reply from {self.address} within {self.timeout_s:g} s") from None
        except zmq.ZMQError as exc:
            self._reset()
            raise ServiceError("Transport", f"{self.address}: {exc}") from None
        except BaseException:  # e.g. Ctrl-C while waiting: the socket would be stuck between send and recv
            self._reset()
            raise
        if "error" in reply:
            err = reply["error"] if isinstance(reply["error"], dict) else {}
            raise ServiceError(str(err.get("type", "Error")), str(err.get("message", reply["error"])))
        return reply

    def health(self) -> dict:
        """``{"status": "ok", ...}``."""
        return self.request({"verb": "health"})

    def metadata(self) -> dict:
        """Version, grippers, the planner's configuration and the model."""
        return self.request({"verb": "metadata"})

    def plan(self, depth: np.ndarray, intrinsics, gripper: str | dict | None = None, *, affordance: Any = None,
             T_world_camera: np.ndarray | None = None, mask: np.ndarray | None = None,
             instances: np.ndarray | None = None, workspace=None, config: dict | None = None,
             roi=None, frame_id: str | int = "", depth_scale: float | None = None, yaw_range=None,
             deadline_ms: float | None = -1.0) -> dict:
        """Plan on one depth image; returns the ``plan.json`` document with ``frame_id`` and
        ``active_cups_bitmask``.

        Parameters
        ----------
        depth : (H, W) float, metres (0 = invalid); or an integer image (e.g. a RealSense ``uint16``) with
            ``depth_scale``
        intrinsics : Intrinsics or (3, 3) camera matrix
        gripper : bundled preset name or a gripper spec map (the YAML's keys); None (default): the
            service's default gripper (``multicup serve --gripper``)
        affordance : None or "model" (the service's network), "analytic", or an (H, W) float map
        T_world_camera : (4, 4) float, optional
        mask : (H, W) bool, optional, workspace pixels
        instances : (H, W) int, optional, the user's instance labels (0 = no object)
        workspace : (6,) float, optional, a world box x0, y0, z0, x1, y1, z1 (metres)
        config : dict, optional, PlannerConfig fields to override
        roi : (4,) int, optional, keyword-only, a pixel region u0, v0, u1, v1
        frame_id : str or int, keyword-only, echoed in the reply
        depth_scale : float, keyword-only, metres per unit of an integer ``depth`` (0.001 for millimetres);
            the service scales it
        yaw_range : (lo, hi) degrees, optional, keyword-only: the wrist's yaw range; each grasp comes back
            as the equivalent pose inside it, cups relabelled (``robot.yaw_in_range`` says whether one fits)
        deadline_ms : float or None, keyword-only: the service drops the request with an ``Expired`` error
            when its planning has not started this many milliseconds after it arrived (default: this
            client's timeout, past which nobody waits for the reply; None: no deadline)
        """
        d = np.asarray(depth)
        if d.ndim != 2:
            raise InputError(f"depth must be an (H, W) image, got shape {d.shape}")
        frames: list = []  # the large arrays travel in frames of their own, never copied into msgpack
        if depth_scale is None:
            if d.dtype.kind != "f":
                raise InputError(f"depth must be a float image in metres, got {d.dtype} (or give depth_scale)")
            wire_depth = encode_array(d.astype(np.float32, copy=False), frames)
        else:
            if d.dtype.kind not in "ui" or isinstance(depth_scale, bool) or not depth_scale > 0:
                raise InputError(f"depth_scale {depth_scale!r} needs an integer depth image and a scale > 0")
            wire_depth = encode_array(d, frames) | {"scale": float(depth_scale)}
        msg: dict[str, Any] = {"verb": "plan", "frame_id": frame_id, "depth": wire_depth,
                               "intrinsics": _intrinsics(intrinsics)}
        if gripper is not None:
            msg["gripper"] = gripper
        if affordance is None or isinstance(affordance, str):
            msg["affordance"] = affordance or "model"
        else:
            msg["affordance"] = encode_array(np.asarray(affordance, np.float32), frames)
        if T_world_camera is not None:
            msg["T_world_camera"] = np.asarray(T_world_camera, np.float64).tolist()
        if mask is not None:
            msg["mask"] = encode_array(np.asarray(mask).astype(bool), frames)
        if instances is not None:
            msg["instances"] = encode_array(np.asarray(instances).astype(np.int32), frames)
        if workspace is not None:
            msg["workspace"] = [float(x) for x in workspace]
        if roi is not None:
            msg["roi"] = [int(x) for x in roi]
        if yaw_range is not None:
            msg["yaw_range"] = [float(x) for x in yaw_range]
        if deadline_ms is not None:
            msg["deadline_ms"] = self.timeout_s * 1e3 if deadline_ms == -1.0 else float(deadline_ms)
        if config:
            msg["config"] = dict(config)
        return self.request(msg, frames)

"""The planning service's requests (no sockets here): bytes in, bytes out, never an exception.

:class:`PlanService` holds what a cell should not pay for per pick: the network, loaded once, and the
grippers. :meth:`PlanService.handle` decodes one request (:mod:`multicup.service.wire`), runs its verb and
encodes the reply. Every failure becomes ``{"error": {"type", "message"}}``: ``MalformedMessage`` for
bytes that are not a request, the multicup error's class name (``InputError``, ``ConfigError``, ...)
for a request the planner refuses, ``InternalError`` for a bug (with the exception's class in the
message), so that one bad request never ends the service.

Verbs:

* ``health`` -> ``{"status": "ok", "version", "uptime_s", "requests", "errors"}``;
* ``metadata`` -> ``{"version", "grippers" (bundled, and the one the server was started with),
  "default_gripper", "default_gripper_spec" (its spec map), "config" (the PlannerConfig defaults), "model" (the network's description or null), "working_pixel_m"}``;
* ``plan`` -> the ``plan.json`` document (:func:`multicup.io.plan_document.plan_document`) plus ``frame_id`` (echoed),
  ``active_cups_bitmask`` (of the best grasp, null without one), ``affordance_ms`` (the network's time,
  or the sent map's checks) and ``service_ms`` (the service's time for the request, from its bytes to the
  document; ``timing_ms.total`` is the planner's part). The reply validates against the plan document's
  schema (:mod:`multicup.io.plan_document`). Fields:
  ``docs/integration.md``.
"""

from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np

from multicup.config import PlannerConfig, make_config
from multicup.errors import ConfigError, InputError, MulticupError
from multicup.geometry.camera import Intrinsics
from multicup.gripper import GripperSpec, bundled_grippers, gripper_from_dict, load_gripper, with_yaw_range
from multicup.io.plan_document import plan_document
from multicup.service.wire import Frames, WireError, decode_array, error_reply, pack, unpack
from multicup.types import Observation

VERBS = ("health", "metadata", "plan")
#: Fields a plan request may carry (anything else is an error: a misspelt field must not be ignored).
PLAN_FIELDS = {"verb", "frame_id", "depth", "intrinsics", "T_world_camera", "gripper", "affordance", "mask",
               "instances", "workspace", "roi", "config", "yaw_range", "deadline_ms", "sent_unix_s", "max_age_ms"}


def _version() -> str:
    from multicup import __version__

    return __version__


class PlanService:
    """The planner behind ``multicup serve``.

    Parameters
    ----------
    gripper : str, GripperSpec or path, the default gripper of plan requests (default ``"two-cup"``)
    weights : path or None, network weights (default: the shipped ones)
    config : PlannerConfig or None, the defaults that a request's ``config`` overrides
    load_model : bool, load the network now (default); False defers it to the first ``model`` request
    """

    def __init__(self, gripper: str | GripperSpec = "two-cup", weights=None, config: PlannerConfig | None = None,
                 *, load_model: bool = True) -> None:
        self.default_gripper = gripper if isinstance(gripper, GripperSpec) else load_gripper(gripper)
        self.weights = weights
        self.config = PlannerConfig() if config is None else config
        self._grippers: dict[str, GripperSpec] = {self.default_gripper.name: self.default_gripper}
        self._network = None
        self.started = time.monotonic()
        self.requests = 0
        self.errors = 0
        self.planning_since: float | None = None  # (monotonic time the plan in progress started)
        self.queued: Callable[[], int] = lambda: 0  # (plans waiting: the server sets it)
        if load_model:
            self._model_fn()

    # -- the verbs ---------------------------------------------------------------------------------
    def handle(self, raw: bytes | memoryview, frames=(), *, unpacked: dict | None = None) -> bytes:
        """One request's map (bytes, or a buffer of them) and the buffers of the message's later frames (the
        arrays sent in frames of their own, :mod:`multicup.service.wire`) -> the reply's bytes (an error reply for
        anything that fails). ``unpacked``: the map already decoded from ``raw`` (by :meth:`peek`), so that
        it is not decoded twice."""
        self.requests += 1
        t0 = time.perf_counter()
        req: dict = {}
        try:
            extra = Frames(frames)
            req = unpacked if unpacked is not None else unpack(raw)
            verb = req.get("verb")
            if verb not in VERBS:
                raise WireError(f"verb must be one of {', '.join(VERBS)}, got {verb!r}")
            if verb != "plan" and set(req) - {"verb"}:  # a misspelt field must not be ignored
                raise WireError(f"{verb} takes no fields, got {', '.join(sorted(map(str, set(req) - {'verb'})))}")
            if verb != "plan" and len(extra):
                raise WireError(f"{verb} takes no frames after its map, got {len(extra)}")
            if verb == "plan":
                self.planning_since = time.monotonic()
                try:
                    reply = self._plan(req, extra)
                finally:
                    self.planning_since = None
            else:
                reply = getattr(self, f"_{verb}")(req)
        except WireError as exc:
            reply = error_reply("MalformedMessage", exc)
        except MulticupError as exc:
            reply = error_reply(type(exc).__name__, exc)
        except MemoryError:
            reply = error_reply("ResourceError", "the request needs more memory than the service has")
        except Exception as exc:  # a bug must not end the service: answer it and keep serving
            reply = error_reply("InternalError", f"{type(exc).__name__}: {exc}")
        if "error" in reply:
            self.errors += 1
        elif req.get("verb") == "plan":
            reply["service_ms"] = (time.perf_counter() - t0) * 1e3  # decoding, checks, plan, document
        try:
            return pack(reply)
        except Exception as exc:  # pragma: no cover - a reply that cannot be packed is a bug
            self.errors += 1
            return pack(error_reply("InternalError", f"reply could not be encoded ({type(exc).__name__})"))

    def peek(self, raw: bytes | memoryview, received: float) -> tuple[str | None, float | None, dict | None]:
        """A request's verb, the monotonic time by which its planning must start (None: no deadline) and its
        decoded map (for :meth:`handle`'s ``unpacked``), read without planning; ``(None, None, None)`` for
        bytes that are no request map (:meth:`handle` answers them). The deadline is the earliest of
        ``received + deadline_ms`` and, from the sender's clock, ``sent_unix_s + max_age_ms``; malformed
        values are left to :meth:`handle` to refuse."""
        try:
            req = unpack(raw)
        except WireError:
            return None, None, None
        if not isinstance(req, dict):
            return None, None, None
        deadline = None
        d = req.get("deadline_ms")
        if _is_number(d) and d > 0:
            deadline = received + d / 1e3
        sent, age = req.get("sent_unix_s"), req.get("max_age_ms")
        if _is_number(sent) and _is_number(age) and age > 0:
            by_sender = received + (sent + age / 1e3 - time.time())
            deadline = by_sender if deadline is None else min(deadline, by_sender)
        verb = req.get("verb")
        return (verb if isinstance(verb, str) else None), deadline, req

    def _health(self, req: dict) -> dict:
        since = self.planning_since
        return {"status": "ok", "version": _version(), "uptime_s": time.monotonic() - self.started,
                "requests": self.requests, "errors": self.errors,
                "planning_s": None if since is None else time.monotonic() - since, "queued": int(self.queued())}

    def _metadata(self, req: dict) -> dict:
        from multicup.affordance.network import NETWORK_PIXEL_M
        from multicup.affordance.source import describe

        grippers = sorted(set(bundled_grippers()) | {self.default_gripper.name})  # (a file it was started with too)
        return {"version": _version(), "grippers": grippers, "default_gripper": self.default_gripper.name,
                "default_gripper_spec": self.default_gripper.model_dump(mode="json"),
                "config": self.config.model_dump(mode="json"), "model": describe("model", self.weights),
                "working_pixel_m": {"planner": self.config.working_pixel_m, "network": NETWORK_PIXEL_M}}

    def _plan(self, req: dict, frames: Frames) -> dict:
        from multicup.planner.pipeline import plan

        unknown = set(req) - PLAN_FIELDS
        if unknown:
            raise WireError(f"unknown plan fields: {', '.join(sorted(map(str, unknown)))}")
        for key in ("deadline_ms", "sent_unix_s", "max_age_ms"):  # (read by peek; checked here)
            v = req.get(key)
            if v is not None and not (_is_number(v) and v > 0):
                raise InputError(f"{key} must be a positive number, got {v!r}")
        if (req.get("sent_unix_s") is None) != (req.get("max_age_ms") is None):
            raise InputError("sent_unix_s and max_age_ms go together: the sender's clock time and the request's maximum age")
        frame_id = req.get("frame_id", "")
        if isinstance(frame_id, bool) or not isinstance(frame_id, (str, int)):
            raise InputError(f"frame_id must be a string or an integer, got {type(frame_id).__name__}")
        obs = self._observation(req, frames)
        gripper = with_yaw_range(self._gripper(req.get("gripper")), req.get("yaw_range"), source="yaw_range")
        cfg = self._config(req, frames)
        instances = None
        if req.get("instances") is not None:
            instances = decode_array(req["instances"], "instances", 2, frames)
        mask = decode_array(req["mask"], "mask", 2, frames) if req.get("mask") is not None else None
        src = req.get("affordance", "model")
        sent = decode_array(src, "affordance", 2, frames) if isinstance(src, dict) else None
        frames.check_all_taken()  # every array is decoded: a frame no field names is the sender's bug (before any work)
        t_aff = time.perf_counter()
        aff, boundary, desc = self._affordance(src, sent, mask, obs)
        affordance_ms = (time.perf_counter() - t_aff) * 1e3
        result = plan(obs, aff, gripper, cfg, boundary=boundary, instances=instances)
        doc = plan_document(result, gripper, {"affordance_source": desc})
        doc["frame_id"] = frame_id
        doc["active_cups_bitmask"] = doc["best"]["robot"]["active_cups_bitmask"] if doc["best"] is not None else None
        doc["affordance_ms"] = affordance_ms
        doc["inputs"] = _request_inputs(req, obs, gripper, src, sent is not None)
        return doc

    # -- the fields of a plan request --------------------------------------------------------------

    def _observation(self, req: dict, frames: Frames) -> Observation:
        if "depth" not in req:
            raise InputError("plan request has no depth")
        d = req["depth"]
        depth = decode_array(d, "depth", 2, frames)
        scale = d.get("scale", 1.0) if isinstance(d, dict) else 1.0
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not (np.isfinite(scale) and scale > 0):
            raise InputError(f"depth.scale must be a positive number of metres per unit, got {scale!r}")
        if depth.dtype.kind not in "fui" or depth.dtype == np.bool_:
            raise InputError(f"depth must be a float (metres) or integer (with scale) image, got {depth.dtype}")
        if depth.dtype != np.float32 or scale != 1:
            depth = (depth.astype(np.float64) * float(scale)).astype(np.float32)
        H, W = depth.shape
        intr = req.get("intrinsics")
        if isinstance(intr, dict):
            vals = {}
            for k in ("fx", "fy", "cx", "cy"):
                v = intr.get(k)
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    raise InputError(f"intrinsics.{k} must be a number (pixels), got {v!r}")
                vals[k] = float(v)
            K = Intrinsics(vals["fx"], vals["fy"], vals["cx"], vals["cy"], W, H)
        else:
            raise InputError("intrinsics must be a map with fx, fy, cx, cy (pixels)")
        T = req.get("T_world_camera")
        if T is None:
            return Observation(depth, K)
        T = _matrix(T, "T_world_camera", (4, 4), frames)
        return Observation(depth, K, T)

    def _gripper(self, g: Any) -> GripperSpec:
        if g is None:
            return self.default_gripper
        if isinstance(g, str):
            if g not in self._grippers:
                if g.endswith((".yaml", ".yml")) or "/" in g or "\\" in g:
                    raise ConfigError(f"gripper {g!r} looks like a file path: the service reads no files named in "
                                      "requests (the path would be on its machine); send the spec map (the YAML's "
                                      "keys), a preset name, or start the server with --gripper FILE")
                if g not in bundled_grippers():
                    known = sorted(set(bundled_grippers()) | set(self._grippers))
                    raise ConfigError(f"unknown gripper {g!r}: the service knows {known}, or send a spec map")
                self._grippers[g] = load_gripper(g)
            return self._grippers[g]
        if isinstance(g, dict):
            return gripper_from_dict(g, source="request")
        raise InputError(f"gripper must be a preset name or a spec map, got {type(g).__name__}")

    def _config(self, req: dict, frames: Frames) -> PlannerConfig:
        over = req.get("config") or {}
        if not isinstance(over, dict):
            raise InputError(f"config must be a map of PlannerConfig fields, got {type(over).__name__}")
        masked = req.get("mask") is not None
        if not over and req.get("workspace") is None and req.get("roi") is None and not masked:
            return self.config
        for k in over:
            if not isinstance(k, str):
                raise ConfigError(f"config keys must be PlannerConfig field names (strings), got {k!r}")
        for k, v in over.items():  # booleans are not numbers (JSON-ish inputs are strict)
            if isinstance(v, bool) and not isinstance(getattr(self.config, str(k), None), bool):
                raise ConfigError(f"invalid planner setting {k}: a number is expected, got {v!r}")
        kw = self.config.model_dump() | over
        if masked and "auto_workspace" not in over:  # the client's mask says where the workspace is
            kw["auto_workspace"] = False
        if req.get("workspace") is not None:
            kw["workspace_m"] = tuple(_matrix(req["workspace"], "workspace", (6,), frames).tolist())
        if req.get("roi") is not None:
            roi = req["roi"]
            if not (isinstance(roi, (list, tuple)) and len(roi) == 4
                    and all(isinstance(x, int) and not isinstance(x, bool) for x in roi)):
                raise InputError(f"roi must be 4 integers u0, v0, u1, v1, got {roi!r}")
            kw["roi_px"] = tuple(roi)
        return make_config(**kw)

    def _model_fn(self):
        if self._network is None:
            from multicup.affordance.source import maps_fn

            self._network = maps_fn("model", weights=self.weights)
        return self._network

    def _affordance(self, src: Any, sent: np.ndarray | None, mask: np.ndarray | None, obs: Observation):
        """The affordance (and boundary) of request field ``src``: the service's network, the analytic
        backend, or ``sent``, the map decoded from it; limited to ``mask``."""
        from multicup.affordance.source import describe, maps_fn
        from multicup.affordance.workspace import workspace_keep

        if mask is not None and mask.shape != obs.shape:
            raise InputError(f"mask is {mask.shape}, the depth is {obs.shape}")
        boundary = None
        if src == "model":
            maps = self._model_fn()(obs.depth, obs.intrinsics, obs.T_world_camera)
            aff, boundary, desc = maps.affordance, maps.boundary, describe("model", self.weights)
        elif src == "analytic":
            aff, desc = maps_fn("analytic")(obs.depth, obs.intrinsics, obs.T_world_camera).affordance, describe("analytic")
        elif sent is not None:
            aff = sent.astype(np.float32, copy=False)  # (plan() copies it)
            if aff.shape != obs.shape:
                raise InputError(f"affordance is {aff.shape}, the depth is {obs.shape}")
            desc = "affordance map sent with the request"
        else:
            raise InputError(f"affordance must be 'model', 'analytic' or an array map, got {src!r}")
        if mask is not None:
            aff = np.where(workspace_keep(obs.depth, mask=mask), aff, np.float32(0))
        return aff, boundary, desc


def _matrix(v: Any, name: str, shape: tuple[int, ...], frames: Frames | None = None) -> np.ndarray:
    """A nested list (or a wire array) of numbers -> float64 array of ``shape``; InputError otherwise."""
    if isinstance(v, dict):
        a = decode_array(v, name, None, frames).astype(np.float64)
    else:
        def numbers(x):
            if isinstance(x, (list, tuple)):
                return all(numbers(y) for y in x)
            return isinstance(x, (int, float)) and not isinstance(x, bool)

        if not numbers(v):
            raise InputError(f"{name} must hold numbers only")
        try:
            a = np.asarray(v, np.float64)
        except ValueError:
            raise InputError(f"{name} must be a {'x'.join(map(str, shape))} array, its rows are ragged") from None
    if a.shape != shape:
        raise InputError(f"{name} must be {'x'.join(map(str, shape))}, got shape {list(a.shape)}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name} must be finite")
    return a


def _request_inputs(req: dict, obs: Observation, gripper: GripperSpec, src, sent: bool) -> dict:
    """The reply's ``inputs`` entry: what the request gave (arrays by their shape and type, not their
    values), in the keys of ``plan.json``'s ``inputs`` where they mean the same."""
    d = req["depth"]
    wire_dtype = d.get("dtype") if isinstance(d, dict) else None
    K = obs.intrinsics
    return {
        "source": "multicup serve",
        "depth": f"sent, {wire_dtype}" if wire_dtype else "sent",
        "depth_scale": float(d.get("scale", 1.0)) if isinstance(d, dict) else 1.0,
        "camera_pose": "sent" if req.get("T_world_camera") is not None else None,
        "intrinsics_matrix": K.matrix.tolist(), "image_size": [K.width, K.height],
        "affordance": "sent" if sent else str(src), "mask": "sent" if req.get("mask") is not None else None,
        "instances": "sent" if req.get("instances") is not None else None,
        "workspace": req.get("workspace"), "roi": req.get("roi"), "config": req.get("config") or {},
        "yaw_range": req.get("yaw_range"), "gripper": gripper.name,
    }


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v)

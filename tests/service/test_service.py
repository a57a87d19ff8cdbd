"""``multicup serve`` and multicup.service.client over loopback: the same plans as in-process, structured errors
for malformed messages, bounded memory over many requests, clean shutdown. The server runs as a separate
process and is stopped by its PID."""

import os
import platform
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

zmq = pytest.importorskip("zmq", reason="the serve extra (pyzmq, msgpack) is not installed")
pytest.importorskip("msgpack", reason="the serve extra (pyzmq, msgpack) is not installed")

import multicup  # noqa: E402
from multicup.datasets.procedural import bin_scene, two_boxes_scene  # noqa: E402
from multicup.errors import InputError, ServiceError  # noqa: E402
from multicup.io.plan_document import plan_document, schema_errors  # noqa: E402
from multicup.service.client import Client  # noqa: E402
from multicup.service.wire import encode_array, pack, unpack  # noqa: E402


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rss_kb(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise RuntimeError("no VmRSS")


class Server:
    def __init__(self, *extra: str):
        self.address = f"tcp://127.0.0.1:{_free_port()}"
        self.proc = subprocess.Popen([sys.executable, "-m", "multicup.cli", "serve", "--bind", self.address, *extra],
                                     stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        line = self.proc.stderr.readline()  # blocks until the model is loaded and the socket bound
        self.lines.append(line)
        assert "listening on" in line, line
        threading.Thread(target=self._drain, daemon=True).start()

    def _drain(self):
        for line in self.proc.stderr:
            self.lines.append(line)

    def stop(self, sig=signal.SIGTERM) -> int:
        os.kill(self.proc.pid, sig)
        return self.proc.wait(timeout=30)


@pytest.fixture(scope="module")
def server():
    s = Server("--max-message-mb", "8")
    yield s
    if s.proc.poll() is None:
        assert s.stop() == 0
    assert any("stopped after" in line for line in s.lines)


@pytest.fixture(scope="module")
def scene():
    return bin_scene(seed=0)


def _strip(doc: dict) -> dict:
    return {k: v for k, v in doc.items()
            if k not in ("timing_ms", "frame_id", "active_cups_bitmask", "affordance_source", "service_ms",
                         "affordance_ms", "inputs")}


def test_health_and_metadata(server):
    with Client(server.address, timeout_s=20) as c:
        h = c.health()
        assert h["status"] == "ok" and h["version"] == multicup.__version__
        m = c.metadata()
        assert "two-cup" in m["grippers"] and m["default_gripper"] == "two-cup"
        assert m["config"]["voxel_size_m"] == 0.005 and "SG-U-Net++" in m["model"]


@pytest.mark.parametrize("gripper", ["two-cup", "four-cup"])
def test_a_plan_over_the_socket_equals_the_in_process_plan(server, scene, gripper):
    obs = scene.observation
    with Client(server.address, timeout_s=30) as c:
        doc = c.plan(obs.depth, obs.intrinsics, gripper=gripper, affordance=scene.affordance,
                     T_world_camera=obs.T_world_camera, frame_id="frame-7")
    local = plan_document(multicup.plan(obs, scene.affordance, gripper), multicup.load_gripper(gripper))
    assert doc["frame_id"] == "frame-7"
    assert doc["service_ms"] >= doc["timing_ms"]["total"] + doc["affordance_ms"] > 0
    assert schema_errors(doc) == []  # the reply is the plan document
    assert doc["inputs"]["source"] == "multicup serve" and doc["inputs"]["affordance"] == "sent"
    assert doc["inputs"]["image_size"] == [obs.intrinsics.width, obs.intrinsics.height] and doc["inputs"]["gripper"] == gripper
    assert _strip(doc) == _strip(local)  # best grasp, every alternative, counts, objects: the same numbers
    assert doc["active_cups_bitmask"] == doc["best"]["robot"]["active_cups_bitmask"]


def test_the_service_network_and_limits(server):
    s = two_boxes_scene()
    obs = s.observation
    with Client(server.address, timeout_s=30) as c:
        doc = c.plan(obs.depth, obs.intrinsics.matrix, T_world_camera=obs.T_world_camera)  # affordance: the network
        assert doc["mode"] in ("multi", "single") and "SG-U-Net++" in doc["affordance_source"]
        assert doc["service_ms"] >= doc["affordance_ms"] > 0 and schema_errors(doc) == []  # the network's time
        kw = dict(affordance=s.affordance, T_world_camera=obs.T_world_camera)
        free = c.plan(obs.depth, obs.intrinsics, **kw, config={"max_alternatives": 2})
        assert free["mode"] == "multi" and len(free["alternatives"]) <= 2
        # a box that cuts the right-hand box: every two-cup grasp overhangs it, a single cup remains
        box = [-0.1, -0.1, -0.1, 0.018, 0.1, 0.5]
        cut = c.plan(obs.depth, obs.intrinsics, **kw, workspace=box)
        assert cut["mode"] == "single"
        for g in [cut["best"], *cut["alternatives"]]:
            cups = np.asarray(g["cup_centers"])[np.asarray(g["active_cups"])]
            assert (cups[:, 0] <= 0.018).all()
        # a pixel region of the left half of the image: no active cup projects right of it
        roi = c.plan(obs.depth, obs.intrinsics, **kw, roi=[0, 0, 319, 479])
        T_cw = np.linalg.inv(obs.T_world_camera)
        for g in [roi["best"], *roi["alternatives"]]:
            cups = np.asarray(g["cup_centers"])[np.asarray(g["active_cups"])]
            vu = obs.intrinsics.project(cups @ T_cw[:3, :3].T + T_cw[:3, 3])
            assert (vu[:, 1] <= 319.5).all()
        nothing = c.plan(obs.depth, obs.intrinsics, **kw, workspace=[5, 5, 5, 6, 6, 6])
        assert nothing["mode"] == "none" and nothing["active_cups_bitmask"] is None
        # millimetre depth with its scale: the same plan as metres
        mm = np.round(obs.depth * 1000).astype(np.uint16)
        a = c.plan(mm, obs.intrinsics, **kw, depth_scale=0.001)
        b = c.plan(mm.astype(np.float32) * np.float32(0.001), obs.intrinsics, **kw)
        assert _strip(a) == _strip(b)


def _raw(address: str, frames: list[bytes], timeout_s: float = 20) -> dict:
    ctx = zmq.Context.instance()
    s = ctx.socket(zmq.REQ)
    s.setsockopt(zmq.LINGER, 0)
    s.setsockopt(zmq.RCVTIMEO, int(timeout_s * 1000))
    s.connect(address)
    try:
        s.send_multipart(frames)
        return unpack(s.recv())
    finally:
        s.close(0)


def _plan_msg(**over) -> dict:
    d = np.full((8, 8), 0.6, np.float32)
    msg = {"verb": "plan", "depth": encode_array(d), "intrinsics": {"fx": 500.0, "fy": 500.0, "cx": 3.5, "cy": 3.5},
           "affordance": encode_array(np.ones((8, 8), np.float32))}
    msg.update(over)
    return msg


_DEPTH_BYTES = np.full((8, 8), 0.6, np.float32).tobytes()


def _framed(k) -> dict:
    """An 8x8 float32 array sent in frame ``k``."""
    return {"frame": k, "dtype": "<f4", "shape": [8, 8]}


BAD = [
    ("not msgpack", [b"\xc1\xc1garbage"], "MalformedMessage"),
    ("empty", [b""], "MalformedMessage"),
    ("truncated", [pack(_plan_msg())[:40]], "MalformedMessage"),
    ("a list", [b"\x93\x01\x02\x03"], "MalformedMessage"),
    ("two frames", [pack({"verb": "health"}), b"x"], "MalformedMessage"),
    ("no verb", [pack({"x": 1})], "MalformedMessage"),
    ("unknown verb", [pack({"verb": "dance"})], "MalformedMessage"),
    ("unknown field", [pack(_plan_msg(colour=1))], "MalformedMessage"),
    ("health with a field", [pack({"verb": "health", "verbose": True})], "MalformedMessage"),
    ("no depth", [pack({"verb": "plan", "intrinsics": {}})], "InputError"),
    ("depth bytes short", [pack(_plan_msg(depth={"data": b"\0" * 10, "dtype": "float32", "shape": [8, 8]}))],
     "MalformedMessage"),
    ("depth dtype", [pack(_plan_msg(depth={"data": b"\0" * 64, "dtype": "complex64", "shape": [8, 8]}))],
     "MalformedMessage"),
    ("depth shape", [pack(_plan_msg(depth={"data": b"", "dtype": "float32", "shape": [-1, 8]}))], "MalformedMessage"),
    ("depth 3-D", [pack(_plan_msg(depth={"data": b"\0" * 256, "dtype": "float32", "shape": [8, 8, 1]}))],
     "MalformedMessage"),
    ("claims a huge array", [pack(_plan_msg(depth={"data": b"", "dtype": "float32", "shape": [100000, 100000]}))],
     "MalformedMessage"),
    ("fx a bool", [pack(_plan_msg(intrinsics={"fx": True, "fy": 500.0, "cx": 3.5, "cy": 3.5}))], "InputError"),
    ("fx a string", [pack(_plan_msg(intrinsics={"fx": "abc", "fy": 500.0, "cx": 3.5, "cy": 3.5}))], "InputError"),
    ("ragged pose", [pack(_plan_msg(T_world_camera=[[1, 0, 0, 0], [0, 1, 0]]))], "InputError"),
    ("pose not rigid", [pack(_plan_msg(T_world_camera=(np.eye(4) * 2).tolist()))], "InputError"),
    ("unknown setting", [pack(_plan_msg(config={"voxel": 1}))], "ConfigError"),
    ("bool setting", [pack(_plan_msg(config={"voxel_size_m": True}))], "ConfigError"),
    ("bytes setting name", [pack(_plan_msg(config={b"voxel_size_m": 0.005}))], "ConfigError"),
    ("bad workspace", [pack(_plan_msg(workspace=[0, 0, 0, 1]))], "InputError"),
    ("bad roi", [pack(_plan_msg(roi=[0, 0, 1.5, 2]))], "InputError"),
    ("unknown gripper", [pack(_plan_msg(gripper="nine-cup"))], "ConfigError"),
    ("impossible gripper", [pack(_plan_msg(gripper={"name": "x", "cups_m": [[0.01, 0, 0], [-0.01, 0, 0]],
                                                     "cup_radius_m": 0.02}))], "ConfigError"),
    ("affordance shape", [pack(_plan_msg(affordance=encode_array(np.ones((4, 4), np.float32))))], "InputError"),
    ("affordance source", [pack(_plan_msg(affordance="oracle"))], "InputError"),
    ("intrinsics without cy", [pack(_plan_msg(intrinsics={"fx": 500.0, "fy": 500.0, "cx": 3.5}))], "InputError"),
    ("scale a bool", [pack(_plan_msg(depth=encode_array(np.full((8, 8), 0.6, np.float32)) | {"scale": True}))],
     "InputError"),
    ("frame_id a map", [pack(_plan_msg(frame_id={"a": 1}))], "InputError"),
    # arrays in frames of their own (multicup.service.wire)
    ("frame missing", [pack(_plan_msg(depth=_framed(1)))], "MalformedMessage"),
    ("frame index 0", [pack(_plan_msg(depth=_framed(0))), _DEPTH_BYTES], "MalformedMessage"),
    ("frame index a bool", [pack(_plan_msg(depth=_framed(True))), _DEPTH_BYTES], "MalformedMessage"),
    ("frame short", [pack(_plan_msg(depth=_framed(1))), _DEPTH_BYTES[:100]], "MalformedMessage"),
    ("frame named twice", [pack(_plan_msg(depth=_framed(1), affordance=_framed(1))), _DEPTH_BYTES], "MalformedMessage"),
    ("frame left over", [pack(_plan_msg(depth=_framed(1))), _DEPTH_BYTES, _DEPTH_BYTES], "MalformedMessage"),
    ("data and frame", [pack(_plan_msg(depth=_framed(1) | {"data": _DEPTH_BYTES})), _DEPTH_BYTES], "MalformedMessage"),
    ("frames over the limit", [pack(_plan_msg())] + [b"\0" * (3 * 1024 * 1024)] * 3, "MalformedMessage"),
    ("too many frames", [pack(_plan_msg())] + [b""] * 5000, "MalformedMessage"),
]


def test_malformed_messages_get_structured_errors_and_the_server_stays_healthy(server):
    for name, frames, kind in BAD:
        reply = _raw(server.address, frames)
        assert "error" in reply, name
        assert reply["error"]["type"] == kind, (name, reply)
        assert reply["error"]["message"], name
    with Client(server.address, timeout_s=20) as c:
        assert c.health()["status"] == "ok"
        with pytest.raises(ServiceError, match="InputError") as e:
            c.request({"verb": "plan", "intrinsics": {}})
        assert e.value.kind == "InputError"


def test_arrays_in_frames_of_their_own_plan_as_arrays_inside_the_map(server):
    inline = _raw(server.address, [pack(_plan_msg(config={"single_cup_only": True}))])
    d, a = np.full((8, 8), 0.6, np.float32), np.ones((8, 8), np.float32)
    framed = _raw(server.address, [pack(_plan_msg(depth=_framed(2), affordance=_framed(1), config={"single_cup_only": True})),
                                   a.tobytes(), d.tobytes()])
    assert "error" not in inline and "error" not in framed, (inline, framed)
    assert _strip(inline) == _strip(framed)


def test_the_client_sends_large_arrays_in_frames_and_small_ones_inline():
    from multicup.service.wire import FRAME_MIN_BYTES, Frames, WireError, decode_array

    frames: list = []
    big = np.arange(FRAME_MIN_BYTES // 4, dtype=np.float32)
    small = np.arange(10, dtype=np.int32)
    eb, es = encode_array(big, frames), encode_array(small, frames)
    assert eb["frame"] == 1 and "data" not in eb and len(frames) == 1 and "data" in es
    f = Frames(frames)
    got = decode_array(eb, "big", 1, f)
    assert np.array_equal(got, big) and np.array_equal(decode_array(es, "small", 1, f), small)
    assert not got.flags.writeable  # (on the sender's own bytes here, on ZeroMQ's frame in the service)
    f.check_all_taken()
    # a frame at an odd address comes back as an aligned copy, read-only too
    odd = memoryview(bytearray(b"\0" + big.tobytes()))[1:]
    a = decode_array({"frame": 1, "dtype": "<f4", "shape": [len(big)]}, "odd", 1, Frames([odd]))
    assert a.flags.aligned and not a.flags.writeable and np.array_equal(a, big)
    with pytest.raises(WireError, match="frame\\(s\\) 1, 2, 3, 4, 5 and 2 more"):
        Frames([b""] * 7).check_all_taken()


def test_a_message_over_the_limit_is_dropped_not_fatal(server):
    big = _plan_msg(pad=b"\0" * (9 * 1024 * 1024))  # over the test server's 8 MB
    with Client(server.address, timeout_s=2) as c:
        with pytest.raises(ServiceError) as e:
            c.request(big)
        assert e.value.kind == "Timeout"
    with Client(server.address, timeout_s=20) as c:
        assert c.health()["status"] == "ok"


def test_many_requests_and_concurrent_clients_keep_memory_bounded(server):
    s = two_boxes_scene()
    obs = s.observation
    kw = dict(affordance=s.affordance, T_world_camera=obs.T_world_camera)
    with Client(server.address, timeout_s=30) as c:
        ref = c.plan(obs.depth, obs.intrinsics, **kw)
        for _ in range(50):  # warm-up
            c.plan(obs.depth, obs.intrinsics, **kw)
        rss0 = _rss_kb(server.proc.pid)
        for i in range(500):
            doc = c.plan(obs.depth, obs.intrinsics, frame_id=i, **kw)
            assert doc["frame_id"] == i
        assert _strip(doc) == _strip(ref)
    failures = []

    def worker(k):
        try:
            with Client(server.address, timeout_s=60) as cc:
                for j in range(25):
                    d = cc.plan(obs.depth, obs.intrinsics, frame_id=f"{k}-{j}", **kw)
                    if d["frame_id"] != f"{k}-{j}" or _strip(d) != _strip(ref):
                        failures.append((k, j))
        except Exception as exc:  # noqa: BLE001
            failures.append((k, repr(exc)))

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert failures == []
    rss1 = _rss_kb(server.proc.pid)
    assert rss1 <= 1.10 * rss0, (rss0, rss1)


def _minor_faults(pid: int) -> int:
    with open(f"/proc/{pid}/stat") as f:
        return int(f.read().rsplit(")", 1)[1].split()[7])  # minflt, the 10th field


@pytest.mark.skipif(not os.path.exists("/proc/self/stat") or platform.libc_ver()[0] != "glibc",
                    reason="counts glibc's page faults through /proc")
def test_the_server_keeps_its_memory_between_requests(server, scene):
    # multicup serve keeps what it frees (multicup.service.allocator): after warm-up a request reuses the
    # pages of the last one. With glibc's defaults a 640x480 request faulted 3300-6900 pages (13-27 MB
    # unmapped and faulted in again each time); kept, 6-14.
    obs = scene.observation
    with Client(server.address, timeout_s=30) as c:
        for _ in range(3):
            c.plan(obs.depth, obs.intrinsics, affordance=scene.affordance, T_world_camera=obs.T_world_camera)
        f0 = _minor_faults(server.proc.pid)
        for _ in range(5):
            c.plan(obs.depth, obs.intrinsics, affordance=scene.affordance, T_world_camera=obs.T_world_camera)
        per_request = (_minor_faults(server.proc.pid) - f0) / 5
    assert per_request < 500, per_request


def test_client_errors_without_a_server():
    with pytest.raises(InputError, match="timeout_s"):
        Client("tcp://127.0.0.1:1", timeout_s=0)
    with Client(f"tcp://127.0.0.1:{_free_port()}", timeout_s=0.3) as c:
        t = time.perf_counter()
        with pytest.raises(ServiceError) as e:
            c.health()
        assert e.value.kind == "Timeout" and time.perf_counter() - t < 5
        with pytest.raises(ServiceError):  # the socket was renewed: another request is allowed
            c.health()
    with pytest.raises(InputError, match="intrinsics"):
        with Client(f"tcp://127.0.0.1:{_free_port()}", timeout_s=0.3) as c:
            c.plan(np.zeros((4, 4), np.float32), np.eye(2))


def test_sigint_stops_the_server_cleanly_and_its_default_gripper_is_used():
    s = Server("--gripper", "four-cup")
    sc = two_boxes_scene()
    with Client(s.address, timeout_s=30) as c:
        assert c.health()["status"] == "ok"
        doc = c.plan(sc.observation.depth, sc.observation.intrinsics, affordance=sc.affordance)  # no gripper given
        assert doc["gripper"] == "four-cup" and len(doc["best"]["active_cups"]) == 4
    assert s.stop(signal.SIGINT) == 0


def test_a_busy_address_is_one_line_exit_2():
    s = Server()
    try:
        r = subprocess.run([sys.executable, "-m", "multicup.cli", "serve", "--bind", s.address], capture_output=True,
                           text=True, timeout=120)
        assert r.returncode == 2
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and "cannot listen on" in lines[0], r.stderr
    finally:
        assert s.stop() == 0


def test_a_yaw_range_over_the_socket(server):
    s = two_boxes_scene()
    obs = s.observation
    kw = dict(affordance=s.affordance, T_world_camera=obs.T_world_camera, gripper="four-cup")
    with Client(server.address, timeout_s=30) as c:
        doc = c.plan(obs.depth, obs.intrinsics, yaw_range=(-45, 45), **kw)
        assert schema_errors(doc) == []
        for g in [doc["best"], *doc["alternatives"]]:
            assert g["robot"]["yaw_in_range"] and -45 - 1e-6 <= g["robot"]["tcp_mm_euler_zyx_deg"]["a"] <= 45 + 1e-6
        with pytest.raises(ServiceError, match="yaw_range") as e:
            c.plan(obs.depth, obs.intrinsics, yaw_range=(50, -50), **kw)
        assert e.value.kind == "ConfigError"
        with pytest.raises(ServiceError, match="ROI .* wholly outside") as e:
            c.plan(obs.depth, obs.intrinsics, roi=(900, 0, 950, 10), **kw)
        assert e.value.kind == "InputError" and c.health()["status"] == "ok"


def test_a_file_gripper_is_listed_and_a_path_in_a_request_is_refused_with_the_reason(tmp_path):
    from multicup.gripper import gripper_from_dict
    from multicup.service.handler import PlanService

    spec = gripper_from_dict({"name": "mine", "cup_radius_m": 0.01, "cups_m": [[0.03, 0, 0], [0, 0, 0], [-0.03, 0, 0]]})
    svc = PlanService(spec, load_model=False)
    meta = unpack(svc.handle(pack({"verb": "metadata"})))
    assert "mine" in meta["grippers"] and meta["default_gripper"] == "mine"
    assert meta["default_gripper_spec"]["cups_m"][1] == [0.0, 0.0, 0.0]
    s = two_boxes_scene()
    obs = s.observation
    req = {"verb": "plan", "depth": encode_array(obs.depth), "intrinsics": {"fx": obs.intrinsics.fx,
           "fy": obs.intrinsics.fy, "cx": obs.intrinsics.cx, "cy": obs.intrinsics.cy},
           "affordance": encode_array(s.affordance.astype(np.float32)), "T_world_camera": obs.T_world_camera.tolist()}
    doc = unpack(svc.handle(pack(req | {"gripper": "mine"})))
    assert doc["gripper"] == "mine" and doc["mode"] == "multi" and schema_errors(doc) == []
    err = unpack(svc.handle(pack(req | {"gripper": str(tmp_path / "g.yaml")})))["error"]
    assert err["type"] == "ConfigError" and "looks like a file path" in err["message"]
    err = unpack(svc.handle(pack(req | {"gripper": "nope"})))["error"]
    assert "the service knows" in err["message"] and "mine" in err["message"]

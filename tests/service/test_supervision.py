"""A service a cell can supervise: health answered while a plan runs, stale requests dropped, one server
per ipc:// path."""

from __future__ import annotations

import socket
import threading
import time

import pytest

pytest.importorskip("zmq", reason="the serve extra (pyzmq, msgpack) is not installed")
pytest.importorskip("msgpack", reason="the serve extra (pyzmq, msgpack) is not installed")

import zmq  # noqa: E402

from multicup.datasets.procedural import bin_scene, two_boxes_scene  # noqa: E402
from multicup.errors import MulticupError, ServiceError  # noqa: E402
from multicup.service.client import Client  # noqa: E402
from multicup.service.handler import PlanService  # noqa: E402
from multicup.service.server import serve  # noqa: E402
from multicup.service.wire import encode_array, pack, unpack  # noqa: E402

pytestmark = pytest.mark.usefixtures("no_process_left")  # (tests/conftest.py: checked by PID)

SLOW = {"angle_step_deg": 0.8}  # two-cup on the bench's bin: about a second on the project's 2-core box


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ThreadServer:
    def __init__(self, bind: str):
        self.bind, self.stop, ready = bind, threading.Event(), threading.Event()
        self.service = PlanService(load_model=False)
        self.error: list = []

        def run():
            try:
                serve(bind, self.service, self.stop, ready=ready, log=lambda _: None)
            except BaseException as exc:  # noqa: BLE001 (reported by the test)
                self.error.append(exc)
                ready.set()

        self.thread = threading.Thread(target=run, daemon=True)
        self.thread.start()
        ready.wait(30)

    def close(self):
        self.stop.set()
        self.thread.join(60)


@pytest.fixture(scope="module")
def srv():
    s = ThreadServer(f"tcp://127.0.0.1:{_free_port()}")
    assert not s.error
    yield s
    s.close()


@pytest.fixture(scope="module")
def plan_msg():
    s = bin_scene(seed=0)
    o = s.observation
    return {"verb": "plan", "depth": encode_array(o.depth), "affordance": encode_array(s.affordance.astype("float32")),
            "intrinsics": {"fx": o.intrinsics.fx, "fy": o.intrinsics.fy, "cx": o.intrinsics.cx, "cy": o.intrinsics.cy},
            "T_world_camera": o.T_world_camera.tolist(), "config": SLOW}


def _req(address: str):
    ctx = zmq.Context.instance()
    sock = ctx.socket(zmq.REQ)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(address)
    return sock


def test_health_is_answered_while_a_plan_runs(srv, plan_msg):
    a = _req(srv.bind)
    a.send(pack(plan_msg))
    time.sleep(0.3)  # the plan has started
    with Client(srv.bind, timeout_s=5) as c:
        t0 = time.perf_counter()
        h = c.health()
        health_s = time.perf_counter() - t0
    assert h["planning_s"] is not None and h["planning_s"] > 0  # busy, not hung
    assert a.poll(0) == 0, "the plan should still be running when health answers"
    assert a.poll(60_000)
    doc = unpack(a.recv())
    assert doc["mode"] == "multi" and doc["timing_ms"]["total"] / 1e3 > health_s
    a.close()
    with Client(srv.bind, timeout_s=5) as c:
        assert c.health()["planning_s"] is None


def test_a_stale_request_is_dropped_with_expired_and_costs_the_next_client_nothing(srv, plan_msg):
    a, b = _req(srv.bind), _req(srv.bind)
    a.send(pack(plan_msg))
    time.sleep(0.2)
    b.send(pack(plan_msg | {"deadline_ms": 50}))  # waits behind a's plan for longer than 50 ms
    assert a.poll(60_000) and "mode" in unpack(a.recv())
    assert b.poll(10_000)
    err = unpack(b.recv())["error"]
    assert err["type"] == "Expired" and "past its deadline" in err["message"]
    for s in (a, b):
        s.close()


def test_a_client_that_gave_up_does_not_block_the_next(srv, plan_msg):
    a = _req(srv.bind)
    a.send(pack(plan_msg))
    time.sleep(0.2)
    o = two_boxes_scene().observation
    with Client(srv.bind, timeout_s=0.3) as quick:
        with pytest.raises(ServiceError) as e:  # times out behind a's plan; its request has deadline_ms = 300
            quick.plan(o.depth, o.intrinsics, affordance="analytic", T_world_camera=o.T_world_camera)
        assert e.value.kind == "Timeout"
    errors_before = srv.service.errors
    assert a.poll(60_000) and "mode" in unpack(a.recv())
    a.close()
    t0 = time.perf_counter()
    with Client(srv.bind, timeout_s=30) as c:
        s = two_boxes_scene()
        doc = c.plan(o.depth, o.intrinsics, affordance=s.affordance, T_world_camera=o.T_world_camera)
    assert doc["mode"] == "multi"
    assert srv.service.errors == errors_before + 1  # the abandoned request: expired, not planned
    assert time.perf_counter() - t0 < doc["timing_ms"]["total"] / 1e3 + 5.0


def test_bad_deadline_fields_name_the_field(srv, plan_msg):
    with Client(srv.bind, timeout_s=10) as c:
        for bad, word in (({"deadline_ms": -5}, "deadline_ms"), ({"sent_unix_s": 1.0}, "go together"),
                          ({"max_age_ms": "soon", "sent_unix_s": 1.0}, "max_age_ms")):
            with pytest.raises(ServiceError, match=word):
                c.request(plan_msg | {"config": {}} | bad)
        assert c.health()["status"] == "ok"  # (the same client keeps working)
        with pytest.raises(ServiceError, match="Expired"):
            c.request(plan_msg | {"config": {}, "sent_unix_s": time.time() - 10.0, "max_age_ms": 1000})


def test_one_server_per_ipc_path_and_its_files_go_at_exit(tmp_path):
    path = tmp_path / "mc.sock"
    first = ThreadServer(f"ipc://{path}")
    assert not first.error and path.exists()
    second = ThreadServer(f"ipc://{path}")
    assert second.error and isinstance(second.error[0], MulticupError)
    assert "another multicup serve" in str(second.error[0])
    with Client(f"ipc://{path}", timeout_s=5) as c:
        assert c.health()["status"] == "ok"  # the first still serves
    first.close()
    assert not path.exists() and not (tmp_path / "mc.sock.lock").exists()
    path.write_text("")  # a socket file left by a killed server: removed, then bound
    again = ThreadServer(f"ipc://{path}")
    assert not again.error
    again.close()

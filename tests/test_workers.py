"""Worker pools die with their parent (SIGKILL included) and SIGTERM stops a run as Ctrl-C does."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from tests.conftest import child_pids

pytestmark = [pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc to find the workers"),
              pytest.mark.usefixtures("no_process_left")]

PARENT = textwrap.dedent("""
    import os, sys, time
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context
    from multiprocessing.managers import SyncManager
    from multicup.workers import die_with_parent

    def pid_then_sleep(_):
        time.sleep(600)

    if __name__ == "__main__":
        ctx = get_context("spawn")
        manager = SyncManager(ctx=ctx)
        manager.start(die_with_parent, (os.getpid(),))
        pool = ProcessPoolExecutor(2, mp_context=ctx, initializer=die_with_parent, initargs=(os.getpid(),))
        futures = [pool.submit(pid_then_sleep, k) for k in range(2)]
        time.sleep(3)
        print(" ".join(str(p) for p in [*pool._processes, manager._process.pid]), flush=True)
        time.sleep(600)
""")


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _wait_gone(pids: list[int], timeout_s: float) -> list[int]:
    deadline = time.time() + timeout_s
    while time.time() < deadline and any(_alive(p) for p in pids):
        time.sleep(0.1)
    return [p for p in pids if _alive(p)]


def test_pool_workers_and_the_manager_die_when_the_parent_is_killed(tmp_path):
    script = tmp_path / "parent.py"
    script.write_text(PARENT)
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True, start_new_session=True)
    try:
        pids = [int(x) for x in proc.stdout.readline().split()]
        assert len(pids) == 3 and all(_alive(p) for p in pids)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        assert _wait_gone(pids, 10.0) == []  # PR_SET_PDEATHSIG: at once; the watch thread: within a second
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def test_sigterm_stops_scenes_generate_like_ctrl_c_and_it_resumes(tmp_path):
    out = tmp_path / "s"
    cmd = [sys.executable, "-m", "multicup.cli", "scenes", "generate", "--n", "6", "--workers", "2",
           "--width", "64", "--height", "48", "--min-objects", "1", "--max-objects", "2", "--out", str(out)]
    proc = subprocess.Popen([*cmd[:6], "200", *cmd[7:]], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        deadline = time.time() + 90
        while time.time() < deadline and len(list(out.glob("scene_*.json"))) < 2:
            time.sleep(0.2)
        workers = sorted(child_pids(proc.pid))
        assert workers, "the pool had not started"
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=60)
        err = proc.stderr.read()
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert rc == 143, err
    lines = [x for x in err.strip().splitlines() if "multicup" in x]  # (the progress bar shares stderr)
    assert len(lines) == 1 and "terminated (SIGTERM)" in lines[0] and "Traceback" not in err
    assert _wait_gone(workers, 10.0) == []
    n_after = len(list(out.glob("scene_*.json")))
    time.sleep(1.5)
    assert len(list(out.glob("scene_*.json"))) == n_after  # nothing writes on
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert len(list(out.glob("scene_*.json"))) >= 6


def test_the_pid_check_sees_a_child_left_behind():
    before = child_pids()
    proc = subprocess.Popen(["sleep", "30"])
    try:
        assert child_pids() - before == {proc.pid}
    finally:
        proc.kill()
        proc.wait()
    assert proc.pid not in child_pids()

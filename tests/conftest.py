import os
from pathlib import Path

import pytest

SHARED_DATA = Path(os.environ.get("MULTICUP_SHARED_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    return SHARED_DATA


@pytest.fixture(scope="session")
def fcn_dir() -> Path:
    d = SHARED_DATA / "suction_fcn_demo"
    if not (d / "test-image.depth.png").exists():
        pytest.skip(f"Suction FCN demo data not found at {d} (set MULTICUP_SHARED_DATA)")
    return d


def write_frame_files(d: Path) -> Path:
    """A good 640x480 frame (two boxes) as the CLI reads it, written into ``d``: depth ``depth.npy`` (metres)
    and ``depth.png`` (16-bit, 0.1 mm), intrinsics ``K.txt``, camera pose ``pose.txt``, affordance ``aff.npy``."""
    import numpy as np
    from PIL import Image

    import multicup.datasets.procedural as P

    s = P.two_boxes_scene()
    np.save(d / "depth.npy", s.observation.depth)
    Image.fromarray(np.rint(s.observation.depth * 10000).astype(np.uint16)).save(d / "depth.png")
    np.savetxt(d / "K.txt", s.observation.intrinsics.matrix)
    np.savetxt(d / "pose.txt", s.observation.T_world_camera)
    np.save(d / "aff.npy", s.affordance)
    return d


@pytest.fixture(scope="session", autouse=True)
def _every_plan_document_follows_the_schema(tmp_path_factory):
    """After the session: every ``plan.json`` the tests had multicup write (one with the ``format`` key;
    the hand-made files of the bad-input tests have none) validates against the shipped schema."""
    yield
    import json

    from multicup.io.plan_document import schema_errors

    bad = []
    for path in sorted(tmp_path_factory.getbasetemp().rglob("plan.json")):
        try:
            doc = json.loads(path.read_text())
        except (ValueError, OSError):  # (a bad-input test's folder named plan.json, or a half file it made)
            continue
        if isinstance(doc, dict) and "format" in doc:
            bad += [f"{path}: {e}" for e in schema_errors(doc, limit=3)]
    assert not bad, "plan documents that break plan.schema.json:\n" + "\n".join(bad[:20])


def child_pids(pid: int | None = None) -> set[int]:
    """The living (not zombie) child processes of ``pid`` (default: this one), from ``/proc`` (empty elsewhere)."""
    pid = os.getpid() if pid is None else pid
    out = set()
    proc = Path("/proc")
    if not proc.is_dir():
        return out
    for p in proc.iterdir():
        if p.name.isdigit():
            try:
                fields = (p / "stat").read_text().rsplit(")", 1)[1].split()
            except (OSError, IndexError):
                continue
            if int(fields[1]) == pid and fields[0] != "Z":
                out.add(int(p.name))
    return out


@pytest.fixture
def no_process_left():
    """The test leaves no child process of the test run alive (checked by PID, after a short grace)."""
    import time

    before = child_pids()
    yield
    deadline = time.time() + 5.0
    while (left := child_pids() - before) and time.time() < deadline:
        time.sleep(0.1)
    assert not left, f"processes left behind: {sorted(left)}"

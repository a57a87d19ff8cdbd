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

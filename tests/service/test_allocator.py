"""``keep_freed_memory``: glibc takes both thresholds, and bad thresholds are refused by name."""

import platform
import subprocess
import sys

import pytest

from multicup.errors import ConfigError
from multicup.service.allocator import keep_freed_memory

@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc's mallopt only")
def test_glibc_takes_the_thresholds():
    # in a child process: the setting is the whole process's (the pages it saves are counted in
    # tests/service/test_service.py, on the server)
    r = subprocess.run([sys.executable, "-c", "from multicup.service.allocator import keep_freed_memory as k; print(k())"],
                       capture_output=True, text=True, check=True)
    assert r.stdout.strip() == "True"


@pytest.mark.parametrize("kw, match", [({"mmap_threshold_bytes": 0}, "mmap_threshold_bytes"),
                                       ({"trim_threshold_bytes": -1}, "trim_threshold_bytes"),
                                       ({"trim_threshold_bytes": 1.5}, "positive integer"),
                                       ({"mmap_threshold_bytes": True}, "positive integer"),
                                       ({"mmap_threshold_bytes": 2**31}, "below 2")])
def test_bad_thresholds_are_refused_by_name(kw, match):
    with pytest.raises(ConfigError, match=match):
        keep_freed_memory(**kw)

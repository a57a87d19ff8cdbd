"""``keep_freed_memory``: glibc takes both thresholds, a system without ``mallopt`` is left alone, and bad
thresholds are refused by name."""

import platform
import subprocess
import sys

import pytest

import multicup.service.allocator as allocator
from multicup.errors import ConfigError
from multicup.service.allocator import keep_freed_memory


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc's mallopt only")
def test_glibc_takes_the_thresholds():
    # in a child process: the setting is the whole process's (the pages it saves are counted in
    # tests/service/test_service.py, on the server)
    r = subprocess.run([sys.executable, "-c", "from multicup.service.allocator import keep_freed_memory as k; print(k())"],
                       capture_output=True, text=True, check=True)
    assert r.stdout.strip() == "True"


def test_without_mallopt_nothing_is_done(monkeypatch):
    monkeypatch.setattr(allocator.sys, "platform", "darwin")
    assert keep_freed_memory() is False

    def no_libc(name):
        raise OSError("no C library")

    monkeypatch.setattr(allocator.sys, "platform", "linux")
    monkeypatch.setattr(allocator.ctypes, "CDLL", no_libc)
    assert keep_freed_memory() is False


@pytest.mark.parametrize("kw, match", [({"mmap_threshold_bytes": 0}, "mmap_threshold_bytes"),
                                       ({"trim_threshold_bytes": -1}, "trim_threshold_bytes"),
                                       ({"trim_threshold_bytes": 1.5}, "positive integer"),
                                       ({"mmap_threshold_bytes": True}, "positive integer"),
                                       ({"mmap_threshold_bytes": 2**31}, "below 2")])
def test_bad_thresholds_are_refused_by_name(kw, match):
    with pytest.raises(ConfigError, match=match):
        keep_freed_memory(**kw)

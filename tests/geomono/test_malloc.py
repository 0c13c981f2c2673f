import platform
import subprocess
import sys
import textwrap

import pytest

import geomono.malloc as malloc

GLIBC = platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"

# Allocates and writes an 8 MB and a 2 MB array, frees them, 50 times (what a detector's activations do
# every frame), and prints whether the setting was applied and the page faults the loop took.
_FAULTS = textwrap.dedent(
    """
    import resource, sys
    import numpy as np
    from geomono.malloc import keep_freed_memory
    applied = keep_freed_memory()

    def frame():
        a = np.ones(1 << 20)  # 8 MB, written
        b = np.ones(1 << 18)  # 2 MB on top of it, freed first
        del b, a

    frame()  # the first one takes its pages either way
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(50):
        frame()
    print(int(applied), resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
    """
)


def _faults(env_value: str) -> tuple[int, int]:
    import os

    env = dict(os.environ, GEOMONO_KEEP_FREED_MEMORY=env_value)
    out = subprocess.run([sys.executable, "-c", _FAULTS], env=env, capture_output=True, text=True, check=True)
    applied, faults = out.stdout.split()
    return int(applied), int(faults)


@pytest.mark.skipif(not GLIBC, reason="glibc's mallopt only")
def test_keep_freed_memory_stops_the_page_faults_of_repeated_large_blocks():
    off_applied, off_faults = _faults("0")
    assert off_applied == 0
    if off_faults < 500:  # 1020 on the development VM's glibc 2.36
        pytest.skip(f"this glibc takes only {off_faults} page faults for the pattern without the setting")
    applied, faults = _faults("1")
    assert applied == 1
    assert faults < 100, (faults, off_faults)  # the blocks are reused: no fresh pages


def test_it_is_idempotent_and_can_be_turned_off(monkeypatch):
    monkeypatch.setattr(malloc, "_applied", None)
    monkeypatch.setenv(malloc.ENV, "0")
    assert malloc.keep_freed_memory() is False
    monkeypatch.setenv(malloc.ENV, "1")
    assert malloc.keep_freed_memory() is False  # the first call decided


def test_the_command_line_applies_it(monkeypatch):
    calls = []
    monkeypatch.setattr(malloc, "keep_freed_memory", lambda: calls.append(1) or True)
    from geomono.cli import main

    assert main([]) == 1  # no command: help, exit 1
    assert calls == [1]

"""The kernel cache's one-time compile: announced on stderr once, timed, then cached."""

import os
import subprocess
import sys

#: Compiles (or loads) one small kernel in a fresh interpreter; prints compile_seconds().
PROBE = """
import sys
import numpy as np
from drake_skin import jit
from drake_skin.controller.segment_mapper import stale_unchanged

if sys.argv[1:] == ["--quiet"]:
    jit.announce_compiles(False)
stale = np.zeros(3, bool)
stale_unchanged(0.0, np.zeros(3), 1.0, stale)
stale_unchanged(0.0, np.zeros(3), 1.0, stale)
print(jit.compile_seconds())
"""

ANNOUNCEMENT = "drake_skin: compiling the control kernels once (about "


def run_probe(cache_home, *argv: str) -> tuple[float, str]:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(cache_home)
    result = subprocess.run([sys.executable, "-c", PROBE, *argv], capture_output=True,
                            text=True, env=env, timeout=300, check=False)
    assert result.returncode == 0, result.stderr
    return float(result.stdout.split()[-1]), result.stderr


def test_a_compile_is_announced_once_and_timed_and_a_cached_run_is_silent(tmp_path):
    seconds, err = run_probe(tmp_path)
    assert err.count(ANNOUNCEMENT) == 1 and err.count("\n") == 1
    assert err.rstrip().endswith(" s); later runs start at once")
    assert seconds > 0
    seconds, err = run_probe(tmp_path)  # the same cache, now filled
    assert err == ""
    assert seconds == 0.0


def test_a_compile_can_be_left_unannounced_and_is_timed_all_the_same(tmp_path):
    seconds, err = run_probe(tmp_path, "--quiet")
    assert err == "" and seconds > 0

"""glibc keeps the memory an evaluation frees (tuner.heap): a freed array's pages are reused,
not faulted in again. Each case runs in a fresh interpreter: the setting is per process."""

from __future__ import annotations

import os
import subprocess
import sys

# an evaluation's pattern, 50 times: arrays of 0.6-2.4 MB made, stacked and freed (with
# glibc's defaults ~2000 pages fault in again each time)
PROBE = """
import resource
import numpy as np
import tuner

def evaluation():
    parts = [np.ones(74_000 * (i + 1)) for i in range(4)]
    return float(np.vstack([p[:74_000] for p in parts]).sum())

evaluation()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(50):
    evaluation()
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def faults(**env: str) -> int:
    clean = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    out = subprocess.run(
        [sys.executable, "-c", PROBE], env=clean | env, capture_output=True, text=True, check=True
    )
    return int(out.stdout)


def test_freed_arrays_are_reused() -> None:
    # glibc's defaults (kept where the environment sets MALLOC_* itself) fault the freed
    # pages in again: the probe tells the two apart
    assert faults(MALLOC_ARENA_MAX="8") > 25_000
    assert faults() < 1_000

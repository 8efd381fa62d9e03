"""The process's memory allocator: glibc's malloc keeps freed memory for reuse.

An evaluation allocates and frees arrays of 0.1-10 MB (a tracking response is 74000 points).
By default glibc maps each from the kernel afresh (or regrows its heap) and gives it back
when freed, so every page faults in again: 709 000 minor faults in one optimised
feed-forward tune of the README, about 1 us each on this project's machine (0.64 s for
658 000 fewer), 37 % of the tune. Arrays up to 32 MB (glibc's largest setting) then come
from the heap, and up to 256 MB of its free top stays mapped: 51 000 faults, the same peak
memory. Dask's nanny sets MALLOC_TRIM_THRESHOLD_ for its workers, which counts as explicit
here: the README says how to give them these thresholds instead.
"""

from __future__ import annotations

import ctypes
import os

__all__ = ["keep_freed_memory"]

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # malloc.h
MMAP_THRESHOLD = 32 * 1024 * 1024
TRIM_THRESHOLD = 256 * 1024 * 1024


def keep_freed_memory() -> None:
    """Set glibc's thresholds for this process, unless a MALLOC_* or GLIBC_TUNABLES
    setting says otherwise; where there is no glibc (no mallopt), nothing."""
    if any(k.startswith("MALLOC_") for k in os.environ) or "GLIBC_TUNABLES" in os.environ:
        return
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (AttributeError, OSError):
        return
    mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)
    mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD)

"""Give freed heap memory back to the operating system (glibc), so long runs stay flat.

An episode allocates and frees many large, differently sized numpy/torch/scipy buffers. glibc's
malloc raises its mmap threshold after such frees and then serves large blocks from the heap,
where the freed space fragments and the resident set creeps up (about 60 MB over 1000 episodes
here) although nothing leaks. ``malloc_trim(0)`` returns the free pages; it costs a few ms, so
the env calls it every few resets. A no-op where glibc is not the allocator.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import sys


@functools.lru_cache(maxsize=1)
def _malloc_trim():
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        trim = libc.malloc_trim
    except (OSError, AttributeError):  # musl and others have no malloc_trim
        return None
    trim.argtypes = [ctypes.c_size_t]
    trim.restype = ctypes.c_int
    return trim


def release_free_memory() -> bool:
    """Call glibc's ``malloc_trim(0)``; returns whether it was available."""
    trim = _malloc_trim()
    if trim is None:
        return False
    trim(0)
    return True

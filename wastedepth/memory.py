"""Giving the memory a process no longer uses back to the system, once its start-up is done.

A service's start-up makes and drops far more than it keeps: the simulator renders its scene
through temporaries of 100 MB for 26 MB it keeps, onnxruntime builds its session through copies
of the model, ``up`` checks every flag by loading the model and rendering the scene once. glibc's
``malloc`` keeps what was freed for later allocations: an array larger than its mmap threshold
is returned to the system when freed, but every such free raises the threshold (up to 32 MB), so
the arrays that follow come from the heap, whose freed pages stay in the process (its RSS) as
long as anything above them is alive. :func:`release_free_memory` asks glibc to return every
free page (``malloc_trim(0)``: the heap's top and the free chunks within it), after a garbage
collection; it costs a few milliseconds, once. Measured (``benchmarks/bench_memory.py``): the
simulator ingest 270 -> 210 MB RSS.

Only start-up is trimmed: while running, the threshold glibc raised keeps each frame's arrays in
memory already mapped (a fixed threshold, ``MALLOC_MMAP_THRESHOLD_``, would save as much but pay
a page fault per 4 KiB of every frame-sized array, milliseconds a frame).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc


def release_free_memory() -> bool:
    """Collect garbage, then return the free pages of every ``malloc`` arena to the system.
    False where the C library has no ``malloc_trim`` (not glibc): nothing is done then."""
    gc.collect()
    name = ctypes.util.find_library("c")
    try:
        trim = ctypes.CDLL(name).malloc_trim
    except (OSError, AttributeError, TypeError):
        return False
    trim.argtypes, trim.restype = [ctypes.c_size_t], ctypes.c_int
    trim(0)
    return True

"""Memory given back after start-up (``wastedepth/memory.py``) and by a spare detector's arena,
measured in fresh interpreters (the RSS of this test process says nothing of one service)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

SCRIPT = r"""
import json, sys
import numpy as np
from wastedepth.memory import release_free_memory

def rss_mb():
    for line in open("/proc/self/smaps_rollup"):
        if line.startswith("Rss:"):
            return int(line.split()[1]) / 1024

out = {}
if sys.argv[1] == "heap":
    # freed arrays that glibc keeps: each free raises its mmap threshold, so the next arrays
    # come from the heap, which keeps them after they are freed
    blocks = [np.ones(2**20 + k) for k in range(80)]
    del blocks
    blocks = [np.ones(2**20 + k) for k in range(80)]
    keep = np.ones(4096)  # something above them on the heap (malloc, not pymalloc)
    del blocks
    out["before"] = rss_mb()
    out["trimmed"] = release_free_memory()
    out["after"] = rss_mb()
else:
    from wastedepth.detect import Detector, default_model_path
    det = Detector.load(default_model_path(), intra_op_threads=1)
    from wastedepth.simulate import Simulator, load_scenario
    img = Simulator(load_scenario("paper_exp1")).frame(0).rgb
    first = det.detect(img)
    det.warmup()
    out["before"] = rss_mb()
    det.release_memory()
    release_free_memory()
    out["after"] = rss_mb()
    again = det.detect(img)
    out["same"] = bool(np.array_equal(first.xyxy, again.xyxy)
                       and np.array_equal(first.score, again.score))
    out["boxes"] = int(len(first.xyxy))
print(json.dumps(out))
"""


def _run(what: str) -> dict:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    p = subprocess.run(
        [sys.executable, "-c", SCRIPT, what], capture_output=True, text=True, env=env, timeout=120
    )
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_freed_heap_memory_is_given_back_to_the_system():
    r = _run("heap")
    assert r["trimmed"] is True  # glibc here
    assert r["before"] - r["after"] > 300, r  # of the 640 MB freed, most was still held


def test_a_spare_detector_gives_back_its_arena_and_detects_the_same_after():
    r = _run("detector")
    assert r["before"] - r["after"] > 10, r  # the bundled model's activations: ~27 MB
    assert r["same"] and r["boxes"] > 0, r

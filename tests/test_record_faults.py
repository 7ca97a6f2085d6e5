"""Recordings that could not be written to the end: a full disk (a real one: a tiny tmpfs
mounted for the test, root only), ``/dev/full``, and files cut short. The writer leaves a file
valid up to its last complete chunk, finished when the summary fits; ``record`` says so in one
line and exits 1; an unfinished file is salvaged, with a warning, by replay."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from harness import free_port, wait_for
from wastedepth.schemas import keys
from wastedepth.schemas.codec import encode
from wastedepth.schemas.convert import scan_to_msg

from wastedepth.recording.mcap_file import (
    RecordingError,
    RecordingWriteError,
    RecordingWriter,
    open_recording,
)
from wastedepth.transport import open_router
from wastedepth.types import LidarScan

pytestmark = pytest.mark.timeout(120)
KEY = keys.lidar_scan("r1")
T0 = 1_700_000_000_000_000_000


def _scan(i: int, points: int = 250) -> bytes:
    """Scan ``i`` of ``points`` points (12 bytes each), encoded."""
    xyz = np.random.default_rng(i).normal(size=(points, 3))
    return encode(scan_to_msg("r1", i, LidarScan(xyz, stamp_ns=T0 + i * 100_000_000)))


@contextmanager
def _tiny_disk(where: Path, size: str):
    """A tmpfs of ``size`` mounted at ``where`` (a real file system that fills up), unmounted
    after; the test is skipped where it cannot be mounted (not root)."""
    where.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a tiny file system needs root")
    made = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
                          capture_output=True, text=True)  # fmt: skip
    if made.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs: {made.stderr.strip()}")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=True)


def test_a_full_disk_leaves_a_finished_recording_of_its_complete_chunks(tmp_path):
    with _tiny_disk(tmp_path / "disk", "256k") as disk:
        path = disk / "run.mcap"
        with open(path, "wb", buffering=0) as f:
            w = RecordingWriter(f, robot="r1", chunk_size=32 * 1024, compression="none")
            written = 0
            with pytest.raises(RecordingWriteError) as e:
                while True:
                    w.write(KEY, _scan(written), T0 + written)
                    written += 1
            assert "No space left on device" in str(e.value)
            assert w.salvage()  # the failed chunk dropped: the summary fits
        rec = open_recording(path)
        kept = [m.payload for m in rec.messages()]
        assert rec.salvaged is None and 0 < len(kept) < written + 1
        assert rec.message_count == len(kept) == w.stats.messages[KEY]
        assert kept == [_scan(i) for i in range(len(kept))]  # the first ones, whole


def _chunked_recording(path: Path, n: int = 60) -> list[bytes]:
    payloads = [_scan(i) for i in range(n)]
    with open(path, "wb") as f:
        w = RecordingWriter(f, robot="r1", chunk_size=16 * 1024, compression="none")
        for i, p in enumerate(payloads):
            w.write(KEY, p, T0 + i)
        w.finish()
    return payloads


def test_an_unfinished_recording_is_salvaged_up_to_its_last_complete_chunk(tmp_path):
    path = tmp_path / "run.mcap"
    payloads = _chunked_recording(path)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])  # mid-chunk
    with pytest.raises(RecordingError, match="truncated"):
        open_recording(cut)  # not without asking
    rec = open_recording(cut, salvage=True)
    assert "unfinished recording" in rec.salvaged and str(cut) in rec.salvaged
    got = [m.payload for m in rec.messages()]
    assert 0 < len(got) < len(payloads) and got == payloads[: len(got)]
    assert rec.message_count == len(got) and rec.robots == ("r1",)
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x89MCAP0\r\n" + bytes(100))
    with pytest.raises(RecordingError, match="nothing to salvage"):
        open_recording(junk, salvage=True)


def test_replay_salvages_an_unfinished_recording_with_a_warning(tmp_path):
    path = tmp_path / "run.mcap"
    _chunked_recording(path)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    log = tmp_path / "replay.log"
    with open(log, "wb") as f:
        proc = subprocess.Popen(
            [sys.executable, "-m", "wastedepth.services.replay", "--bag", str(cut), "--connect",
             f"tcp/127.0.0.1:{free_port()}", "--no-multicast-scouting"],
            stdout=f, stderr=subprocess.STDOUT,
        )  # fmt: skip
    try:
        wait_for(lambda: "unfinished recording" in log.read_text(), 30, "the warning",
                 log.read_text)  # fmt: skip
        assert "WARNING" in log.read_text() and "salvaged" in log.read_text()
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(30)


def _record(out: Path, endpoint: str, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "wastedepth", "record", str(out), "--robot", "r1", "--connect",
         endpoint, "--no-multicast-scouting", "--compression", "none", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def _publish_until(router, done: threading.Event) -> None:
    """Scans of 240 KB, as fast as they go, until ``done``."""
    pub = router.publisher(KEY)
    i = 0
    while not done.is_set():
        pub.put(_scan(i, points=20_000))
        i += 1
        time.sleep(0.002)


@pytest.mark.parametrize("target", ["full disk", "/dev/full"])
def test_record_onto_a_full_disk_is_one_line_and_exit_1(tmp_path, target):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router([endpoint])
    done = threading.Event()
    sender = threading.Thread(target=_publish_until, args=(router, done), daemon=True)
    try:
        if target == "/dev/full":
            rec = _record(Path("/dev/full"), endpoint, "--force")
            out, err = rec.communicate(timeout=60)
            assert rec.returncode == 1, err
            assert err.strip() == ("wastedepth record: error: writing /dev/full: No space left "
                                   "on device; stopped; nothing was recorded"), err  # fmt: skip
            return
        with _tiny_disk(tmp_path / "disk", "10m") as disk:
            path = disk / "run.mcap"
            rec = _record(path, endpoint)
            wait_for(lambda: path.exists(), 30, "the recording started")
            sender.start()
            out, err = rec.communicate(timeout=60)
            assert rec.returncode == 1, (out, err)
            lines = err.strip().splitlines()
            assert len(lines) == 1 and "No space left on device" in lines[0], err
            assert f"{path} is finished with the " in lines[0], err
            got = open_recording(path)
            assert got.salvaged is None and got.message_count >= 10, got
            assert f"finished with the {got.message_count} messages" in lines[0]
    finally:
        done.set()
        router.close()

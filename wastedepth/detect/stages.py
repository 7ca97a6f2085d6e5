"""Batches of images through a :class:`~wastedepth.detect.Detector` in three overlapping stages.

Serially, a detector's session waits while Python gathers and pre-processes the next batch and
decodes and hands out the last one (on this 2-core machine, 8 robots at 15 FPS: 18-20 ms CPU a
detected frame against the session's ~14 ms, and a third of a core idle). onnxruntime releases
the GIL in ``session.run``, so :class:`StagedBatches` runs each stage on its own thread:

    gather + prepare (batch k+1)  ->  session (batch k)  ->  finish + deliver (batch k-1)

Between two stages one batch at most is handed over (:class:`Handover`; :class:`InOrder` from
several session threads), and the first stage gathers a batch only when it can start soon (one
session: while the call before it runs; several: when one is free), so the frames it gathers
are the newest there are when a session is about to need them (no queue of stale frames).
Which frames to gather and where results go are the caller's (``source`` and ``sink``); this
module knows no transport.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from wastedepth.detect.detector import Detector
from wastedepth.types import Detections

# How long a stage waits for its input before it looks at ``stop`` again (s).
POLL_S = 0.1

_EMPTY = object()

# A gathered batch: (tag, (H, W, 3) uint8 RGB) per frame; the tag is the caller's.
Frames = Sequence[tuple[Any, np.ndarray]]


class Handover:
    """One item passed from one stage's thread to the next (thread-safe).

    :meth:`put` waits until the previous item was taken; :meth:`take` waits for an item. Each
    gives up when ``stop`` is set.
    """

    def __init__(self, stop: threading.Event):
        self._item = _EMPTY
        self._cond = threading.Condition()
        self._stop = stop

    def put(self, item) -> bool:
        """Hand ``item`` over once the slot is free; False (not handed over) when stopped."""
        with self._cond:
            while self._item is not _EMPTY:
                if self._stop.is_set():
                    return False
                self._cond.wait(POLL_S)
            self._item = item
            self._cond.notify_all()
            return True

    def take(self):
        """The item handed over, waiting for one; None when stopped first."""
        with self._cond:
            while self._item is _EMPTY:
                if self._stop.is_set():
                    return None
                self._cond.wait(POLL_S)
            item, self._item = self._item, _EMPTY
            self._cond.notify_all()
            return item


class InOrder:
    """Jobs numbered 0, 1, 2, ... handed from several threads to one, in number order
    (thread-safe): several session calls at once may end in another order, and a robot's
    detections must still leave in the order of its frames.

    :meth:`put` waits while ``cap`` later jobs wait already (the next job in order is always
    let in, so no thread waits on one that cannot come); :meth:`take` waits for the next job.
    Each gives up when ``stop`` is set.
    """

    def __init__(self, stop: threading.Event, cap: int):
        self._done: dict[int, Any] = {}
        self._next = 0
        self._cond = threading.Condition()
        self._stop, self._cap = stop, cap

    def put(self, seq: int, item) -> bool:
        """Hand over job ``seq``; False (not handed over) when stopped first."""
        with self._cond:
            while len(self._done) >= self._cap and seq != self._next:
                if self._stop.is_set():
                    return False
                self._cond.wait(POLL_S)
            self._done[seq] = item
            self._cond.notify_all()
            return True

    def take(self):
        """The next job in number order, waiting for it; None when stopped first."""
        with self._cond:
            while self._next not in self._done:
                if self._stop.is_set():
                    return None
                self._cond.wait(POLL_S)
            item = self._done.pop(self._next)
            self._next += 1
            self._cond.notify_all()
            return item


class StagedBatches:
    """Detect batches with the session's calls overlapping the Python before and after them.

    Args:
        det: the detector; each job is one session call of its fixed batch size, its
            ``session_batch`` or else ``max_batch`` images.
        source: ``source(n)`` returns the next batch of at most ``n`` frames (:data:`Frames`;
            ``n`` is a session call's size), waiting a little for one itself; an empty batch
            when none came (asked again unless stopped).
        sink: ``sink(tags, detections, timing_ms)`` for each session call's frames, in the
            order they were gathered, with that call's {"pre", "infer", "post"} ms.
        stop: set to end :meth:`run` (also set by :meth:`run` when a stage fails).
        max_batch: the most frames a job holds (a session call of a model that takes any).
        sessions: session calls at once, each on a thread of its own (onnxruntime runs
            concurrent calls of one session); on a CPU, calls of one intra-op thread each
            use the cores with less waiting than one call spread over them.

    ``run`` runs the first session thread on the calling thread, the others and the two
    Python stages on threads of their own; the results are those of ``det.detect_batch`` on
    the same frames.
    """

    def __init__(
        self,
        det: Detector,
        source: Callable[[int], Frames],
        sink: Callable[[list, list[Detections], dict[str, float]], None],
        stop: threading.Event,
        max_batch: int = 8,
        sessions: int = 1,
    ):
        self.det, self.source, self.sink, self.stop = det, source, sink, stop
        self.max_batch, self.sessions = max_batch, sessions
        # Jobs handed over or in a session call at once: with one session, the next job is
        # prepared while it runs (it would wait on Python otherwise); with several, the next is
        # gathered when one of them is free (the others keep the cores busy meanwhile), so no
        # job waits for a session with frames older than need be.
        self.depth = sessions + 1 if sessions == 1 else sessions
        self._slots = threading.Semaphore(self.depth)
        self._to_session = Handover(stop)
        self._to_finish = InOrder(stop, sessions)
        self._errors: list[BaseException] = []

    def run(self) -> None:
        """Run until ``stop`` is set; re-raises the first error of any stage."""
        # A tensor for each job that can be handed over or in a session call at once.
        self.det.reserve(self.depth, self._job_size())
        stages = [("gather", self._gather), ("finish", self._finish)]
        stages += [(f"session{k}", self._session) for k in range(1, self.sessions)]
        threads = [
            threading.Thread(target=self._guard, args=(f,), name=f"detect-{name}")
            for name, f in stages
        ]
        for t in threads:
            t.start()
        try:
            self._guard(self._session)
        finally:
            self.stop.set()
            for t in threads:
                t.join()
        if self._errors:
            raise self._errors[0]

    def _job_size(self) -> int:
        """The most frames a job holds: one session call's."""
        return min(self.det.batch_size or self.det.session_batch or self.max_batch, self.max_batch)

    def _guard(self, stage: Callable[[], None]) -> None:
        try:
            stage()
        except BaseException as e:  # re-raised by run, on the caller's thread
            self._errors.append(e)
            self.stop.set()

    def _gather(self) -> None:
        """Stage 1: when a job may start (:attr:`depth`), gather and prepare the next one: at
        most one session call's frames, the newest there are."""
        seq = 0
        while self._start():
            frames = self.source(self._job_size())
            if not frames:
                self._slots.release()
                continue
            batch = self.det.prepare([rgb for _tag, rgb in frames])
            if self._to_session.put((seq, [tag for tag, _rgb in frames], batch)):
                seq += 1

    def _start(self) -> bool:
        """Wait until fewer than :attr:`depth` jobs are handed over or in a session call, and
        take a place; False when stopped first."""
        while not self._slots.acquire(timeout=POLL_S):
            if self.stop.is_set():
                return False
        return not self.stop.is_set()

    def _session(self) -> None:
        """Stage 2: run each prepared job's session calls."""
        while (job := self._to_session.take()) is not None:
            seq, tags, batch = job
            outs = self.det.infer(batch)
            if not self._to_finish.put(seq, (tags, batch, outs)):
                return
            self._slots.release()  # after the hand-over: a slow last stage holds stage 1 back

    def _finish(self) -> None:
        """Stage 3: decode each job's outputs and hand its detections to the sink, in order."""
        while (job := self._to_finish.take()) is not None:
            tags, batch, outs = job
            dets = self.det.finish(batch, outs)
            self.sink(tags, dets, batch.timing_ms)

"""Colour/depth pairing by stamp: the one rule of the RealSense, bag and ROS 2 sources.

A colour and a depth stream arrive interleaved, each in stamp order but not in step with the
other (separate sensors, separate topics, a recorder that logs them as they came).
:class:`ColorDepthPairer` gives each colour frame the depth frame nearest in stamp within a
tolerance, deterministically, without dropping or repeating colour frames, and keeps any other
items pushed between them (LiDAR scans) in the order they came.

No I/O and no sensor library here: items are opaque, stamps are integer nanoseconds.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Hashable
from typing import Any, NamedTuple

KINDS = ("color", "depth", "other")


class Paired(NamedTuple):
    """A decided colour frame and its depth frame (None: no depth within the tolerance)."""

    color: Any
    depth: Any


class ColorDepthPairer:
    """Pairs each colour frame with the depth frame nearest in stamp, within ``tolerance_ns``.

    A colour frame is decided once a depth frame stamped at or after it has arrived (a later
    one can only be farther, the depth stream being in stamp order), once more than
    ``max_pending`` colour frames wait (the depth stream stalled), or at :meth:`flush`. A depth
    frame is used at most once; depth frames too old for the colour frame being decided, older
    than the one it takes, or beyond the ``max_depth`` newest are discarded and counted in
    ``unpaired_depth``. A colour frame without depth in its window is paired with None and
    counted in ``unmatched``. With ``tolerance_ns`` None there is no depth stream: each colour
    frame is decided at once, paired with None, and not counted.

    The defaults suit a recording or a ROS 2 stream (colour may wait for eight frames of a
    depth topic logged late); a live camera, which must not hold frames, passes smaller ones.

    :meth:`push` and :meth:`flush` return what they decide in push order: a :class:`Paired` for
    each colour frame, and each ``"other"`` item as it was pushed (an item waits behind an
    undecided colour frame pushed before it).

    >>> p = ColorDepthPairer(10)
    >>> p.push("color", 100, "c0") + p.push("other", None, "scan") + p.push("depth", 104, "d0")
    [Paired(color='c0', depth='d0'), 'scan']
    """

    def __init__(self, tolerance_ns: int | None, *, max_pending: int = 8, max_depth: int = 64):
        if tolerance_ns is not None and tolerance_ns < 0:
            raise ValueError(f"tolerance_ns must be >= 0, got {tolerance_ns}")
        self.tolerance_ns = None if tolerance_ns is None else int(tolerance_ns)
        self.max_pending = int(max_pending)
        self.max_depth = int(max_depth)
        self.unmatched = 0
        self.unpaired_depth = 0
        self._out: deque[list] = deque()  # [is_colour, stamp_ns, item], push order
        self._pending = 0  # colour entries of _out not yet decided
        self._depths: deque[tuple[int, Any]] = deque()  # stamp order
        self._newest_depth: int | None = None

    def push(self, kind: Hashable, stamp_ns: int | None, item: Any) -> list:
        """Add a ``"color"``, ``"depth"`` or ``"other"`` item (an other's stamp is not used);
        returns what it decides, in push order."""
        if kind == "color":
            self._out.append([True, int(stamp_ns), item])
            self._pending += 1
        elif kind == "depth":
            self._push_depth(int(stamp_ns), item)
        elif kind == "other":
            self._out.append([False, None, item])
        else:
            raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
        return self._ready(final=False)

    def flush(self) -> list:
        """Decide everything waiting (the end of a recording or of a stream)."""
        out = self._ready(final=True)
        self.unpaired_depth += len(self._depths)
        self._depths.clear()
        return out

    def _push_depth(self, stamp: int, item: Any) -> None:
        if self.tolerance_ns is None:
            self.unpaired_depth += 1
            return
        self._depths.append((stamp, item))
        self._newest_depth = stamp if self._newest_depth is None else max(self._newest_depth, stamp)
        while len(self._depths) > self.max_depth:
            self._depths.popleft()
            self.unpaired_depth += 1

    def _ready(self, final: bool) -> list:
        out = []
        while self._out:
            is_colour, stamp, item = self._out[0]
            if is_colour:
                if not (final or self._decidable(stamp)):
                    break
                item = Paired(item, self._take_depth(stamp))
                self._pending -= 1
            self._out.popleft()
            out.append(item)
        return out

    def _decidable(self, stamp: int) -> bool:
        if self.tolerance_ns is None or self._pending > self.max_pending:
            return True
        return self._newest_depth is not None and self._newest_depth >= stamp

    def _take_depth(self, stamp: int) -> Any:
        """The depth item for the colour frame at ``stamp`` (None, counted, when none is near)."""
        tol = self.tolerance_ns
        if tol is None:
            return None
        while self._depths and self._depths[0][0] < stamp - tol:  # too old for any colour
            self._depths.popleft()
            self.unpaired_depth += 1
        best = min(self._depths, key=lambda d: abs(d[0] - stamp), default=None)
        if best is None or abs(best[0] - stamp) > tol:
            self.unmatched += 1
            return None
        while self._depths[0] is not best:
            self._depths.popleft()
            self.unpaired_depth += 1
        self._depths.popleft()
        return best[1]

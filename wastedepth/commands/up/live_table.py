"""What ``wastedepth up`` shows: each robot's latest objects against the simulator's ground
truth, and the services' status.

:class:`Fleet` gathers the messages of every robot (subscriber callbacks, any thread) into one
:class:`RobotView` per robot; :func:`render` turns a snapshot into the text of the live table:
the whole object table for one robot, a line per robot for several. Nothing here opens a session
or a process.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from wastedepth.boxes import box_iou, greedy_match


@dataclass
class RobotView:
    """One robot: its latest objects, its ground truth by frame, its errors so far."""

    objects: object = None
    truth: OrderedDict = field(default_factory=OrderedDict)
    errors: list = field(default_factory=list)
    frames: int = 0

    def add_objects(self, msg) -> None:
        self.objects = msg
        if not msg.stale:
            self.frames += 1
            for o, t in match_truth(msg, self.truth.get(msg.frame_id)):
                if t is not None and o.depth_m is not None:
                    self.errors.append(o.depth_m - t.depth_m)
            del self.errors[:-5000]

    def add_truth(self, msg) -> None:
        self.truth[msg.frame_id] = msg
        while len(self.truth) > 90:
            self.truth.popitem(last=False)


@dataclass
class Fleet:
    """Every robot's view, and the statuses and liveliness of every service instance (keyed
    ``robot/instance``; a detector serving all robots reports under ``_shared``)."""

    robots: dict = field(default_factory=dict)
    status: dict = field(default_factory=dict)
    alive: set = field(default_factory=set)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def view(self, robot: str) -> RobotView:
        v = self.robots.get(robot)
        if v is None:
            v = self.robots[robot] = RobotView()
        return v

    def on_objects(self, key, msg) -> None:
        with self.lock:
            self.view(msg.robot).add_objects(msg)

    def on_truth(self, key, msg) -> None:
        with self.lock:
            self.view(msg.robot).add_truth(msg)

    def on_status(self, key, msg) -> None:
        with self.lock:
            self.status[f"{msg.robot}/{msg.instance}"] = msg

    def on_alive(self, key, alive: bool) -> None:
        parts = str(key).split("/")
        name = f"{parts[1]}/{parts[-1]}" if len(parts) >= 4 else parts[-1]
        with self.lock:
            (self.alive.add if alive else self.alive.discard)(name)


def match_truth(msg, truth, min_iou: float = 0.3):
    """Pairs (object, truth object or None): greedy by box IoU against the frame's ground truth."""
    if truth is None:
        return [(o, None) for o in msg.objects]
    boxes = lambda items: np.array([x.box for x in items], np.float64).reshape(-1, 4)  # noqa: E731
    match = greedy_match(box_iou(boxes(msg.objects), boxes(truth.objects)), min_iou)
    return [
        (o, truth.objects[j] if j >= 0 else None) for o, j in zip(msg.objects, match, strict=True)
    ]


def render(
    fleet: Fleet,
    robots: list[str],
    restarts: dict[str, int] | None = None,
    stuck: set[str] = frozenset(),
) -> str:
    """The table for ``robots``: every object of one robot, or a line per robot for several;
    then a line per service (alive, stuck or gone; rates, drops, rejections, restarts).
    ``restarts`` and ``stuck`` (the services whose heartbeat the supervisor finds stalled: a
    stopped one publishes no status to say it) are keyed by ``robot/service``
    (``_shared/detector`` for a detector serving all)."""
    restarts = restarts or {}
    with fleet.lock:
        statuses = dict(fleet.status)
        alive = set(fleet.alive)
        snap = {
            r: (v.objects, v.truth.get(v.objects.frame_id) if v.objects else None, v.frames,
                np.abs(np.array(v.errors[-2000:])) if v.errors else None)
            for r in robots for v in [fleet.view(r)]
        }  # fmt: skip
    services = []
    for name, s in sorted(statuses.items()):
        rates = " ".join(f"{k} {v:.1f}/s" for k, v in sorted(s.rates_hz.items()))
        again = restarts.get(f"{s.robot}/{s.service}", 0)
        state = "alive" if name in alive else "GONE"
        if s.state == "stuck" or f"{s.robot}/{s.service}" in stuck:
            state = "STUCK"
        services.append(
            f"  {name:<26} {state:<5} {rates}"
            f"  drops {sum(s.dropped.values())}  rejected {sum(s.rejected.values())}"
            + (f"  restarts {again}" if again else "")
        )
    if len(robots) == 1:
        body = _robot_table(robots[0], *snap[robots[0]])
    else:
        body = [
            f"wastedepth up  {len(robots)} robots",
            f"{'robot':<8} {'frame':>6} {'detector':<14} {'objects':>7} {'truth':>5} "
            f"{'found':>5} {'|err| med':>9} {'p90':>6} {'latency':>8}",
        ] + [_robot_line(r, *snap[r]) for r in robots]
    return "\n".join([*body, "services:", *services])


def _robot_line(robot, msg, truth, frames, errs) -> str:
    if msg is None:
        return f"{robot:<8} waiting for objects..."
    found = sum(t is not None for _, t in match_truth(msg, truth)) if truth else 0
    med = f"{np.median(errs):.3f}" if errs is not None and errs.size else "-"
    p90 = f"{np.percentile(errs, 90):.3f}" if errs is not None and errs.size else "-"
    return (
        f"{robot:<8} {msg.seq:>6} {msg.detector_id:<14.14} {len(msg.objects):>7} "
        f"{len(truth.objects) if truth else '-':>5} {found if truth else '-':>5} {med:>9} {p90:>6} "
        f"{msg.latency.total_ms:>6.1f}ms" + ("  STALE" if msg.stale else "")
    )


def _robot_table(robot, msg, truth, frames, errs) -> list[str]:
    if msg is None:
        return [f"wastedepth up: robot {robot}: waiting for objects..."]
    age_ms = (time.time_ns() - msg.stamp_ns) / 1e6
    head = (
        f"wastedepth up  robot {msg.robot}  frame {msg.seq}  detector {msg.detector_id} "
        f"({msg.model_id})  method {msg.method} shrink {msg.shrink:g}\n"
        f"latency capture->objects {msg.latency.total_ms:.1f} ms (inference "
        f"{msg.latency.inference_ms:.1f}, fusion {msg.latency.fusion_ms:.1f}, estimate "
        f"{msg.latency.estimate_ms:.1f})  age {age_ms:.0f} ms"
        + ("  STALE" if msg.stale else "")
        + ("" if msg.camera_depth else "  [no camera depth]")
        + ("" if msg.lidar else "  [no LiDAR]")
    )
    rows = [
        f"{'id':>3} {'class':<10} {'score':>5} {'depth m':>8} {'truth':<10} {'truth m':>8} "
        f"{'error m':>8} {'cam%':>5} {'lid%':>5} {'points':>7} stale"
    ]
    pairs = match_truth(msg, truth)
    for o, t in pairs:
        d = "none" if o.depth_m is None else f"{o.depth_m:.3f}"
        tc = "-" if t is None else t.class_name + ("" if t.class_name == o.class_name else "!")
        tt = "" if t is None else f"{t.depth_m:.3f}"
        e = "" if (t is None or o.depth_m is None) else f"{o.depth_m - t.depth_m:+.3f}"
        rows.append(
            f"{o.id:>3} {o.class_name:<10.10} {o.score:>5.2f} {d:>8} {tc:<10.10} {tt:>8} {e:>8} "
            f"{o.frac_camera * 100:>5.0f} {o.frac_lidar * 100:>5.0f} {o.n_points:>7} "
            f"{'yes' if o.stale else ''}"
        )
    if truth is not None:
        found = {id(t) for _, t in pairs if t is not None}
        missed = [t for t in truth.objects if id(t) not in found]
        for t in missed:
            rows.append(
                f"{'-':>3} {'(missed)':<10} {'':>5} {'':>8} {t.class_name:<10.10} {t.depth_m:>8.3f}"
            )
        rows.append(
            f"ground truth: {len(truth.objects)} objects in this frame, "
            f"{len(truth.objects) - len(missed)} detected ('!' marks a wrong class)"
        )
    if errs is not None and errs.size:
        rows.append(
            f"|error| over {frames} frames: median {np.median(errs):.3f} m, "
            f"p90 {np.percentile(errs, 90):.3f} m"
        )
    return [head, *rows]

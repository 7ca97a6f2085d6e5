"""Another pipeline's services for ``wastedepth up``'s robots: what makes ``up`` refuse to run.

Two ingests of one robot publish two camera streams under one key, two fusions publish its
objects twice; that happens when services of an earlier run are still alive (started by hand,
or left behind by an ``up`` that could not end them) and reach this ``up``'s router. ``up``
guards the instances it runs for each robot (``ingest`` and ``fusion``, or the ``--instance``
given them; detectors are keyed by their id, and a remote detector beside ``up`` is a deployment
of its own): before it starts a service, any liveliness token of those instances is a rival;
while it runs, so is a status of those instances from a process it did not start (another pid or
host), whenever that process connects. Nothing here opens a session: :func:`alive_rivals` asks
through the session it is given.
"""

from __future__ import annotations

import socket
from dataclasses import dataclass, field

# the service kinds of which a robot has one, and their default instance (the DDS bridge is the
# robot's ingest)
GUARDED = {"ingest": "ingest", "fusion": "fusion", "ros2_bridge": "ingest"}


def guarded_instances(specs) -> dict[str, set[str]]:
    """robot -> the instance names of ``specs``' ingest and fusion (their ``--instance``, else
    the service's default, its kind)."""
    out: dict[str, set[str]] = {}
    for spec in specs:
        kind = spec.kind or spec.name
        if kind in GUARDED and spec.robot not in (None, "*"):
            instance = GUARDED[kind]
            for i, a in enumerate(spec.args):
                if a == "--instance" and i + 1 < len(spec.args):
                    instance = spec.args[i + 1]
                elif a.startswith("--instance="):
                    instance = a.split("=", 1)[1]
            out.setdefault(spec.robot, set()).add(instance)
    return out


def alive_rivals(transport, guarded: dict[str, set[str]], timeout_s: float = 1.0) -> list[str]:
    """``robot/instance`` of every guarded instance whose liveliness token is alive now."""
    from wastedepth.schemas import keys

    found = []
    for robot, instances in guarded.items():
        for key in transport.alive_keys(keys.alive(robot), timeout=timeout_s):
            if keys.last_chunk(key) in instances:
                found.append(f"{robot}/{keys.last_chunk(key)}")
    return sorted(found)


@dataclass
class RivalWatch:
    """Statuses of the guarded instances from processes not in ``ours`` (pids this host's
    supervisor started): :meth:`on_status` is a status subscriber's callback (any thread),
    ``found`` what it saw, as ``robot/instance (pid N on HOST)``."""

    guarded: dict[str, set[str]]
    ours: set[int]
    host: str = field(default_factory=socket.gethostname)
    found: list[str] = field(default_factory=list)

    def on_status(self, key, msg) -> None:
        if msg.instance not in self.guarded.get(msg.robot, ()):
            return
        if msg.host == self.host and msg.pid in self.ours:
            return
        what = f"{msg.robot}/{msg.instance} (pid {msg.pid} on {msg.host})"
        if what not in self.found:
            self.found.append(what)

"""The router's connection limits: what keeps idle or slow connections from starving new sessions.

Zenoh accepts a link in two steps: the link's own handshake (none for TCP; TLS's, in rustls),
then the transport's (Zenoh's InitSyn .. OpenAck), which ``transport/unicast/accept_timeout``
bounds and of which at most ``transport/unicast/accept_pending`` may run at once; a link over
that count is closed at once. Zenoh's defaults (10 s, 100) let anyone who reaches the port, no
certificate needed, hold the 100 places with idle TCP connections and refuse every new session
for as long as they are held and 10 s after (measured: a new session opened 10.3-10.7 s after
300 idle connections, ``tests/test_connection_limits.py``). :data:`ROUTER_LIMITS` makes the
places many and short-lived: an attacker must then keep thousands of connections opening, and a
connection that has not finished Zenoh's handshake in a few seconds (a loaded host's slowest
measured 2 s) is closed.

Under TLS an idle connection never gets past the TLS handshake, and zenoh 1.10.2's TLS
listener runs those concurrently without a cap that idle ones fill (3,000 idle connections did
not delay a new TLS session, measured); the transport's limits then bound only certificate
holders that stall Zenoh's handshake. Zenoh has no per-source limit (connections per address):
that is the host's firewall's (e.g. ``iptables -m connlimit``), see ``docs/security.md``.

Every session, whatever its mode, gets :data:`SESSION_LIMITS`: Zenoh reassembles a fragmented
message up to ``transport/link/rx/max_message_size`` (1 GiB by default) before anything of
wastedepth sees it, so a peer that sends a 100 MB payload, refused later by the payload limit
(``schemas/limits.py``, 16 MiB), left a router +197 MB that it never gave back (measured,
``tests/test_memory_limits.py``); at 32 MiB the router drops it while reassembling, +14 MB.

Each pending link holds a file descriptor, so :func:`raise_open_file_limit` lifts the process's
soft ``RLIMIT_NOFILE`` (often 1024) towards its hard limit: with descriptors exhausted, Zenoh's
accept loop fails for everyone, not only for the attacker.
"""

from __future__ import annotations

import resource

# Zenoh config paths and values a router gets where its file and flags set none (see
# :func:`wastedepth.transport.config.make_config`).
ACCEPT_TIMEOUT_MS = 3000
ACCEPT_PENDING = 4096
ROUTER_LIMITS: dict[str, object] = {
    "transport/unicast/accept_timeout": ACCEPT_TIMEOUT_MS,
    "transport/unicast/accept_pending": ACCEPT_PENDING,
}
# ... and every session, router or not: twice the largest payload a service accepts by default,
# (:attr:`wastedepth.schemas.limits.Limits.max_payload_bytes`, 16 MiB) and a MiB for headers
MAX_MESSAGE_BYTES = 33 * 1024 * 1024  # 32 MiB payloads (see services --limit) + headers
SESSION_LIMITS: dict[str, object] = {"transport/link/rx/max_message_size": MAX_MESSAGE_BYTES}
# Descriptors a router wants: every pending link, plus its sessions and files.
WANTED_OPEN_FILES = ACCEPT_PENDING + 2048


def raise_open_file_limit(wanted: int = WANTED_OPEN_FILES) -> int:
    """Raise this process's soft limit on open files to ``wanted`` (at most the hard limit);
    the soft limit now. Never lowers it."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    cap = wanted if hard == resource.RLIM_INFINITY else min(wanted, hard)
    if soft != resource.RLIM_INFINITY and soft < cap:
        resource.setrlimit(resource.RLIMIT_NOFILE, (cap, hard))
        return cap
    return soft

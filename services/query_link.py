"""The link between fusion and its query process (:mod:`query_process`): one socket pair,
pickled tuples (the messages are listed in :mod:`query_process`)."""

from __future__ import annotations

import os
import socket
import threading
from multiprocessing.connection import Connection

# The query process's refused queries travel among its counters as ``refused_queries/<reason>``;
# fusion reports them in its status's ``refused_queries`` (:func:`split_refused`).
REFUSED_PREFIX = "refused_queries/"


def split_refused(counters: dict[str, int]) -> tuple[dict[str, int], dict[str, int]]:
    """``counters`` as (the counters, the refused queries by reason) (see REFUSED_PREFIX)."""
    plain = {k: v for k, v in counters.items() if not k.startswith(REFUSED_PREFIX)}
    n = len(REFUSED_PREFIX)
    return plain, {k[n:]: v for k, v in counters.items() if k.startswith(REFUSED_PREFIX)}


class Link:
    """One end of the socket pair between fusion and its query process: pickled tuples, sent
    whole under a lock (any thread may send); :meth:`send` says False once the other end is
    gone, :meth:`recv` raises EOFError then. :meth:`close` shuts the socket down first, so that
    a thread blocked in :meth:`recv` (here and at the other end) reads the end, and closes the
    connection only once that read has returned (closing it under the read made it fail with
    a TypeError from multiprocessing, a traceback in a fusion stopped on SIGINT under load)."""

    def __init__(self, sock: socket.socket):
        self._sock = sock
        self._conn = Connection(os.dup(sock.fileno()))
        self._lock = threading.Lock()  # one send at a time
        self._reading = threading.RLock()  # held while a recv runs

    def send(self, msg: tuple) -> bool:
        try:
            with self._lock:
                self._conn.send(msg)
        except OSError:  # the other end closed (BrokenPipeError, ConnectionResetError)
            return False
        return True

    def recv(self) -> tuple:
        with self._reading:
            if self._conn.closed:
                raise EOFError
            try:
                return self._conn.recv()
            except OSError:
                raise EOFError from None

    def close(self) -> None:
        try:
            self._sock.shutdown(socket.SHUT_RDWR)  # a recv under way reads the end and returns
        except OSError:  # not connected any more
            pass
        self._sock.close()
        with self._lock, self._reading:
            self._conn.close()

"""A function run in a child process forked for it, so that what it loads leaves with the child.

``wastedepth up`` checks everything before it starts anything: it loads the detector's model
(onnxruntime and the session: 40 MB) and opens the sources (the simulator renders its scene:
100 MB at its peak) once, then drops them. Dropped, they still weigh on ``up`` for as long as it
runs: onnxruntime's library stays mapped, and the heap keeps pages that the allocator cannot give
back. :func:`call_forked` runs such a check in a child forked for it and hands back its result
(pickled through a pipe) or its error: a :class:`~wastedepth.errors.WastedepthError` is raised
again in the caller as the same class with the same message (one line for the user, as before);
anything else as a :class:`ForkedError` carrying the child's traceback.

Fork only before threads that matter exist (``up`` forks before it opens its router: nothing
runs but the main thread): the child has a copy of one thread only, and a lock another thread
held at the fork stays held in it. Where there is no ``fork`` (not POSIX), the function runs in
this process.
"""

from __future__ import annotations

import os
import pickle
import signal
import sys
import traceback
from collections.abc import Callable
from contextlib import suppress
from typing import TypeVar

from wastedepth.errors import WastedepthError

T = TypeVar("T")


class ForkedError(RuntimeError):
    """The forked function failed with an error that is not a WastedepthError, or died."""


def call_forked(fn: Callable[..., T], *args, **kwargs) -> T:
    """``fn(*args, **kwargs)`` in a forked child; its (picklable) result, or its error again."""
    if not hasattr(os, "fork"):
        return fn(*args, **kwargs)
    for stream in (sys.stdout, sys.stderr):  # or the child would write their buffers again
        stream.flush()
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: whatever happens, it ends here, never in the caller's code
        code = 1
        try:
            os.close(r)
            _answer(w, fn, args, kwargs)
            code = 0
        finally:
            os._exit(code)
    os.close(w)
    try:
        with os.fdopen(r, "rb") as f:
            data = f.read()
    except BaseException:  # Ctrl-C: the child, which got it too, is ended
        with suppress(OSError):
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
        raise
    _, status = os.waitpid(pid, 0)
    if not data:
        raise ForkedError(f"{getattr(fn, '__name__', fn)}: its child process ended without an "
                          f"answer ({_describe(status)})")  # fmt: skip
    kind, value = pickle.loads(data)
    if kind == "ok":
        return value
    if kind == "error":
        cls, message = value
        try:
            err = cls(message)
        except TypeError:  # a subclass that wants more than a message
            err = WastedepthError(message)
        raise err from None
    raise ForkedError(f"{getattr(fn, '__name__', fn)} failed in its child process:\n{value}")


def _answer(w: int, fn: Callable, args: tuple, kwargs: dict) -> None:
    """The child's part: run ``fn``, write what came of it, pickled, to ``w``."""
    try:
        out = ("ok", fn(*args, **kwargs))
    except WastedepthError as e:
        out = ("error", (type(e), str(e)))
    except BaseException:  # a bug, a KeyboardInterrupt: its traceback goes back
        out = ("crash", traceback.format_exc())
    try:
        data = pickle.dumps(out)
    except Exception:  # the result does not pickle
        data = pickle.dumps(("crash", traceback.format_exc()))
    for stream in (sys.stdout, sys.stderr):  # what fn printed (os._exit flushes nothing)
        with suppress(OSError, ValueError):
            stream.flush()
    with os.fdopen(w, "wb") as f:
        f.write(data)


def _describe(status: int) -> str:
    if os.WIFSIGNALED(status):
        return f"killed by signal {os.WTERMSIG(status)}"
    return f"exit {os.WEXITSTATUS(status)}" if os.WIFEXITED(status) else f"status {status}"

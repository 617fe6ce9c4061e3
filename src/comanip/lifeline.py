"""A child process dies with its parent: the bench's and the demo's children, pool workers.

``comanip demo`` starts the bench and two agents; the bench starts one process per sensor
box; ``evaluate`` and ``tune`` start pool workers (:mod:`comanip.executors`). A parent
killed with SIGKILL runs no clean-up of its own, so each child watches its parent instead:

- on Linux the kernel tells it (``prctl(PR_SET_PDEATHSIG)``: a signal, SIGTERM by default,
  once the thread that started it has exited);
- everywhere, a daemon thread polls ``os.getppid()`` (every 0.1 s): once it changes, the
  parent is gone; the thread sends the same signal to its own process and, if that has not
  ended it ``grace_s`` later, ends the process with ``os._exit``.

SIGTERM is the default rather than SIGKILL so that the child runs its own clean-up: an agent
stops its stage, the bench closes its sensor processes and unlinks its shared memory. A pool
worker has nothing to clean up and is sent SIGKILL.

A program that should die with the program that started it is told so by the environment
variable :data:`ENV` (the parent's pid), which :func:`from_environment` reads and removes
(so that it reaches no grandchild).
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

__all__ = ["ENV", "die_with_parent", "from_environment", "child_environment"]

#: Environment variable: the pid of the parent a program should die with.
ENV = "COMANIP_DIE_WITH_PARENT"

_PR_SET_PDEATHSIG = 1


def _set_pdeathsig(signum: int) -> bool:
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(signum), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def die_with_parent(parent_pid: int | None = None, signum: int = signal.SIGTERM, grace_s: float = 1.0,
                    poll_s: float = 0.1, use_prctl: bool = True) -> None:
    """Make this process end when its parent (``parent_pid``, default: the current one) ends:
    ``signum`` to itself, then ``os._exit(1)`` if it is still alive ``grace_s`` (s) later.
    A parent already gone when this is called (it died between the fork and now) ends this
    process at once (``os._exit(1)``). ``use_prctl=False``: the polling thread alone."""
    parent = os.getppid() if parent_pid is None else int(parent_pid)
    if use_prctl:
        _set_pdeathsig(signum)
    if os.getppid() != parent:          # the parent died before the kernel was told: end now
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        _end(signum, grace_s)

    threading.Thread(target=watch, name="comanip-lifeline", daemon=True).start()


def _end(signum: int, grace_s: float) -> None:
    try:
        os.kill(os.getpid(), signum)
    except OSError:
        pass
    time.sleep(grace_s)
    os._exit(1)


def from_environment(signum: int = signal.SIGTERM) -> bool:
    """:func:`die_with_parent` if :data:`ENV` names a parent (it is removed from the
    environment); returns whether it did."""
    value = os.environ.pop(ENV, None)
    if not value:
        return False
    try:
        pid = int(value)
    except ValueError:
        return False
    die_with_parent(pid, signum)
    return True


def child_environment(env: dict | None = None) -> dict:
    """A copy of ``env`` (default ``os.environ``) that tells a child to die with this process."""
    out = dict(os.environ if env is None else env)
    out[ENV] = str(os.getpid())
    return out

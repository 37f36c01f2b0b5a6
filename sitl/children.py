"""Child processes that end with their parent: perception nodes and campaign workers.

A campaign's driver that is SIGKILLed cannot tell its workers and their nodes to stop, and
each of them blocked on a pipe or waiting for work can outlive it (six processes were
seen still alive 30-44 s later). On Linux the kernel can send a signal to a process when
its parent dies (``prctl(PR_SET_PDEATHSIG)``); the children ask for SIGKILL: a flight
whose driver is gone has nobody to report to, and its log is kept up to its last flush as
after any kill. Elsewhere this is a no-op, and the children end when their pipes close.
A campaign worker's parent is the fork server, not the driver: it watches the driver
itself (:func:`watch_parent`), and the fork server exits once its last client is gone.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
from collections.abc import Callable

_PR_SET_PDEATHSIG = 1   # <linux/prctl.h>


def die_with_parent(parent_pid: int | None = None) -> None:
    """Ask the kernel to SIGKILL this process when its parent exits. ``parent_pid``: the
    parent as the caller knew it before forking; if it has already gone, exit now (the
    request would otherwise wait for a parent that no longer exists)."""
    if not sys.platform.startswith("linux"):
        return
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) != 0:
        return   # not permitted here: the pipes still end the child, later
    if parent_pid is not None and os.getppid() != parent_pid:
        os._exit(1)


def child_preexec() -> Callable[[], None]:
    """A ``subprocess.Popen(preexec_fn=...)`` that makes the child die with this process."""
    parent = os.getpid()
    return lambda: die_with_parent(parent)


def watch_parent(pid: int) -> None:
    """End this process (``os._exit``) as soon as process ``pid`` exits, from a daemon
    thread: for a campaign worker, whose parent is the fork server, not the driver it
    serves. A pidfd (Linux 5.3+) wakes on the exit itself, even before the driver is
    reaped; elsewhere the thread polls every half second."""
    import threading

    def wait_pidfd(fd: int) -> None:
        import select

        select.select([fd], [], [])
        os._exit(1)

    def poll() -> None:
        import time

        while True:
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                os._exit(1)
            except PermissionError:
                pass
            time.sleep(0.5)

    try:
        fd = os.pidfd_open(pid)
    except (AttributeError, OSError):
        target, args = poll, ()
    else:
        target, args = wait_pidfd, (fd,)
    threading.Thread(target=target, args=args, name="watch-parent", daemon=True).start()

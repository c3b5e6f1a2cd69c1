"""Process lifecycle conventions shared by every Shoal child process.

A parent that starts a child sets ``SHOAL_PARENT_PID``; ``watch_parent()`` in the child turns the
parent's disappearance into a SIGTERM to itself, which the child handles as a clean shutdown
(close the zenoh session, flush the log). So a coordinator killed with SIGKILL leaves no orphans.
A stopped child (a pause fault's SIGSTOP) cannot run its watch thread: on Linux it also asks the
kernel for a SIGCONT when its parent dies (``PR_SET_PDEATHSIG``); resumed, it notices and stops.
"""

from __future__ import annotations

import os
import signal
import threading
import time

PARENT_GONE = threading.Event()  # set by ``watch_parent`` just before its SIGTERM


def parent_gone() -> bool:
    """Whether this process is stopping because its parent died (``watch_parent``)."""
    return PARENT_GONE.is_set()


def process_running(pid: int) -> bool:
    """True while ``pid`` exists and is not a zombie. An orphan's zombie stays until its init
    reaps it, and some inits (this machine's and CI's PID 1) never do: it has exited all the same.
    A process of another user counts as running."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat") as f:
            state = f.read().rsplit(") ", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False
    return state != "Z"


def watch_parent(period_s: float = 0.5) -> None:
    parent = os.environ.get("SHOAL_PARENT_PID")
    if not parent:
        return
    pid = int(parent)
    _continue_when_parent_dies()

    def loop() -> None:
        while True:
            time.sleep(period_s)
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                PARENT_GONE.set()
                os.kill(os.getpid(), signal.SIGTERM)
                return
            except PermissionError:
                pass

    threading.Thread(target=loop, name="parent-watch", daemon=True).start()


def _continue_when_parent_dies() -> None:
    """``prctl(PR_SET_PDEATHSIG, SIGCONT)``: harmless to a running process, wakes a stopped one."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGCONT), 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: the watch thread alone
        pass


def sigterm_as_keyboard_interrupt() -> None:
    """SIGTERM raises KeyboardInterrupt in the main thread, so ``finally`` blocks run."""

    def handler(signum, frame):
        raise KeyboardInterrupt()

    signal.signal(signal.SIGTERM, handler)

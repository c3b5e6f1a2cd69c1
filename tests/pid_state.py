"""Whether a process a test started is still running, as the tests mean it.

A child reparented to an init that does not reap (some CI sandboxes' PID 1) stays a zombie:
``os.kill(pid, 0)`` still succeeds, though the process has exited. A zombie counts as gone.
"""

from __future__ import annotations

import os
from pathlib import Path


def running(pid: int) -> bool:
    """True while ``pid`` exists and is not a zombie."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(") ", 1)[1].split()[0]
    except (FileNotFoundError, IndexError, ProcessLookupError):
        return False
    return state != "Z"

"""The child processes a run starts and how they end: the zenoh router process (``Router``),
reaping (``reap``: SIGTERM, then SIGKILL, every child waited for), a free loopback port, and the
environment a robot process runs with (``ROBOT_ENV``)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Optional, Sequence

# a robot's allocator: two malloc arenas, not one per zenoh thread (each thread that allocates
# would get its own and keep its pages)
ROBOT_ENV = {"MALLOC_ARENA_MAX": os.environ.get("MALLOC_ARENA_MAX", "2")}


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Router:
    """A zenoh router in its own process, on loopback ``endpoint`` and the endpoints of
    ``listen_also`` (``python -m wire.router``)."""

    def __init__(self, log_path: Path, endpoint: str, config: Optional[Path] = None,
                 listen_also: Sequence[str] = ()):
        self.endpoint = endpoint
        self._log = open(log_path, "ab")  # a restarted router appends
        extra = ["--config", str(config)] if config is not None else []
        extra += [arg for ep in listen_also for arg in ("--listen", ep)]
        self.proc = subprocess.Popen([sys.executable, "-m", "wire.router", "--listen", self.endpoint, *extra],
                                     stdout=subprocess.PIPE, stderr=self._log, start_new_session=True,
                                     env=dict(os.environ, SHOAL_PARENT_PID=str(os.getpid())))
        deadline = time.monotonic() + 20
        line = b""
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if not line or b"READY" in line:
                break
        if b"READY" not in line:
            self.stop()
            raise RuntimeError(f"zenoh router did not start on {self.endpoint} (see {log_path})")
        threading.Thread(target=self._drain, daemon=True).start()

    def _drain(self) -> None:
        for line in self.proc.stdout:
            self._log.write(line)

    def stop(self) -> None:
        reap([self.proc], grace_s=3.0)
        self._log.close()


def reap(procs: list[subprocess.Popen], grace_s: float = 3.0) -> None:
    """SIGTERM, wait, SIGKILL, wait: every child is reaped (no zombies, no orphans)."""
    for p in procs:
        if p.poll() is None:
            try:
                p.send_signal(signal.SIGCONT)  # a paused child cannot handle SIGTERM
                p.terminate()
            except ProcessLookupError:
                pass
    end = time.monotonic() + grace_s
    for p in procs:
        try:
            p.wait(timeout=max(end - time.monotonic(), 0.05))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()

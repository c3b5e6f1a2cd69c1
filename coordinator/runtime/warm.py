"""The coordinator's side of the warm launcher (``agent.launcher``): start it, ask it for robots,
and hold each robot as a ``subprocess.Popen``-like handle.

``WarmLauncher.start(env)`` makes this process a child subreaper and starts the launcher
(``launch`` then ``wait_ready``: the coordinator starts the router and simworld in between);
``spawn(argv, log_path)`` returns a ``ForkedProcess`` for a robot that is this process's child
(re-parented: ``agent.launcher``), so ``poll``/``wait`` reap it and signals reach it as with
``subprocess``. ``close()`` ends the launcher (its robots live on until reaped). Where the kernel
has no subreapers, or the launcher does not start, ``start`` returns None and the caller spawns
robots as before.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Optional

from agent.launcher import become_subreaper, launcher_argv


class ForkedProcess:
    """A child process known by its pid: the part of ``subprocess.Popen`` the runtime uses."""

    def __init__(self, pid: int, args: list[str]) -> None:
        self.pid, self.args = pid, args
        self.returncode: Optional[int] = None

    def poll(self) -> Optional[int]:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:  # reaped elsewhere: gone, status unknown
                self.returncode = 0
                return self.returncode
            if pid == self.pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: Optional[float] = None) -> int:
        end = None if timeout is None else time.monotonic() + timeout
        delay = 0.001
        while self.poll() is None:
            if end is not None and time.monotonic() >= end:
                raise subprocess.TimeoutExpired(self.args, timeout)
            time.sleep(delay)
            delay = min(delay * 2, 0.02)
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class WarmLauncher:
    def __init__(self, proc: subprocess.Popen) -> None:
        self.proc = proc

    @classmethod
    def start(cls, env: dict, log_path: Path, timeout_s: float = 30.0) -> Optional["WarmLauncher"]:
        """The launcher, ready (it has imported everything), or None (module doc)."""
        launcher = cls.launch(env, log_path)
        return launcher if launcher is not None and launcher.wait_ready(timeout_s) else None

    @classmethod
    def launch(cls, env: dict, log_path: Path) -> Optional["WarmLauncher"]:
        """The launcher, started and still importing (``wait_ready`` waits for it: the caller
        starts other processes meanwhile), or None where the kernel has no subreapers."""
        if not sys.platform.startswith("linux") or not become_subreaper():
            return None
        with open(log_path, "ab") as log:
            proc = subprocess.Popen(launcher_argv(), stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=log,
                                    env=env, start_new_session=True)
        return cls(proc)

    def wait_ready(self, timeout_s: float = 30.0) -> bool:
        """Wait until the launcher has imported everything; False (and the launcher ended) if it
        does not say so within ``timeout_s``."""
        try:
            reply = self._reply(timeout_s)
        except (OSError, ValueError):
            reply = None
        if not reply or "ready" not in reply:
            self.close()
            return False
        return True

    def _reply(self, timeout_s: float) -> Optional[dict]:
        import select

        ready, _w, _x = select.select([self.proc.stdout], [], [], timeout_s)
        if not ready:
            return None
        line = self.proc.stdout.readline()
        return json.loads(line) if line else None

    def spawn(self, argv: list[str], log_path: Path, timeout_s: float = 30.0) -> ForkedProcess:
        """A robot running ``python -m agent argv`` (argv without the interpreter and ``-m agent``)."""
        self.proc.stdin.write((json.dumps({"argv": argv, "log": str(log_path)}) + "\n").encode())
        self.proc.stdin.flush()
        reply = self._reply(timeout_s)
        if not reply or "pid" not in reply:
            raise RuntimeError(f"the warm launcher could not start a robot: {reply and reply.get('error')}")
        return ForkedProcess(int(reply["pid"]), [sys.executable, "-m", "agent", *argv])

    def close(self) -> None:
        """End the launcher and reap it (idempotent)."""
        if self.proc.poll() is None:
            try:
                self.proc.stdin.close()
                self.proc.wait(timeout=5)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait()
        for f in (self.proc.stdin, self.proc.stdout):
            try:
                f.close()
            except OSError:
                pass

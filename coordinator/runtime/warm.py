"""The coordinator's side of the warm launcher (``agent.launcher``): start it, ask it for robots,
and hold each robot as a ``subprocess.Popen``-like handle.

``WarmLauncher.start(env)`` makes this process a child subreaper and starts the launcher
(``launch`` then ``wait_ready``: the coordinator starts the router and simworld in between);
``spawn(argv, log_path)`` (``request`` then ``result``: many requests may be in flight)
returns a ``ForkedProcess`` for a robot that is this process's child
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
        self._buf = b""  # what the launcher wrote past its last line read
        self._next_id = 0
        self._argv: dict[int, list[str]] = {}  # request id -> the robot's command line
        self._replies: dict[object, dict] = {}  # replies read before their ``result`` asked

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
        """The launcher's next line as JSON, None if none comes within ``timeout_s`` (or it ended).
        Read with ``os.read`` and split here: several replies may come in one read."""
        import select

        end = time.monotonic() + timeout_s
        fd = self.proc.stdout.fileno()
        while b"\n" not in self._buf:
            ready, _w, _x = select.select([fd], [], [], max(end - time.monotonic(), 0.0))
            if not ready:
                return None
            chunk = os.read(fd, 65536)
            if not chunk:
                return None
            self._buf += chunk
        line, self._buf = self._buf.split(b"\n", 1)
        return json.loads(line)

    def request(self, argv: list[str], log_path: Path) -> int:
        """Ask for a robot running ``python -m agent argv`` (argv without the interpreter and
        ``-m agent``) without waiting for it; ``result`` takes the request id this returns."""
        self._next_id += 1
        self.proc.stdin.write((json.dumps({"id": self._next_id, "argv": argv, "log": str(log_path)}) + "\n").encode())
        self.proc.stdin.flush()
        self._argv[self._next_id] = [sys.executable, "-m", "agent", *argv]
        return self._next_id

    def result(self, req_id: int, timeout_s: float = 30.0) -> ForkedProcess:
        """The robot of request ``req_id``, once the launcher tells its pid (other replies read
        meanwhile are kept for their own ``result``)."""
        end = time.monotonic() + timeout_s
        while req_id not in self._replies:
            reply = self._reply(max(end - time.monotonic(), 0.0))
            if reply is None:
                raise RuntimeError(f"the warm launcher did not answer request {req_id} within {timeout_s:g} s")
            self._replies[reply.get("id")] = reply
        reply = self._replies.pop(req_id)
        if "pid" not in reply:
            raise RuntimeError(f"the warm launcher could not start a robot: {reply.get('error')}")
        return ForkedProcess(int(reply["pid"]), self._argv.pop(req_id))

    def spawn(self, argv: list[str], log_path: Path, timeout_s: float = 30.0) -> ForkedProcess:
        """A robot running ``python -m agent argv``, once it is set up (``request`` + ``result``)."""
        return self.result(self.request(argv, log_path), timeout_s)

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

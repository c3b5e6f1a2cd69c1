"""The warm launcher: one process that has imported everything a robot needs, forking robots.

Starting a robot with ``python -m agent`` costs ~0.3-0.5 s of CPU in imports (numpy, zenoh,
msgpack, the brain and the gossip) before it opens its session: 100 robots on 2 cores took
14-21 s to tick 0. The launcher (``python -m agent.launcher``, started by the coordinator with
pipes on its standard input and output) imports all of it once (``WARM_MODULES``), freezes the garbage collector's
view of those objects (``gc.freeze``: they are never traversed, so their pages stay shared) and
then, for every request, forks a robot that runs ``agent.process.main`` with the request's argv.
The robots share the imported pages copy-on-write (PSS, not RSS, shows it).

Fork safety (``docs/zenoh.md``: a process that ever opened a zenoh session cannot fork): the
launcher imports ``zenoh`` but never opens a session, and it is single-threaded; each robot
opens its own session after the fork. BLAS pools are set to one thread before numpy loads.

Protocol (one JSON object per line): the launcher prints ``{"ready": pid}``; each request
``{"id": any, "argv": [...], "log": path}`` is forked at once and answered, once its robot is set
up, ``{"id": its id, "pid": robot pid}`` or ``{"id": its id, "error": text}`` (``id`` is
optional). Requests are pipelined: the coordinator sends the next without waiting for a reply,
and replies come in the order the robots got set up, so a swarm's forks are not one round trip
each through four processes (on a loaded machine each hop waits for a CPU). End of input ends
the launcher, once the robots it forked have been answered for (its parent is gone or done).

Each robot is forked twice (launcher -> short-lived middle -> robot, the middle exits at once),
so the robot is re-parented to the nearest *child subreaper*: the coordinator marks itself one
(``become_subreaper``), so it is the robot's parent as with ``subprocess``: it reaps it, signals
it, sees it in ``/proc`` as its child, and the robot's ``watch_parent`` watches it. The robot
starts a new session (``setsid``), its standard input is ``/dev/null``, its output appends to
its log, and its command line (``/proc/<pid>/cmdline``, ``ps``) is rewritten to the argv it
would have had if spawned, ``python -m agent --robot N ...``: the launcher's own command line
holds the room for it (``TITLE_ROOM``).
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):  # before numpy loads
    os.environ.setdefault(_var, "1")

import ctypes  # noqa: E402
import gc  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
from typing import Iterable  # noqa: E402

TITLE_ROOM = 1024  # bytes of command line the launcher reserves for a robot's
# everything a robot imports, the brains it imports lazily (``agent.core.robot``) among them: a
# module a robot imports after the fork is compiled and run again in every robot (~10-30 ms of
# CPU each, no ``.pyc`` with PYTHONDONTWRITEBYTECODE), 100 robots at once on 2 cores
WARM_MODULES = ("agent.process", "agent.core.brain", "agent.core.fira", "wire.zenoh_bus")
PR_SET_PDEATHSIG, PR_SET_CHILD_SUBREAPER = 1, 36


def _prctl(option: int, arg: int) -> bool:
    try:
        return ctypes.CDLL(None, use_errno=True).prctl(option, arg, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def become_subreaper() -> bool:
    """Mark this process a child subreaper (Linux): orphaned descendants, the launcher's robots
    among them, become its children. False where the kernel does not offer it."""
    return _prctl(PR_SET_CHILD_SUBREAPER, 1)


def launcher_argv(python: str = sys.executable) -> list[str]:
    """The launcher's command line, with ``TITLE_ROOM`` bytes of room for a robot's."""
    return [python, "-m", "agent.launcher", "--title-room", "=" * TITLE_ROOM]


def set_cmdline(argv: list[str]) -> bool:
    """Rewrite ``/proc/self/cmdline`` in place (the argument area the kernel reads it from;
    setproctitle's method): False, unchanged, when ``argv`` does not fit."""
    try:
        with open("/proc/self/stat", "rb") as f:
            fields = f.read().rsplit(b")", 1)[1].split()
        start, end = int(fields[45]), int(fields[46])  # arg_start, arg_end (stat fields 48, 49)
    except (OSError, IndexError, ValueError):
        return False
    data = b"\0".join(a.encode() for a in argv) + b"\0"
    if len(data) > end - start:
        return False
    ctypes.memmove(start, data + b"\0" * (end - start - len(data)), end - start)
    return True


def _robot(argv: list[str], log_path: str, middle: int, python: str, ready_fd: int) -> None:
    """In the forked robot: wait to be re-parented, set up, tell the launcher its pid on
    ``ready_fd``, then become ``python -m agent argv``."""
    deadline = time.monotonic() + 5.0
    while os.getppid() == middle and time.monotonic() < deadline:
        time.sleep(0.001)
    code = 70
    try:
        os.setsid()  # a session (and process group) of its own, as start_new_session
        devnull = os.open(os.devnull, os.O_RDONLY)
        log = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        os.dup2(devnull, 0)
        os.dup2(log, 1)
        os.dup2(log, 2)
        os.close(devnull)
        os.close(log)
        sys.stdin = open(0, closefd=False)
        sys.stdout = open(1, "w", buffering=1, closefd=False)
        sys.stderr = open(2, "w", buffering=1, closefd=False)
        set_cmdline([python, "-m", "agent", *argv])
        os.write(ready_fd, str(os.getpid()).encode())
        os.close(ready_fd)
        gc.unfreeze()
        from agent.process import main

        code = main(argv) or 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    except KeyboardInterrupt:
        code = 0
    except BaseException:
        traceback.print_exc()
        code = 70
    finally:
        try:
            from wire.zenoh_bus import _close_all

            _close_all()
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


def _fork_robot(argv: list[str], log_path: str, python: str, inherited: Iterable[int] = ()) -> tuple[int, int]:
    """Fork a robot through a middle process (module doc) without waiting for it: returns (the
    read end of the pipe the robot writes its pid to once it is set up, the middle's pid).
    ``inherited``: descriptors the children must not keep (the pipes of robots still starting)."""
    r, w = os.pipe()
    middle = os.fork()
    if middle == 0:  # the middle: fork the robot, go
        try:
            os.close(r)
            for fd in inherited:
                os.close(fd)
            me = os.getpid()
            if os.fork() == 0:
                _robot(argv, log_path, me, python, w)
        finally:
            os._exit(0)
    os.close(w)
    return r, middle


class _Starting:
    """A robot forked, its pid not yet told: what the launcher reads from its pipe."""

    def __init__(self, req_id, middle: int) -> None:
        self.req_id, self.middle, self.data = req_id, middle, b""

    def reply(self) -> dict:
        """Once its pipe is closed: the pid the robot told, or why there is none."""
        os.waitpid(self.middle, 0)
        out = {"pid": int(self.data)} if self.data else {"error": "OSError: the robot died before it was set up"}
        return out if self.req_id is None else {"id": self.req_id, **out}


def warm_up() -> None:
    """Import ``WARM_MODULES`` (zenoh among them: imported, no session opened)."""
    import importlib

    for name in WARM_MODULES:
        importlib.import_module(name)


def serve(python: str = sys.executable) -> int:
    """The launcher's loop (module doc): requests are read as they come and each is forked at
    once; a reply is written when its robot is set up, so replies may come out of order (each
    names its request's ``id``)."""
    import select

    _prctl(PR_SET_PDEATHSIG, 15)  # SIGTERM when the coordinator dies
    warm_up()
    gc.collect()
    gc.freeze()
    out = sys.stdout

    def answer(reply: dict) -> None:
        out.write(json.dumps(reply) + "\n")
        out.flush()

    answer({"ready": os.getpid()})
    starting: dict[int, _Starting] = {}  # pipe read end -> its robot
    buf, eof = b"", False
    while not eof or starting:
        ready, _w, _x = select.select([*starting, *([] if eof else [0])], [], [])
        for fd in ready:
            if fd != 0:
                chunk = os.read(fd, 64)
                if chunk:
                    starting[fd].data += chunk
                    continue
                os.close(fd)
                answer(starting.pop(fd).reply())
                continue
            chunk = os.read(0, 65536)
            eof = not chunk
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                req_id = None
                try:
                    req = json.loads(line)
                    req_id = req.get("id")
                    r, middle = _fork_robot([str(a) for a in req["argv"]], str(req["log"]), python, starting)
                    starting[r] = _Starting(req_id, middle)
                except Exception as exc:  # a bad request or a failed fork is answered, never fatal
                    answer({**({} if req_id is None else {"id": req_id}), "error": f"{type(exc).__name__}: {exc}"})
    return 0


if __name__ == "__main__":
    sys.exit(serve())

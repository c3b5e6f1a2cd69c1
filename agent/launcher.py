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
``{"argv": [...], "log": path}`` is answered ``{"pid": robot pid}`` or ``{"error": text}``.
End of input ends the launcher (its parent is gone or done).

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


def _fork_robot(argv: list[str], log_path: str, python: str) -> int:
    """Fork a robot (through a middle process, module doc); its pid, once it is set up (its
    command line rewritten, its output on its log)."""
    r, w = os.pipe()
    middle = os.fork()
    if middle == 0:  # the middle: fork the robot, tell its pid, go
        try:
            os.close(r)
            me = os.getpid()
            if os.fork() == 0:
                _robot(argv, log_path, me, python, w)
        finally:
            os._exit(0)
    os.close(w)
    data = b""
    while True:
        chunk = os.read(r, 64)
        if not chunk:
            break
        data += chunk
    os.close(r)
    os.waitpid(middle, 0)
    if not data:
        raise OSError("the robot died before it was set up")
    return int(data)


def warm_up() -> None:
    """Import ``WARM_MODULES`` (zenoh among them: imported, no session opened)."""
    import importlib

    for name in WARM_MODULES:
        importlib.import_module(name)


def serve(python: str = sys.executable) -> int:
    """The launcher's loop (module doc)."""
    _prctl(PR_SET_PDEATHSIG, 15)  # SIGTERM when the coordinator dies
    warm_up()
    gc.collect()
    gc.freeze()
    out = sys.stdout
    out.write(json.dumps({"ready": os.getpid()}) + "\n")
    out.flush()
    for line in sys.stdin:
        try:
            req = json.loads(line)
            reply = {"pid": _fork_robot([str(a) for a in req["argv"]], str(req["log"]), python)}
        except Exception as exc:  # a bad request or a failed fork is answered, never fatal
            reply = {"error": f"{type(exc).__name__}: {exc}"}
        out.write(json.dumps(reply) + "\n")
        out.flush()
    return 0


if __name__ == "__main__":
    sys.exit(serve())

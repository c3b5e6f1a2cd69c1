"""The warm launcher (agent.launcher, coordinator.runtime.warm): robots forked from a process
that imported everything and opened no zenoh session, children of the coordinator."""

from __future__ import annotations

import os
import signal
import subprocess

import pytest

from coordinator.runtime.warm import ForkedProcess, WarmLauncher


def _stat(pid: int) -> list[str]:
    return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()


@pytest.fixture
def launcher(tmp_path):
    warm = WarmLauncher.start(dict(os.environ), tmp_path / "launcher.log")
    if warm is None:
        pytest.skip("no child subreaper on this kernel")
    yield warm
    warm.close()


def test_a_forked_robot_is_my_child_named_as_if_spawned(launcher, tmp_path):
    # the launcher holds no zenoh runtime: it is single-threaded (a session would add threads)
    assert len(os.listdir(f"/proc/{launcher.proc.pid}/task")) == 1
    # a robot whose router never answers blocks in zenoh.open: alive long enough to look at
    argv = ["--robot", "3", "--run-id", "t", "--connect", "tcp/127.0.0.1:9"]
    robot = launcher.spawn(argv, tmp_path / "robot-3.log")
    try:
        assert isinstance(robot, ForkedProcess) and robot.poll() is None
        assert int(_stat(robot.pid)[1]) == os.getpid()  # re-parented to this subreaper
        assert int(_stat(robot.pid)[3]) == robot.pid  # a session of its own (setsid)
        cmdline = open(f"/proc/{robot.pid}/cmdline", "rb").read().split(b"\0")
        assert [a.decode() for a in cmdline if a][-len(argv) - 2:] == ["-m", "agent", *argv]
    finally:
        robot.send_signal(signal.SIGKILL)
        assert robot.wait(10) == -signal.SIGKILL
    assert robot.poll() == -signal.SIGKILL  # reaped once, the status kept


def test_a_robot_that_exits_is_reaped_with_its_status_and_its_output_in_its_log(launcher, tmp_path):
    robot = launcher.spawn(["--robot", "1", "--run-id", "t", "--delivery", "nowhere"], tmp_path / "r1.log")
    assert robot.wait(20) == 2  # argparse's usage error, from agent.process.main
    assert "--delivery" in (tmp_path / "r1.log").read_text()
    other = launcher.spawn(["--robot", "2", "--run-id", "t", "--connect", "tcp/127.0.0.1:9"], tmp_path / "r2.log")
    try:
        with pytest.raises(subprocess.TimeoutExpired):
            other.wait(0.2)
    finally:
        other.kill()
        other.wait(10)


_IMPORTS_AFTER_WARM_UP = r"""
import sys, tempfile
from pathlib import Path
import coordinator.runtime.inproc as inproc  # the harness: an in-process run drives robots as a process does
from coordinator.bench.scale.scenario import scale_scenario
from agent.launcher import warm_up
warm_up()
before = set(sys.modules)
for method in ("shoal", "fira"):
    inproc.run_inproc(scale_scenario(4, 0.5), Path(tempfile.mkdtemp()), method)
print(sorted(m for m in set(sys.modules) - before if m.startswith(("agent", "wire"))))
"""


def test_a_forked_robot_imports_nothing_the_launcher_did_not():
    # a module first imported after the fork is compiled and run again in every robot
    import sys

    out = subprocess.run([sys.executable, "-c", _IMPORTS_AFTER_WARM_UP], capture_output=True, text=True,
                         timeout=120, check=True).stdout
    assert out.strip().splitlines()[-1] == "[]"

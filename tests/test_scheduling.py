"""A robot's threads on a loaded machine (agent.scheduling): zenoh's threads before its brain."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from agent.scheduling import CALLBACK_SWITCH_INTERVAL_S, ENV_MAIN_NICE, ROBOT_MAIN_NICE, main_nice_increment
from coordinator.runtime.configs import robot_configs
from simworld.scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]


def _thread_nices(pid: int) -> dict[int, tuple[str, int]]:
    """{tid: (thread name, nice value)} of every thread of ``pid``, from /proc."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            name = open(f"/proc/{pid}/task/{tid}/comm").read().strip()
            stat = open(f"/proc/{pid}/task/{tid}/stat").read().rsplit(")", 1)[1].split()
        except FileNotFoundError:  # the thread ended meanwhile
            continue
        out[int(tid)] = (name, int(stat[16]))  # field 19 of stat: nice
    return out


def test_the_increment_comes_from_the_environment_or_the_default():
    assert main_nice_increment({}) == ROBOT_MAIN_NICE
    assert main_nice_increment({ENV_MAIN_NICE: "0"}) == 0
    assert main_nice_increment({ENV_MAIN_NICE: "7"}) == 7
    for bad in ("-1", "20", "five", ""):
        with pytest.raises(ValueError, match=ENV_MAIN_NICE):
            main_nice_increment({ENV_MAIN_NICE: bad})


_YIELD = r"""
import os, sys, threading, time
from agent.scheduling import yield_main_thread
started = threading.Event()
t = threading.Thread(target=lambda: (started.set(), time.sleep(30)), daemon=True, name="io")
t.start(); started.wait()
base = os.getpriority(os.PRIO_PROCESS, 0)
now = yield_main_thread(int(sys.argv[1]))
print(base, now, os.getpriority(os.PRIO_PROCESS, t.native_id), sys.getswitchinterval())
"""


@pytest.mark.parametrize("step", [0, 3])
def test_only_the_calling_thread_yields(step):
    out = subprocess.run([sys.executable, "-c", _YIELD, str(step)], capture_output=True, text=True, check=True,
                         timeout=60, cwd=REPO).stdout.split()
    base, now, other, interval = int(out[0]), int(out[1]), int(out[2]), float(out[3])
    assert now == min(base + step, 19)
    assert other == base  # a thread that existed before keeps its nice value
    assert interval == (CALLBACK_SWITCH_INTERVAL_S if step else 0.005)


@pytest.mark.slow
def test_a_robot_process_decides_below_its_zenoh_threads(tmp_path):
    # a real robot with a real router: once declared, it waits for its first Sense (none comes)
    from tests.test_bus_contract import _Router

    router = _Router()
    config = robot_configs(load_scenario("paper-4.2"), "shoal", "lockstep")[0]
    robot = subprocess.Popen([sys.executable, "-m", "agent", "--config", "-", "--robot", "0", "--run-id", "sched",
                              "--connect", router.endpoint, "--start-timeout-s", "60"],
                             cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                             text=True, env={k: v for k, v in os.environ.items() if k != ENV_MAIN_NICE})
    try:
        robot.stdin.write(json.dumps(config.as_dict()))
        robot.stdin.close()
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            threads = _thread_nices(robot.pid)
            if threads.get(robot.pid, ("", 0))[1] != 0 and robot.poll() is None:
                break
            assert robot.poll() is None, robot.stderr.read()
            time.sleep(0.1)
        zenoh_nices = {nice for name, nice in threads.values() if name.startswith(("rx-", "tx-", "net-"))}
        assert threads[robot.pid][1] == ROBOT_MAIN_NICE  # the main thread decides
        assert zenoh_nices == {0}  # zenoh's network threads (they exist: the session is open)
    finally:
        robot.kill()
        robot.wait(10)
        router.stop()

"""One floor run: a router, N floor robots and the floor world on loopback, measured from the side.

``run_one`` starts the router as a Shoal run does (``coordinator.runtime.children.Router``, the
run's identities and ACL from ``coordinator.runtime.trust.create_trust``: usrpwd by default, as
``shoal bench scale``), the N robot processes (``robot``, or ``bare`` for the plain-zenoh
variant) with Shoal's robot environment, then the world (``world``), all ``subprocess``-spawned
zenoh clients. The world pauses at both ends of the measured window with every process idle;
there the bench reads every thread of every process (``coordinator.bench.scale.breakdown``:
``snapshot`` over ``proc_stats.thread_sched``), so the CPU between the two readings is exactly
that of the window's ticks. The robots' counters (``tally``) come from their ``--stats`` files.

The row: ``ticks``, ``window_s``, ``ticks_per_s``; ``ms``: CPU per robot tick by part (``main``
the robot's main thread, ``zenoh`` zenoh's threads in the robot, ``py_threads`` its other
Python threads, ``router`` / N, ``world`` / N, ``total``); ``robot_threads``; per robot tick
the robots' counters (``per_robot_tick``: samples in, beacons, wake-ups, phase CPU) and the
expected beacon deliveries of the plan; the check (``complete``: every tick done, nothing late,
every beacon a robot waited for in, every delivery the plan predicts made); load averages.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Optional

from coordinator.bench.floor.plan import FloorPlan
from coordinator.bench.floor.tally import FIELDS
from coordinator.bench.scale.breakdown import ThreadSnapshots, breakdown_fields, snapshot
from coordinator.bench.scale.measure import MachineWatch
from coordinator.runtime.children import ROBOT_ENV, Router, free_port, reap
from coordinator.runtime.trust import create_trust
from wire.acl import SIMWORLD, robot_identity

VARIANTS = {"shoal": "coordinator.bench.floor.robot", "bare": "coordinator.bench.floor.bare"}
END_WAIT_S = 60.0  # after the STOP Sense, for every robot to write its counters and exit
# between robot spawns: each costs ~0.15 s of CPU (interpreter, imports, session); 200 at once on
# 2 cores would queue the later sessions' authentication near the client's 30 s connect timeout
SPAWN_GAP_S = 0.08


class FloorRunError(RuntimeError):
    pass


def run_one(plan: FloorPlan, run_dir: Path, seconds: float, warmup_s: float = 2.0, variant: str = "shoal",
            security: str = "usrpwd", progress: Callable[[str], None] = print) -> dict:
    """The row of one floor run of ``plan`` (module doc). Raises ``FloorRunError`` if the world
    does not get through its protocol (a robot that did not come up, a process that died)."""
    run_dir = Path(run_dir)
    if run_dir.exists():
        shutil.rmtree(run_dir)
    (run_dir / "plan").mkdir(parents=True)
    (run_dir / "stats").mkdir()
    (run_dir / "logs").mkdir()
    n = len(plan.robots)
    trust = create_trust(run_dir, plan.keys, range(n), security, free_port())
    env = dict(os.environ, SHOAL_PARENT_PID=str(os.getpid()))
    router = Router(run_dir / "logs" / "router.log", trust.endpoint, trust.router_config)
    robots: list[subprocess.Popen] = []
    world: Optional[subprocess.Popen] = None
    logs = []
    machine = MachineWatch()
    try:
        for r in plan.robots:
            log = open(run_dir / "logs" / f"robot-{r.robot}.log", "wb")
            logs.append(log)
            cfg = trust.client_config(robot_identity(r.robot))
            robots.append(subprocess.Popen(
                [sys.executable, "-m", VARIANTS[variant], "--plan", str(r.write(run_dir / "plan" / f"{r.robot}.json")),
                 "--stats", str(run_dir / "stats" / f"{r.robot}.json"), "--connect", trust.endpoint,
                 *(["--zenoh-config", str(cfg)] if cfg else [])],
                stdout=log, stderr=subprocess.STDOUT, env=dict(env, **ROBOT_ENV), start_new_session=True))
            time.sleep(SPAWN_GAP_S)
        cfg = trust.client_config(SIMWORLD)
        world = subprocess.Popen(
            [sys.executable, "-m", "coordinator.bench.floor.world", "--run-id", plan.run_id, "--robots", str(n),
             "--sense-bytes", str(plan.robots[0].sense_bytes), "--seconds", str(seconds), "--warmup-s", str(warmup_s),
             "--connect", trust.endpoint, *(["--zenoh-config", str(cfg)] if cfg else [])],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=open(run_dir / "logs" / "world.log", "wb"),
            env=env, start_new_session=True, text=True)
        roles = {router.proc.pid: "router", world.pid: "simworld", **{p.pid: "robot" for p in robots}}
        snaps, done, t_up = _follow(world, roles, n, progress)
        _wait_all(robots, END_WAIT_S)
        machine.after(ours=set(roles))
    finally:
        reap([p for p in ([world] if world else []) + robots], grace_s=5.0)
        router.stop()
        trust.remove()
        for log in logs:
            log.close()
    return _row(plan, variant, security, snaps, done, t_up, run_dir, machine)


def _follow(world: subprocess.Popen, roles: dict[int, str], n: int, progress) -> tuple[ThreadSnapshots, dict, float]:
    """Read the world's lines (``world`` module doc), snapshot at its pauses, until ``DONE``."""
    snaps = ThreadSnapshots()
    start = time.monotonic()
    t_up = None
    for line in world.stdout:
        word, _, rest = line.strip().partition(" ")
        if word == "UP":
            t_up = time.monotonic() - start
            progress(f"    {n} robots up after {t_up:.1f} s; warming up")
        elif word == "PAUSE":
            snap = snapshot(roles, int(rest))
            if snaps.first is None:
                snaps.first = snap
            else:
                snaps.last = snap
            world.stdin.write("go\n")
            world.stdin.flush()
        elif word == "TICK":
            t, s = rest.split()
            progress(f"    tick {t}, {s} s into the window")
        elif word == "DONE":
            return snaps, json.loads(rest), t_up
        elif word == "ERROR":
            raise FloorRunError(f"floor world: {rest}")
    raise FloorRunError(f"the floor world exited ({world.wait()}) before it was done")


def _wait_all(procs: list[subprocess.Popen], timeout_s: float) -> None:
    end = time.monotonic() + timeout_s
    for p in procs:
        try:
            p.wait(timeout=max(end - time.monotonic(), 0.05))
        except subprocess.TimeoutExpired:
            pass


def _robot_stats(run_dir: Path, n: int) -> tuple[dict, list[str]]:
    """The sum of the robots' window counters, and the problems (a robot without counters, an error)."""
    total = dict.fromkeys(FIELDS, 0)
    problems = []
    for r in range(n):
        path = run_dir / "stats" / f"{r}.json"
        if not path.exists():
            problems.append(f"robot {r}: no counters")
            continue
        d = json.loads(path.read_text())
        if d.get("error"):
            problems.append(f"robot {r}: {d['error']}")
        if d.get("window") is None:
            problems.append(f"robot {r}: no window")
            continue
        for k in FIELDS:
            total[k] += d["window"][k]
    return total, problems


def _row(plan: FloorPlan, variant: str, security: str, snaps: ThreadSnapshots, done: dict, t_up: float,
         run_dir: Path, machine: MachineWatch) -> dict:
    n = len(plan.robots)
    ticks = done["t1"] - done["t0"]
    counts, problems = _robot_stats(run_dir, n)
    rt = n * ticks or 1  # robot ticks in the window
    b = breakdown_fields(snaps, None, n)
    ms = dict(b.get("ms", {}))
    if "simworld" in ms:
        ms["world"] = ms.pop("simworld")  # breakdown's role name for the world process
    expected = {"ticks": rt, "senses": rt, "beacons_heard": ticks * sum(len(r.hears) for r in plan.robots),
                "beacons_in": ticks * sum(r.deliveries for r in plan.robots)}
    bad = {k: (counts[k], v) for k, v in expected.items() if counts[k] != v}
    bad.update({k: (counts[k], 0) for k in ("beacon_timeouts", "beacons_missing", "beacons_other_tick") if counts[k]})
    bad.update({k: (done[k], 0) for k in ("cmds_late", "cmds_other_tick", "ticks_late") if done[k]})
    if done["cmds_in"] != rt:
        bad["cmds_in"] = (done["cmds_in"], rt)
    per = {(f"cpu_ms_{k[len('cpu_us_'):]}" if k.startswith("cpu_us_") else k):
           round(v / rt / (1000.0 if k.startswith("cpu_us_") else 1.0), 6) for k, v in counts.items()}
    per["samples_in"] = round((counts["senses"] + counts["beacons_in"]) / rt, 6)
    return {
        "variant": variant, "divisions": plan.divisions, "robots": n, "security": security,
        "cells_per_robot": round(plan.per_robot("cell_exprs"), 2), "hears_per_robot": round(plan.per_robot("hears"), 3),
        "deliveries_per_robot_tick": round(plan.per_robot("deliveries"), 3),
        "ticks": ticks, "window_s": done["window_s"], "ticks_per_s": round(ticks / done["window_s"], 3),
        "ms": ms, "robot_threads": b.get("robot_threads", {}),
        "main_switches_per_tick": b.get("main_switches_per_tick"),
        "robot_switches_per_tick": b.get("robot_switches_per_tick"),
        "main_runq_ms_per_tick": b.get("main_runq_ms_per_tick"),
        "robot_runq_ms_per_tick": b.get("robot_runq_ms_per_tick"),
        "per_robot_tick": per, "world": done, "up_s": round(t_up, 1) if t_up is not None else None,
        "complete": not bad and not problems, "mismatches": {k: list(v) for k, v in bad.items()},
        "problems": problems[:20], **machine.fields(), "run_dir": str(run_dir),
    }

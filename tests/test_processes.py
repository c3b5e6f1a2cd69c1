"""One OS process per robot over a real zenoh router on loopback: determinism against the
in-process runner, neighbour-only delivery, faults, clean shutdown, and the README's quick start."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from coordinator.check.invariants import check_run
from coordinator.runtime.run import run_scenario
from simworld.scenario import ScenarioError, load_scenario, load_scenario_text
from wire.lifecycle import process_running

pytestmark = pytest.mark.slow
REPO = Path(__file__).resolve().parent.parent

RANDOM_A = """
name = "rand-a"
seed = 11
[world]
size_m = [50, 50]
dt_s = 0.1
max_time_s = 40
[robots]
count = 6
region = [5, 5, 20, 20]
[[targets]]
position = [42, 40]
[[targets]]
position = [8, 44]
[[obstacles]]
rect = [14, 28, 34, 29]
"""



def _run(scenario, out: Path, runtime: str, faults=None):
    return run_scenario(scenario, runtime, "shoal", out, faults or [], "lockstep", quiet=True)[1]


def _no_children_left(run_dir: Path) -> None:
    pids = json.loads((run_dir / "logs" / "pids.json").read_text())
    every = [pids["router"], pids["simworld"], *pids["robots"].values(), *pids["extra"]]
    assert not [p for p in every if process_running(p)], "a child of the run outlived it"


def _no_tracebacks(run_dir: Path) -> None:
    for log in (run_dir / "logs").glob("*.log"):
        assert "Traceback" not in log.read_text(errors="replace"), f"{log.name} has a traceback"


def random_scenario(k: int):
    """Seeded random case k: 9-25 robots, 1-3 targets, 0-2 bars in a 40 x 40 m world, 15 s: small
    enough that groups form, capture and hold (a holding robot commands its sensed heading)."""
    rng = np.random.default_rng(np.random.SeedSequence(2026, spawn_key=(k,)))
    robots = int(rng.integers(9, 26))
    targets = [[float(v) for v in np.round(rng.uniform(4, 36, 2), 1)] for _ in range(int(rng.integers(1, 4)))]
    bars = [[int(x), int(y), int(x) + int(rng.integers(3, 10)), int(y)]
            for x, y in rng.integers(8, 28, (int(rng.integers(0, 3)), 2))]
    lines = [f'name = "rand-{k:02d}"', f"seed = {k}", "[world]", "size_m = [40, 40]", "max_time_s = 15",
             "[robots]", f"count = {robots}", "region = [2, 2, 38, 38]"]
    lines += [f"[[targets]]\nposition = {t}" for t in targets]
    lines += [f"[[obstacles]]\nrect = {r}" for r in bars]
    try:
        return load_scenario_text("\n".join(lines) + "\n", f"rand-{k:02d}")
    except ScenarioError:  # a target inside a bar: move the bars out of the way
        return load_scenario_text("\n".join(lines[:8 + len(targets)]) + "\n", f"rand-{k:02d}")


@pytest.mark.parametrize("name", ["paper-4.1", "paper-4.2", "paper-4.3", *(f"rand-{k:02d}" for k in range(20))])
def test_lockstep_processes_reproduce_inproc_trajectories(name, tmp_path):
    """The house issue's contract: both runtimes run the same nodes, so a lockstep process run
    is the in-process run, bit for bit, on the paper's scenarios and 20 seeded random ones."""
    scenario = random_scenario(int(name[5:])) if name.startswith("rand-") else load_scenario(name)
    inproc = _run(scenario, tmp_path / "inproc", "inproc")
    procs = _run(scenario, tmp_path / "processes", "processes")
    assert procs["trajectory_sha256"] == inproc["trajectory_sha256"]
    assert procs["messages"]["pose_from_outside_cells"] == 0
    _no_children_left(tmp_path / "processes")
    _no_tracebacks(tmp_path / "processes")
    if name.startswith("paper"):
        assert procs["all_foraged"] and procs["obstacle_collisions"] == 0 and procs["robot_collisions"] == 0
    if name == "paper-4.2":  # and the same hash twice
        again = _run(scenario, tmp_path / "again", "processes")
        assert again["trajectory_sha256"] == procs["trajectory_sha256"]


def test_realtime_clock_starts_after_every_robot_decided_and_groups_form(tmp_path):
    """Real time: tick 0 waits for every robot's first decision (boot is not mission time), then
    ticks run on the wall clock; the robots still agree on one grouping and every invariant holds."""
    from wire.ticklog import load_run

    scenario = load_scenario_text(RANDOM_A.replace("max_time_s = 40", "max_time_s = 4"), "rand-a-rt")
    out = tmp_path / "rt"
    m = run_scenario(scenario, "processes", "shoal", out, [], "realtime", quiet=True)[1]
    header, ticks, end = load_run(out)
    assert header["clock"] == "realtime" and m["end_reason"] == "max_time"
    assert [r["t"] for r in ticks] == list(range(41))  # 40 ticks integrated and the final poses
    assert ticks[0]["late"] == [] and len(ticks[0]["cmds"]) == 6  # the boot barrier
    walls = [r["wall_s"] for r in ticks[:-1]]
    assert walls == sorted(walls)
    # every robot is in a group of the same epoch by the end (cmd: id, heading, speed, epoch, group, ...)
    last = ticks[-2]["cmds"]
    assert len({c[3] for c in last}) == 1 and all(c[3] >= 0 and c[4] >= 0 for c in last)
    assert check_run(out) == []
    _no_tracebacks(out)
    _no_children_left(out)


def test_realtime_partition_keeps_gossip_on_its_side_and_check_passes(tmp_path):
    """Real time, partition x < 35 for 6 s: zenoh still delivers the other side's beacons to the
    robot processes (the radio model is simworld's in_range), so no beacon of a robot out of
    range at its tick may feed the gossip, not even one superseded before the decision. A leak
    made each side merge with the other's epochs and re-split every few ticks (agreement violations)."""
    import dataclasses

    scenario = dataclasses.replace(load_scenario("paper-4.2"), max_time_s=12.0)
    out = tmp_path / "rtp"
    m = run_scenario(scenario, "processes", "shoal", out, ["partition:x<35@3+6"], "realtime", quiet=True)[1]
    f = m["faults"][0]
    assert f["kind"] == "partition" and f["one_grouping_after_heal_s"] is not None
    assert check_run(out) == []
    _no_tracebacks(out)


def test_neighbour_only_delivery_with_50_robots(tmp_path):
    scenario = load_scenario_text("""
name = "spread-50"
seed = 5
[world]
size_m = [200, 200]
dt_s = 0.1
max_time_s = 3
[robots]
count = 50
region = [2, 2, 197, 197]
[[targets]]
position = [100, 199]
[params]
comm_radius_m = 25.0
""", "spread-50")
    m = _run(scenario, tmp_path / "spread", "processes")
    msgs = m["messages"]
    assert msgs["robots_reporting"] == 50
    assert msgs["pose_from_outside_cells"] == 0
    assert msgs["in_range_per_robot_tick"] > 0
    assert msgs["pose_received_per_robot_tick"] <= 1.5 * msgs["in_range_per_robot_tick"]
    _no_children_left(tmp_path / "spread")


def test_kill_a_robot_is_dropped_within_a_second_and_the_run_completes(tmp_path):
    m = _run(load_scenario("paper-4.2"), tmp_path / "kill", "processes", ["kill:r3@3"])
    f = m["faults"][0]
    assert f["kind"] == "kill" and f["robots"] == [3]
    # dropped on liveliness loss (SIGKILL closes the TCP link); timed in simulated seconds here,
    # the wall-clock time is a bench number (shoal bench reelect), never a test assertion
    assert f["dropped_after_s"] is not None and f["dropped_after_s"] <= 1.0
    assert m["end_reason"] == "foraged"
    # the neighbours stopped waiting for its beacon when its liveliness token vanished
    assert m["messages"]["beacon_timeouts"] == 0
    _no_tracebacks(tmp_path / "kill")


def test_pause_crashes_nothing(tmp_path):
    m = _run(load_scenario("paper-4.2"), tmp_path / "pause", "processes", ["pause:r3@3+3"])
    assert m["end_reason"] in ("foraged", "max_time")
    _no_tracebacks(tmp_path / "pause")
    _no_children_left(tmp_path / "pause")


def test_garbage_everywhere_changes_nothing_but_the_reject_counters(tmp_path):
    scenario = load_scenario("paper-4.2")
    clean = _run(scenario, tmp_path / "clean", "inproc")
    m = _run(scenario, tmp_path / "garbage", "processes", ["garbage:all@0+999"])
    assert m["messages"]["rejected_total"] > 0
    assert m["trajectory_sha256"] == clean["trajectory_sha256"]
    _no_tracebacks(tmp_path / "garbage")


def test_pilot_kill_is_acknowledged_within_a_second_and_check_passes(tmp_path):
    m = _run(load_scenario("paper-4.2"), tmp_path / "kp", "processes", ["kill:pilot@4"])
    f = m["faults"][0]
    assert f["pilot_hit"] and f["recovered_after_s"] is not None and f["recovered_after_s"] <= 1.0
    assert m["all_foraged"]
    assert check_run(tmp_path / "kp") == []


def test_paused_pilot_is_replaced_and_steps_down_on_resume(tmp_path):
    m = _run(load_scenario("paper-4.2"), tmp_path / "pp", "processes", ["pause:pilot@4+3"])
    f = m["faults"][0]
    assert f["pilot_hit"] and f["recovered_after_s"] is not None
    victim = f["robots"][0]
    assert check_run(tmp_path / "pp") == []
    last = m["groups"][-1]
    assert victim in {r for members in last["members"].values() for r in members}  # back in the swarm
    assert len(last["pilots"]) == len(last["members"])  # one pilot per group in the newest epoch


def test_partition_both_sides_keep_foraging_and_merge(tmp_path):
    """Two overlapping partitions in lockstep: both sides forage and merge, and the processes run
    is the in-process one bit for bit (simworld switches each partition at its tick from the
    header's ``partition_schedule``; a Control from the coordinator landed a tick or two late)."""
    faults = ["partition:x<35@3+6", "partition:y<20@5+2"]
    m = _run(load_scenario("paper-4.2"), tmp_path / "part", "processes", faults)
    f = m["faults"][0]
    assert m["all_foraged"]
    assert f["recovered_after_s"] is not None
    assert check_run(tmp_path / "part") == []
    inproc = _run(load_scenario("paper-4.2"), tmp_path / "inproc", "inproc", faults)
    assert m["trajectory_sha256"] == inproc["trajectory_sha256"]
    assert [(r["spec"], r["detected_after_s"]) for r in m["faults"]] == \
        [(r["spec"], r["detected_after_s"]) for r in inproc["faults"]]


def test_ctrl_c_stops_every_child_and_records_how_the_run_ended(tmp_path):
    out = tmp_path / "interrupted"
    p = subprocess.Popen([str(REPO / ".venv" / "bin" / "shoal"), "run", "paper-4.3", "--runtime", "processes",
                          "--out", str(out), "--quiet"], cwd=tmp_path)
    log = out / "ticks.log"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and (not log.exists() or log.stat().st_size < 20_000):
        time.sleep(0.2)
    p.send_signal(signal.SIGINT)
    assert p.wait(timeout=60) == 130
    run = json.loads((out / "run.json").read_text())
    assert run["ended"] == "interrupted"
    assert json.loads((out / "metrics.json").read_text())["end_reason"] == "interrupted"
    _no_children_left(out)


def test_a_killed_coordinator_leaves_no_child_behind_not_even_a_paused_one(tmp_path):
    """A SIGSTOPped robot cannot run its parent-watch thread; the kernel's parent-death SIGCONT
    (``wire.lifecycle``) wakes it, and it then sees the parent gone and stops."""
    out = tmp_path / "orphan"
    p = subprocess.Popen([str(REPO / ".venv" / "bin" / "shoal"), "run", "paper-4.2", "--fault", "pause:r0@1+60",
                          "--out", str(out), "--quiet"], cwd=tmp_path)
    log, pid_file = out / "ticks.log", out / "logs" / "pids.json"

    def paused() -> bool:  # the fault's event, not the header's fault plan, which names it from the start
        return log.exists() and b"fault_kind" in log.read_bytes() and pid_file.exists()

    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not paused():
        time.sleep(0.2)
    assert paused(), "the pause was never applied"
    p.kill()
    p.wait(timeout=10)
    pids = json.loads((out / "logs" / "pids.json").read_text())
    every = [pids["router"], pids["simworld"], *pids["robots"].values(), *pids["extra"]]
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and any(process_running(q) for q in every):
        time.sleep(0.2)
    try:
        _no_children_left(out)
    finally:  # never leave a stopped orphan on the machine, pass or fail
        for q in (q for q in every if process_running(q)):
            os.kill(q, signal.SIGCONT)
            os.kill(q, signal.SIGKILL)


def test_readme_quick_start(tmp_path):
    """The README's first command, as written there (the venv already exists here)."""
    readme = (REPO / "README.md").read_text()
    assert readme.index("make run") < readme.index("make test")
    out = tmp_path / "quickstart"
    r = subprocess.run(["make", "-s", "run", f"OUT={out}"], cwd=REPO, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    assert str(out) in r.stdout and "all foraged" in r.stdout
    m = json.loads((out / "metrics.json").read_text())
    assert m["runtime"] == "processes" and m["robots"] == 9 and m["all_foraged"]


def test_every_robot_asks_for_its_config_once_and_simworld_sees_every_token(tmp_path):
    """Start-up without retries: the coordinator serves the configs before the first robot
    starts, so each robot's one query is answered (``wire.startup`` stamps in its log)."""
    from wire.startup import read_stamps

    scenario = load_scenario_text(RANDOM_A.replace("max_time_s = 40", "max_time_s = 0.5"), "rand-a-short")
    _run(scenario, tmp_path, "processes")
    robots = {int(p.stem.split("-")[1]): read_stamps(p) for p in (tmp_path / "logs").glob("robot-*.log")}
    assert sorted(robots) == list(range(6))
    assert {r: s["counts"]["config_queries"] for r, s in robots.items()} == {r: 1 for r in range(6)}
    assert all(s["main"] <= s["session"] <= s["config"] <= s["declared"] <= s["tick0"] for s in robots.values())
    world = read_stamps(tmp_path / "logs" / "simworld.log")
    assert sorted(int(r) for r in world["tokens"]) == list(range(6))
    assert max(world["tokens"].values()) <= world["robots_up"]

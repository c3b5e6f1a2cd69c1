"""The in-process runner end to end (coordinator/run.py + inproc.py): the paper's three scenarios,
determinism, FIRA through the same runner, faults, and the invariant checker on those runs."""

from __future__ import annotations

import dataclasses
import json
import math

import pytest

from coordinator.check.invariants import check_run
from coordinator.runtime.run import run_scenario
from simworld.scenario import load_scenario, load_scenario_text
from wire.physics import Physics
from wire.ticklog import load_run

REGION = """\
name = "region"
seed = {seed}
[world]
size_m = [30, 30]
dt_s = 0.1
max_time_s = 4
[robots]
count = 4
region = [2, 2, 12, 12]
[[targets]]
position = [25, 25]
[[targets]]
position = [3, 27]
"""


def run(tmp_path_factory, scenario, name, **kw):
    out = tmp_path_factory.mktemp(name)
    run_dir, metrics = run_scenario(scenario, runtime="inproc", out=out, quiet=True, **kw)
    return run_dir, metrics


@pytest.fixture(scope="module")
def paper(tmp_path_factory):
    """One run of each paper scenario: {name: (run_dir, metrics)}."""
    return {name: run(tmp_path_factory, load_scenario(name), name)
            for name in ("paper-4.1", "paper-4.2", "paper-4.3")}


@pytest.fixture(scope="module")
def killed(tmp_path_factory):
    return run(tmp_path_factory, load_scenario("paper-4.2"), "kill", faults=["kill:pilot@4"])


@pytest.fixture(scope="module")
def partitioned(tmp_path_factory):
    return run(tmp_path_factory, load_scenario("paper-4.2"), "partition", faults=["partition:x<35@3+6"])


@pytest.mark.parametrize("name", ["paper-4.1", "paper-4.2", "paper-4.3"])
def test_paper_scenario_forages_every_target_without_collisions(paper, name):
    run_dir, m = paper[name]
    sc = load_scenario(name)
    assert m["all_foraged"] and m["end_reason"] == "foraged"
    assert sorted(c["target"] for c in m["captures"]) == list(range(len(sc.targets)))
    assert m["obstacle_collisions"] == 0
    assert m["robot_collisions"] == 0
    assert m["min_robot_separation_m"] > Physics().robot_collision_m
    assert m["mission_time_s"] < sc.max_time_s
    assert m["robots"] == 9 and m["method"] == "shoal" and m["runtime"] == "inproc"
    assert check_run(run_dir) == []


def test_paper_4_1_is_one_group(paper):
    _, m = paper["paper-4.1"]
    first = m["groups"][0]
    assert first["agreed"] and list(first["members"]) == ["0"]
    assert first["members"]["0"] == list(range(9)) and len(first["pilots"]) == 1


def test_paper_4_2_first_epoch_has_two_groups(paper):
    _, m = paper["paper-4.2"]
    first = m["groups"][0]
    assert first["agreed"]
    assert sorted(first["members"]) == ["0", "1"]
    members = first["members"]["0"] + first["members"]["1"]
    assert sorted(members) == list(range(9)) and all(first["members"][g] for g in ("0", "1"))
    assert len(first["pilots"]) == 2
    assert {c["target"] for c in m["captures"]} == {0, 1}


def test_paper_4_3_last_epoch_is_one_group_of_all_nine(paper):
    run_dir, m = paper["paper-4.3"]
    assert len(m["groups"][0]["members"]) == 2  # phase 0: two sub-groups
    last = m["groups"][-1]
    assert last["agreed"]
    assert last["members"] == {"2": list(range(9))}  # phase 1: everyone forages the new target 2
    assert len(last["pilots"]) == 1
    # the new target is captured after both phase-0 targets
    times = {c["target"]: c["time_s"] for c in m["captures"]}
    assert times[2] > max(times[0], times[1])
    header, ticks, _ = load_run(run_dir)
    assert any(ev["kind"] == "phase" for r in ticks for ev in r["ev"])


def test_same_seed_same_trajectory_hash(tmp_path_factory):
    a = run(tmp_path_factory, load_scenario_text(REGION.format(seed=1), "r1"), "r1")
    b = run(tmp_path_factory, load_scenario_text(REGION.format(seed=1), "r1"), "r1b")
    assert len(a[1]["groups"][0]["members"]) == 2  # sub-groups and gossip take part
    assert a[1]["trajectory_sha256"] == b[1]["trajectory_sha256"]
    assert load_run(a[0])[2]["trajectory_sha256"] == a[1]["trajectory_sha256"]  # live hash = log's hash
    assert (a[0] / "ticks.log").read_bytes() == (b[0] / "ticks.log").read_bytes()


def test_different_seed_on_a_region_scenario_changes_the_hash(tmp_path_factory):
    a = run(tmp_path_factory, load_scenario_text(REGION.format(seed=1), "r1"), "r1c")[1]
    c = run(tmp_path_factory, load_scenario_text(REGION.format(seed=2), "r2"), "r2")[1]
    assert a["trajectory_sha256"] != c["trajectory_sha256"]


def test_run_dir_holds_the_scenario_as_run(paper):
    run_dir, _ = paper["paper-4.2"]
    again = load_scenario(run_dir / "scenario.toml")
    assert dataclasses.replace(again, source="x") == dataclasses.replace(load_scenario("paper-4.2"), source="x")
    info = json.loads((run_dir / "run.json").read_text())
    assert info["ended"] == "foraged" and info["runtime"] == "inproc" and info["faults"] == []


def test_fira_runs_through_the_same_runner(tmp_path_factory):
    sc = dataclasses.replace(load_scenario("paper-4.2"), max_time_s=15.0)
    run_dir, m = run(tmp_path_factory, sc, "fira", method="fira")
    assert m["method"] == "fira" and m["end_reason"] in ("foraged", "max_time")
    assert m["ticks"] > 0 and m["mean_travel_m"] > 0
    header, ticks, end = load_run(run_dir)
    assert header["method"] == "fira" and end is not None
    assert all(c[3] == -1 and c[4] == -1 and not c[5] for r in ticks for c in r["cmds"])  # no sub-groups
    assert check_run(run_dir) == []


def test_killing_the_pilot_still_forages_and_passes_check(killed):
    run_dir, m = killed
    assert m["all_foraged"] and m["obstacle_collisions"] == 0
    (fault,) = m["faults"]
    assert fault["kind"] == "kill" and fault["pilot_hit"] and len(fault["robots"]) == 1
    assert fault["recovered_after_s"] is not None
    dead = fault["robots"][0]
    assert m["groups"][0]["pilots"].count(dead) == 1 and dead not in m["groups"][-1]["pilots"]
    assert len(m["groups"]) >= 2
    assert check_run(run_dir) == []


def test_partition_still_forages_and_passes_check(partitioned):
    run_dir, m = partitioned
    assert m["all_foraged"] and m["obstacle_collisions"] == 0 and m["robot_collisions"] == 0
    header, ticks, _ = load_run(run_dir)
    during = [r for r in ticks if 3.5 <= r["s"] < 9.0]
    # each side regrouped on its own: two epochs live at once, distinguished by their lowest member
    assert any(len({c[3] for c in r["cmds"]}) == 2 for r in during)
    (fault,) = m["faults"]
    assert fault["kind"] == "partition" and fault["one_grouping_after_heal_s"] is not None
    assert check_run(run_dir) == []


def test_no_robot_drives_into_robots_paused_for_five_seconds(tmp_path):
    """paper-4.2 with robots 4-6 paused at 5.5 s for 5 s. In-process a pause withdraws the robot's
    liveliness token, so simworld drops it from the run, as when a host is cut off or a lease
    runs out; its body stands where it stopped. Robot 8's way ran through robot 6's spot: before
    bodies were sensed it heard nothing of robot 6, had no body for it and drove to 0.16 m of it
    (the world counted nothing: the collision showed only once robot 6 came back). Now the world
    reports a dropped robot's body to the robots near it (``Sense.bodies``): no live robot comes
    within ``robot_collision_m`` of one, the three resume where they stood, and the run forages."""
    from coordinator.report.metrics import compute_metrics
    from coordinator.runtime.faults import FaultInjector, FaultPlan
    from coordinator.runtime.inproc import InprocRun, NodeActuator

    scenario = load_scenario("paper-4.2")
    specs = ["pause:r4@5.5+5", "pause:r5@5.5+5", "pause:r6@5.5+5"]
    plan = FaultPlan.parse(specs, range(len(scenario.robots)))
    run = InprocRun(scenario, tmp_path, "shoal", specs)
    injector = FaultInjector(plan, NodeActuator(run), run.control)
    world = run.session.world
    closest_m, stood = math.inf, {}
    while run.session.finished is None:
        injector.poll(world.time_s, world.tick, run.claims)
        run.step()
        dropped = [r for r in world.robots.values() if not r.alive]
        for d in dropped:
            stood.setdefault(d.robot_id, (d.x_m, d.y_m))
            assert (d.x_m, d.y_m) == stood[d.robot_id]  # held still
            for rid in world.live_ids:
                r = world.robots[rid]
                closest_m = min(closest_m, math.hypot(r.x_m - d.x_m, r.y_m - d.y_m))
    run.close()
    assert sorted(stood) == [4, 5, 6]
    assert closest_m >= Physics().robot_collision_m
    header, ticks, end = load_run(tmp_path)
    revived = sorted(e["robot"] for r in ticks for e in r["ev"] if e["kind"] == "revive")
    assert revived == [4, 5, 6]  # the pause ended: each robot is live again
    m = compute_metrics(header, ticks, end)
    assert m["all_foraged"] and m["robot_collisions"] == 0 and m["obstacle_collisions"] == 0
    assert m["min_robot_separation_m"] >= Physics().robot_collision_m
    assert check_run(tmp_path) == []

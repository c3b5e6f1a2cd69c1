"""The ``tuned`` preset (docs/algorithms.md §9): each deviation on its own (agent/core/steering.py,
the SOM's nearest pilot), the preset's way to the robots (RobotConfig), and a processes run of
paper-4.2 with it that ``shoal check`` passes."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from agent.config import RobotConfig
from agent.core import steering
from agent.core.binn import ShuntingField, external_input
from agent.core.brain import ShoalBrain
from agent.core.params import PRESETS, BrainParams, FieldParams, SomParams, preset_overrides
from agent.core.percept import NeighbourPose, Observation, Role
from agent.core.som import som_partition, som_rng
from coordinator.runtime.configs import brain_params, robot_configs, with_preset
from simworld.scenario import load_scenario
from wire.physics import Physics

DT = 0.1
TUNED = BrainParams().with_overrides(PRESETS["tuned"])


def settled_field(n: int, source, blocked) -> np.ndarray:
    f = ShuntingField(FieldParams(), (n, n))
    f.step(external_input((n, n), [source], blocked, FieldParams().E), 400)
    return f.activity


def test_paper_preset_changes_nothing_and_tuned_changes_only_its_names():
    assert preset_overrides("paper") == {} and BrainParams().with_overrides(preset_overrides("paper")) == BrainParams()
    base, tuned = BrainParams().as_dict(), TUNED.as_dict()
    changed = {k for g in base for k in base[g] if base[g][k] != tuned[g][k]}
    assert changed == set(PRESETS["tuned"])
    defaults = BrainParams()
    assert (defaults.force.sight_cells, defaults.force.pilot_lead_m, defaults.force.full_speed_force,
            defaults.som.pilot_choice) == (0, 0.0, 0.0, "random")  # every deviation off by default
    with pytest.raises(KeyError, match="unknown preset"):
        preset_overrides("fast")


def test_preset_travels_in_the_robot_config_under_the_scenario_params():
    sc = load_scenario("paper-4.2")
    tuned = with_preset(sc, "tuned")
    assert brain_params(tuned) == TUNED and brain_params(with_preset(sc, "paper")) == BrainParams()
    cfg = robot_configs(tuned, "shoal", "lockstep")[3]
    again = RobotConfig.from_bytes(cfg.to_bytes())  # what the config queryable serves
    assert again.brain == TUNED and again.brain.force.sight_cells == PRESETS["tuned"]["sight_cells"]
    own = with_preset(dataclasses.replace(sc, params_overrides={"sight_cells": 3}), "tuned")
    assert brain_params(own).force.sight_cells == 3  # the scenario's own [params] win
    assert 'pilot_choice = "nearest"' in tuned.to_toml()


def test_ascent_chain_climbs_to_the_source_and_sight_cuts_its_corners():
    n = 41
    blocked = np.zeros((n, n), bool)
    act = settled_field(n, (35, 28), blocked)
    chain = steering.ascent_chain(act, (5, 5), 200)
    assert chain[-1] == (35, 28)
    assert all(max(abs(a[0] - b[0]), abs(a[1] - b[1])) == 1 for a, b in zip([(5, 5)] + chain, chain))
    assert steering.aim_index(act, (5, 5), blocked, (5.0, 5.0), 200) == (35, 28)  # open field: straight at it
    assert steering.aim_index(act, (5, 5), blocked, (5.0, 5.0), 1) == chain[0]  # one cell: eq. 12's neuron
    wall = blocked.copy()
    wall[20, 0:30] = True  # a wall with a way round above y = 30
    act = settled_field(n, (35, 5), wall)
    aim = steering.aim_index(act, (5, 5), wall, (5.0, 5.0), 200)
    assert aim is not None and aim != steering.ascent_chain(act, (5, 5), 1)[0]
    assert steering.in_sight(wall, (5.0, 5.0), aim) and not steering.in_sight(wall, (5.0, 5.0), (35, 5))


def test_in_sight_keeps_its_clearance_and_the_patch():
    blocked = np.zeros((11, 11), bool)
    blocked[5, 5] = True
    assert not steering.in_sight(blocked, (0.0, 5.0), (10.0, 5.0))
    assert not steering.in_sight(blocked, (0.0, 5.7), (10.0, 5.7))  # within 0.3 m of the cell's square
    assert steering.in_sight(blocked, (0.0, 6.0), (10.0, 6.0))
    assert not steering.in_sight(blocked, (0.0, 0.0), (12.0, 0.0))  # leaves the patch


def test_lead_drives_at_vmax_unless_a_mate_falls_behind_or_is_not_heard():
    lead, v19, vmax = steering.Lead(), 1.224, 1.4
    far = {1: (0.0, 20.0), 2: (3.0, 0.0)}
    assert lead.speed(v19, vmax, (0.0, 0.0), far, (1, 2), 15.0) == vmax  # first tick: nothing to fall behind
    assert lead.speed(v19, vmax, (0.0, 1.0), far, (1, 2), 15.0) == vmax  # the far one closes in
    assert lead.speed(v19, vmax, (0.0, -1.0), far, (1, 2), 15.0) == v19  # ... now it falls behind
    assert lead.speed(v19, vmax, (0.0, -1.0), {2: (3.0, 0.0)}, (1, 2), 15.0) == v19  # one not heard
    assert lead.speed(v19, vmax, (0.0, 0.0), {}, (), 15.0) == vmax  # no mates


def test_paced_speed_reaches_vmax_at_its_force_and_keeps_eq19_shape():
    assert steering.paced_speed(5.0, 1.4, 5.0) == pytest.approx(1.4)
    assert steering.paced_speed(50.0, 1.4, 5.0) == 1.4
    assert steering.paced_speed(2.5, 1.4, 5.0) == pytest.approx(1.4 * math.atan(2.5) / math.atan(5.0))
    assert steering.paced_speed(0.0, 1.4, 5.0) == 0.0


def test_som_nearest_pilot_is_the_member_nearest_its_target():
    robots = {i: (float(5 * i), float((7 * i) % 11)) for i in range(9)}
    targets = {0: (2.0, 30.0), 1: (60.0, 4.0)}
    g = som_partition(robots, targets, SomParams(pilot_choice="nearest"), 1.5, som_rng(1, 2))
    for t, pilot in g.pilot_of.items():
        members = g.members(t)
        assert pilot == min(members, key=lambda r: (math.dist(robots[r], targets[t]), r))
    same = som_partition(robots, targets, SomParams(pilot_choice="random"), 1.5, som_rng(1, 2))
    assert same.group_of == g.group_of  # the groups are the SOM's either way
    one = som_partition(robots, {0: (2.0, 30.0)}, SomParams(pilot_choice="nearest"), 1.5, som_rng(1, 2))
    assert one.pilot_of[0] == min(robots, key=lambda r: math.dist(robots[r], (2.0, 30.0)))


def _pilot_path(params: BrainParams, ticks: int = 150) -> list[tuple[float, float, float]]:
    brain = ShoalBrain(0, params, (60, 60), DT)
    x, y, th, out = 5.0, 5.0, 0.0, []
    role = Role(epoch=0, group=0, pilot_id=0, target_id=0, target_xy_m=(50.0, 23.0))
    for t in range(ticks):
        cmd = brain.step(Observation(t, x, y, th, np.zeros((0, 2), np.int64), (), (), role))
        th = cmd.heading_rad
        x, y = x + cmd.speed_mps * DT * math.cos(th), y + cmd.speed_mps * DT * math.sin(th)
        out.append((x, y, cmd.speed_mps))
    return out


def test_tuned_pilot_drives_straight_at_vmax_in_the_open_and_the_paper_one_zigzags():
    paper, tuned = _pilot_path(BrainParams()), _pilot_path(TUNED)
    line = np.array([45.0, 18.0]) / math.hypot(45.0, 18.0)

    def off_line(path):
        return max(abs((p[0] - 5.0) * line[1] - (p[1] - 5.0) * line[0]) for p in path)

    assert off_line(tuned) < 0.05 < 0.3 < off_line(paper)
    assert {round(p[2], 6) for p in tuned} == {1.4}  # alone: no mate lags
    assert {round(p[2], 6) for p in paper} == {round((2 / math.pi) * math.atan(5.0) * 1.4, 6)}  # eq. 19


def test_tuned_forager_keeps_pace_with_a_pilot_at_vmax():
    """A forager 6 m behind its pilot, which drives at V_max along x: paced, it keeps the gap
    (the paper's forager, at most 0.87 V_max, loses 0.18 m every second)."""
    gaps = {}
    for name, params in (("paper", BrainParams()), ("tuned", TUNED)):
        brain = ShoalBrain(1, params, (80, 20), DT)
        x, y, th, px = 4.0, 10.0, 0.0, 10.0
        for t in range(300):
            role = Role(epoch=0, group=0, pilot_id=0, target_id=0, target_xy_m=(79.0, 10.0), pilot_xy_m=(px, 10.0),
                        mates=(0,))
            obs = Observation(t, x, y, th, np.zeros((0, 2), np.int64), (), (NeighbourPose(0, px, 10.0, 0.0),), role)
            cmd = brain.step(obs)
            th = cmd.heading_rad
            x, y = x + cmd.speed_mps * DT * math.cos(th), y + cmd.speed_mps * DT * math.sin(th)
            px = min(px + 1.4 * DT, 78.0)
            if px >= 50.0:
                break
        gaps[name] = px - x
    assert gaps["tuned"] < 8.0 < gaps["paper"]


@pytest.mark.slow
def test_tuned_preset_on_robot_processes_forages_paper_4_2_and_passes_check(tmp_path):
    """The preset reaches robot processes in their RobotConfig, runs through the same gossip and
    nodes (processes == in-process, bit for bit), forages faster than the paper's reading with no
    collision, and ``shoal check`` passes."""
    from coordinator.check.invariants import check_run
    from coordinator.runtime.run import run_scenario
    from wire.ticklog import load_run

    sc = load_scenario("paper-4.2")
    _, procs = run_scenario(sc, "processes", "shoal", tmp_path / "procs", quiet=True, preset="tuned")
    _, inproc = run_scenario(sc, "inproc", "shoal", tmp_path / "inproc", quiet=True, preset="tuned")
    assert procs["trajectory_sha256"] == inproc["trajectory_sha256"]
    assert procs["trajectory_sha256"] != "52e18f4a10084c3b6f75d16e2334171f720efcb111e73d6434777ba15e74d87c"
    assert procs["all_foraged"] and procs["obstacle_collisions"] == 0 and procs["robot_collisions"] == 0
    assert procs["mission_time_s"] < 25.3  # the paper preset's mission time on paper-4.2
    assert check_run(tmp_path / "procs") == []
    header, _, _ = load_run(tmp_path / "procs")
    assert BrainParams.from_dict(header["brain"]) == TUNED
    assert Physics.from_dict(header["physics"]) == sc.physics()

"""Scenario files (simworld/scenario.py): built-ins, strict loading with clear errors, placement,
round trip."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

from coordinator.cli import main
from coordinator.runtime.configs import brain_params, load_run_scenario
from simworld.scenario import ScenarioError, builtin_names, load_scenario, load_scenario_text

PAPER = ["paper-4.1", "paper-4.2", "paper-4.3"]

GOOD = """\
name = "t"
seed = 3
[world]
size_m = [30, 20]
dt_s = 0.1
max_time_s = 50
[robots]
positions = [[2, 2], [4, 2]]
[[targets]]
position = [25, 15]
[[obstacles]]
rect = [10, 5, 12, 14]
"""


def write(tmp_path: Path, text: str, name: str = "bad.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def error_of(tmp_path: Path, text: str) -> str:
    path = write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_run_scenario(path)  # as `shoal run` loads it: physics and brain names checked
    msg = str(info.value)
    assert str(path) in msg, f"the message names the file: {msg}"
    return msg


# -- built-ins ---------------------------------------------------------------------------------


@pytest.mark.parametrize("name", PAPER)
def test_builtin_loads(name):
    s = load_scenario(name)
    assert s.name == name and s.source == f"builtin:{name}"
    assert (s.width_m, s.height_m) == (70, 70) and s.dt_s == 0.1
    assert len(s.robots) == 9 and s.robots[0] == (29.0, 25.0)
    assert s.obstacles[0].rect == (20, 30, 50, 31)


def test_builtin_contents_follow_the_paper():
    assert [(t.x_m, t.y_m) for t in load_scenario("paper-4.1").targets] == [(11.0, 49.0)]
    assert [(t.x_m, t.y_m) for t in load_scenario("paper-4.2").targets] == [(11.0, 41.0), (62.0, 41.0)]
    s43 = load_scenario("paper-4.3")
    assert s43.phases == 2
    assert [(t.x_m, t.y_m, t.phase) for t in s43.targets][-1] == (21.0, 61.0, 1)
    assert [(o.rect, o.phase) for o in s43.obstacles][-1] == ((32, 31, 33, 50), 1)


def test_shoal_scenarios_lists_the_paper_scenarios(capsys):
    assert set(PAPER) <= set(builtin_names())
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out
    for name in PAPER:
        assert name in out
    assert "robots   9" in out


def test_unknown_builtin_name_is_an_error():
    with pytest.raises(ScenarioError, match="paper-9.9.*not a built-in scenario"):
        load_scenario("paper-9.9")


def test_missing_file_is_an_error(tmp_path):
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario(tmp_path / "nope.toml")


def test_good_file_loads(tmp_path):
    s = load_scenario(write(tmp_path, GOOD, "good.toml"))
    assert s.source.endswith("good.toml")
    assert s.robots == ((2.0, 2.0), (4.0, 2.0)) and s.max_ticks == 500


# -- strict errors: file, key, expectation -----------------------------------------------------


@pytest.mark.parametrize("text, key", [
    (GOOD.replace('seed = 3', 'seed = 3\ncolour = "red"'), "'colour'"),
    (GOOD.replace("dt_s = 0.1", "dt_s = 0.1\nsize = 3"), "'world.size'"),
    (GOOD.replace("position = [25, 15]", "position = [25, 15]\nweight = 2"), "'targets[0].weight'"),
    (GOOD + "[params]\nAA = 3.0\n", "'params.AA'"),
])
def test_unknown_key_names_file_key_and_expectation(tmp_path, text, key):
    msg = error_of(tmp_path, text)
    assert "unknown key " + key in msg
    assert "expected" in msg


def test_unknown_key_lists_the_allowed_keys(tmp_path):
    msg = error_of(tmp_path, GOOD.replace("dt_s = 0.1", "dt = 0.1"))
    assert "'world.dt'" in msg and "dt_s" in msg and "max_time_s" in msg and "size_m" in msg


@pytest.mark.parametrize("text, key, expected", [
    (GOOD.replace("dt_s = 0.1", 'dt_s = "fast"'), "world.dt_s", "a finite number"),
    (GOOD.replace("seed = 3", "seed = 3.5"), "seed", "an integer"),
    (GOOD.replace("position = [25, 15]", "position = [25, 15, 1]"), "targets[0].position", "a list of 2 numbers"),
    (GOOD.replace("size_m = [30, 20]", 'size_m = [30, "20"]'), "world.size_m", "an integer"),
    (GOOD.replace("dt_s = 0.1", "dt_s = -0.1"), "world.dt_s", "a number > 0"),
    (GOOD + "[params]\nA = \"big\"\n", "params.A", "expected float, got str"),
    (GOOD + "[params]\npatch_radius_cells = 2.5\n", "params.patch_radius_cells", "expected int, got float"),
])
def test_wrong_type_names_file_key_and_expectation(tmp_path, text, key, expected):
    msg = error_of(tmp_path, text)
    assert f"key '{key}'" in msg and expected in msg


@pytest.mark.parametrize("text, key", [
    (GOOD.replace('name = "t"\n', ""), "name"),
    (GOOD.replace("size_m = [30, 20]\n", ""), "world.size_m"),
    (GOOD.replace("position = [25, 15]\n", "phase = 0\n"), "targets[0].position"),
    (GOOD.split("[[targets]]")[0], "targets"),
])
def test_missing_required_key(tmp_path, text, key):
    msg = error_of(tmp_path, text)
    assert f"key '{key}'" in msg and "required" in msg


def test_both_rect_and_disc_is_an_error(tmp_path):
    msg = error_of(tmp_path, GOOD.replace("rect = [10, 5, 12, 14]", "rect = [10, 5, 12, 14]\ndisc = [5, 5, 4]"))
    assert "key 'obstacles[0]'" in msg and "exactly one of 'rect' or 'disc'" in msg


def test_neither_rect_nor_disc_is_an_error(tmp_path):
    msg = error_of(tmp_path, GOOD.replace("rect = [10, 5, 12, 14]", "phase = 0"))
    assert "exactly one of 'rect' or 'disc'" in msg


def test_target_outside_world(tmp_path):
    msg = error_of(tmp_path, GOOD.replace("position = [25, 15]", "position = [30, 15]"))
    assert "key 'targets[0].position'" in msg and "a point inside the world [0, 29] x [0, 19]" in msg


def test_robot_inside_obstacle(tmp_path):
    msg = error_of(tmp_path, GOOD.replace("[4, 2]", "[11, 9]"))
    assert "key 'robots.positions[1]'" in msg and "outside every phase-0 obstacle" in msg


def test_robot_may_start_where_a_later_obstacle_appears(tmp_path):
    text = GOOD.replace("[4, 2]", "[11, 9]").replace("rect = [10, 5, 12, 14]", "rect = [10, 5, 12, 14]\nphase = 1")
    text += "[[targets]]\nposition = [1, 18]\nphase = 1\n"
    s = load_scenario(write(tmp_path, text))
    assert s.robots[1] == (11.0, 9.0) and s.phases == 2


def test_phase_without_target_is_an_error(tmp_path):
    msg = error_of(tmp_path, GOOD.replace("position = [25, 15]", "position = [25, 15]\nphase = 1"))
    assert "key 'targets'" in msg and "phase 0 has none" in msg


def test_not_toml(tmp_path):
    msg = error_of(tmp_path, GOOD + "[[[")
    assert "not valid TOML" in msg


# -- count + region placement -----------------------------------------------------------------

REGION = GOOD.replace("positions = [[2, 2], [4, 2]]", "count = 12\nregion = [0, 0, 9, 19]")


def test_region_placement_is_deterministic_per_seed(tmp_path):
    a = load_scenario_text(REGION, "a")
    b = load_scenario_text(REGION, "b")
    c = load_scenario_text(REGION.replace("seed = 3", "seed = 4"), "c")
    assert a.robots == b.robots
    assert a.robots != c.robots
    assert len(a.robots) == 12
    for i, (x, y) in enumerate(a.robots):
        assert 0 <= x <= 9 and 0 <= y <= 19
        for (x2, y2) in a.robots[i + 1:]:
            assert (x - x2) ** 2 + (y - y2) ** 2 >= 1.0


def test_region_placement_avoids_obstacles(tmp_path):
    text = REGION.replace("region = [0, 0, 9, 19]", "region = [8, 3, 14, 16]").replace("count = 12", "count = 20")
    s = load_scenario_text(text, "x")
    mask = s.obstacle_mask(0)
    assert not any(mask[int(round(x)), int(round(y))] for x, y in s.robots)


def test_region_without_room_is_an_error(tmp_path):
    text = REGION.replace("count = 12", "count = 30").replace("region = [0, 0, 9, 19]", "region = [0, 0, 2, 2]")
    msg = error_of(tmp_path, text)
    assert "key 'robots.region'" in msg and "room for 30 robots" in msg


def test_positions_and_count_together_is_an_error(tmp_path):
    msg = error_of(tmp_path, GOOD.replace("positions = [[2, 2], [4, 2]]", "positions = [[2, 2]]\ncount = 3"))
    assert "key 'robots'" in msg and "not both" in msg


# -- round trip --------------------------------------------------------------------------------


@pytest.mark.parametrize("name", PAPER)
def test_to_toml_round_trips_builtins(name):
    s = load_scenario(name)
    again = load_scenario_text(s.to_toml(), "again")
    assert dataclasses.replace(again, source=s.source) == s


def test_to_toml_round_trips_everything(tmp_path):
    text = REGION.replace("rect = [10, 5, 12, 14]", "disc = [20.5, 5.0, 6.25]\nphase = 1")
    text = text.replace("position = [25, 15]", "position = [25.5, 15.25]\ndelay_s = 2.5")
    text += "[[targets]]\nposition = [1, 18]\nphase = 1\ndelay_s = 1.0\n"
    text += '[params]\nA = 10\nmu = 0.5\npilot_choice = "first_locked"\npatch_radius_cells = 12\n'
    s = load_scenario_text(text, "orig")
    again = load_scenario_text(s.to_toml(), "again")
    assert dataclasses.replace(again, source="orig") == s
    assert brain_params(again).field.A == 10.0 and brain_params(again).field.patch_radius_cells == 12
    assert brain_params(again).som.pilot_choice == "first_locked"
    assert again.to_toml() == s.to_toml()


def test_to_toml_round_trips_a_bool_override():
    s = load_scenario_text(GOOD + "[params]\nrobot_guard = false\n", "orig")
    again = load_scenario_text(s.to_toml(), "again")
    assert brain_params(again).force.robot_guard is False


def test_too_many_targets_fail_with_the_limit():
    """Every beacon carries one gossip heartbeat per pilot: the target count is bounded."""
    text = ('name = "many"\n[world]\nsize_m = [50, 50]\n[robots]\ncount = 3\nregion = [1, 1, 10, 10]\n'
            + "[[targets]]\nposition = [20, 20]\n" * 256)
    with pytest.raises(ScenarioError, match=r"many.toml: key 'targets': expected at most 255 targets"):
        load_scenario_text(text, "many.toml")


# -- the start must be a state the world can run from (issue #13) ------------------------------


@pytest.mark.parametrize("positions, pair", [("[[2, 2], [4, 2], [2, 2]]", "robots.positions[0] and [2]"),
                                             ("[[2, 2], [4, 2], [4.3, 2.2]]", "robots.positions[1] and [2]")])
def test_robots_closer_than_the_collision_distance_at_start(tmp_path, positions, pair):
    msg = error_of(tmp_path, GOOD.replace("[[2, 2], [4, 2]]", positions))
    assert f"key '{pair}'" in msg and "at least robot_collision_m = 0.5 m apart" in msg


def test_collision_distance_is_the_scenarios_own(tmp_path):
    text = GOOD.replace("[[2, 2], [4, 2]]", "[[2, 2], [3, 2]]")
    assert load_run_scenario(write(tmp_path, text, "ok.toml")).robots == ((2.0, 2.0), (3.0, 2.0))
    msg = error_of(tmp_path, text + "[params]\nrobot_collision_m = 1.2\n")
    assert "robot_collision_m = 1.2 m" in msg


def test_target_inside_an_obstacle(tmp_path):
    msg = error_of(tmp_path, GOOD.replace("position = [25, 15]", "position = [11, 9]"))
    assert "key 'targets[0].position'" in msg and "outside every obstacle of phases 0..0" in msg
    later = GOOD + "[[targets]]\nposition = [28, 2]\nphase = 1\n[[obstacles]]\nrect = [27, 1, 29, 3]\nphase = 1\n"
    msg = error_of(tmp_path, later)
    assert "key 'targets[1].position'" in msg and "phases 0..1" in msg
    # a phase-0 target may lie where a later obstacle appears (it is foraged before)
    ok = GOOD + "[[targets]]\nposition = [28, 2]\nphase = 1\n[[obstacles]]\nrect = [24, 14, 26, 16]\nphase = 1\n"
    assert len(load_run_scenario(write(tmp_path, ok, "ok.toml")).targets) == 2


def test_robot_on_its_target(tmp_path):
    msg = error_of(tmp_path, GOOD.replace("position = [25, 15]", "position = [4.5, 3]"))
    assert "key 'targets[0].position'" in msg and "farther than capture_radius_m = 1.5 m" in msg
    assert "robot 1 is 1.12 m away" in msg
    delayed = GOOD.replace("position = [25, 15]", "position = [4.5, 3]\ndelay_s = 5")
    assert load_run_scenario(write(tmp_path, delayed, "ok.toml")).targets[0].delay_s == 5.0


def test_count_placement_keeps_clear_of_the_targets():
    text = REGION.replace("position = [25, 15]", "position = [5, 10]").replace("count = 12", "count = 60")
    s = load_scenario_text(text, "x")
    assert min(math.hypot(x - 5, y - 10) for x, y in s.robots) > 1.5


@pytest.mark.parametrize("override, key, expected", [
    ("mu = nan", "params.mu", "expected a finite number in (0, 10000], got nan"),
    ("A = inf", "params.A", "a finite number in (0, 10000], got inf"),
    ("V_max_mps = -inf", "params.V_max_mps", "got -inf"),
    ("patch_radius_cells = 100000", "params.patch_radius_cells", "an integer in [2, 200], got 100000"),
    ("comm_radius_m = 0", "params.comm_radius_m", "in (0, 10000], got 0.0"),
    ("alpha_A0 = 1.5", "params.alpha_A0", "in [0, 1], got 1.5"),
    ("silence_ticks = 0", "params.silence_ticks", "an integer in [1, 10000], got 0"),
    ('pilot_choice = "best"', "params.pilot_choice", "one of 'random', 'first_locked', 'nearest', got 'best'"),
])
def test_parameters_outside_their_range(tmp_path, override, key, expected):
    msg = error_of(tmp_path, GOOD + f"[params]\n{override}\n")
    assert f"key '{key}': " in msg and expected in msg


def test_every_parameter_declares_its_range_and_every_default_is_in_it():
    from agent.core.params import BrainParams
    from wire import strict_config
    from wire.physics import Physics

    groups = [Physics, *(f.default_factory for f in dataclasses.fields(BrainParams))]
    for cls in groups:
        types = strict_config.field_types(cls)
        for name, rng in strict_config.field_ranges(cls).items():
            assert rng is not None or types[name] is bool, f"{cls.__name__}.{name} declares no range"
        strict_config.check_fields(cls())


def test_a_huge_region_count_fails_at_once(tmp_path):
    import time

    text = REGION.replace("count = 12", "count = 1000")  # a 9 x 19 m region
    t0 = time.process_time()
    msg = error_of(tmp_path, text)
    assert time.process_time() - t0 < 1.0
    assert "key 'robots.region'" in msg and "room for 1000 robots" in msg and "holds at most" in msg


def test_a_dense_but_possible_count_still_places(tmp_path):
    text = REGION.replace("count = 12", "count = 80")
    assert len(load_scenario_text(text, "x").robots) == 80


# -- files and names ---------------------------------------------------------------------------


def test_a_non_utf8_file_names_the_file(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes(GOOD.replace('name = "t"', 'name = "t" # caf\xe9').encode("latin-1"))
    with pytest.raises(ScenarioError) as info:
        load_run_scenario(path)
    assert str(path) in str(info.value) and "not UTF-8" in str(info.value) and "line 1" in str(info.value)


def test_a_directory_is_not_a_scenario(tmp_path):
    with pytest.raises(ScenarioError, match=f"{tmp_path}: is a directory"):
        load_run_scenario(tmp_path)
    with pytest.raises(ScenarioError, match="is a directory"):
        load_run_scenario(str(tmp_path) + "/")


def test_a_path_is_a_file_and_a_bare_name_a_builtin(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    write(tmp_path, GOOD.replace('name = "t"', 'name = "local"'), "paper-4.1")
    notes = []
    assert load_scenario("./paper-4.1").name == "local"
    assert load_scenario(Path("paper-4.1")).name == "local"
    assert load_scenario("paper-4.1", on_clash=notes.append).name == "paper-4.1"
    assert len(notes) == 1 and "./paper-4.1" in notes[0] and "not used" in notes[0]
    write(tmp_path, GOOD, "mine")
    with pytest.raises(ScenarioError, match="mine: not a built-in scenario .*write ./mine"):
        load_scenario("mine")
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario("paper-4.1.toml")  # .toml: a file, never the built-in

"""The ``shoal`` command line (coordinator/cli.py): run, check, plot field, errors; the tick log's
crash tolerance; the invariant checker on tampered logs; the field reconstruction."""

from __future__ import annotations

import contextlib
import io
import json
import shutil
from pathlib import Path

import pytest

from coordinator.check.invariants import agreement_bound_ticks, check_run
from coordinator.cli import main
from coordinator.report.field_plot import plot_run_field, plot_run_fields, run_fields
from coordinator.report.metrics import compute_metrics
from wire.ticklog import TickLogWriter, TrajectoryHash, load_run, read_ticklog

METRIC_KEYS = {"scenario", "seed", "method", "runtime", "robots", "all_foraged", "mission_time_s",
               "mean_travel_m", "mean_arrival_time_s", "captures", "obstacle_collisions", "robot_collisions",
               "min_robot_separation_m", "groups", "trajectory_sha256"}
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    """``shoal run paper-4.1 --runtime inproc --out DIR --quiet``: (exit code, stdout, stderr, DIR)."""
    out = tmp_path_factory.mktemp("cli") / "run"
    o, e = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(o), contextlib.redirect_stderr(e):
        code = main(["run", "paper-4.1", "--runtime", "inproc", "--out", str(out), "--quiet"])
    return code, o.getvalue(), e.getvalue(), out


def copy_run(src: Path, dst: Path, edit=None) -> Path:
    """A copy of a run directory whose tick log is rewritten through ``edit(record) -> record``
    (a whole log: the end record's trajectory hash is the edited poses')."""
    shutil.copytree(src, dst)
    if edit is not None:
        records = list(read_ticklog(src / "ticks.log"))
        (dst / "ticks.log").unlink()
        traj = TrajectoryHash()
        with TickLogWriter(dst / "ticks.log") as w:
            for rec in records:
                rec = edit(rec)
                if rec["k"] == "tick":
                    traj.add_tick(rec["t"], rec["poses"])
                elif rec["k"] == "end":
                    rec["trajectory_sha256"] = traj.hexdigest()
                w.write(rec)
    return dst


# -- shoal run ---------------------------------------------------------------------------------


def test_run_exits_0_and_prints_the_run_dir_and_a_summary(cli_run):
    code, out, _err, run_dir = cli_run
    assert code == 0
    lines = out.strip().splitlines()
    assert lines[0] == str(run_dir)
    assert lines[1].startswith("paper-4.1 [shoal/inproc]: all foraged in ")
    assert "collisions obstacle 0 robot 0" in lines[1] and "end: foraged" in lines[1]


def test_run_writes_the_run_directory(cli_run):
    _, _, _, run_dir = cli_run
    for name in ("scenario.toml", "ticks.log", "metrics.json", "trajectories.png", "run.json"):
        assert (run_dir / name).is_file(), name
    assert (run_dir / "trajectories.png").read_bytes().startswith(PNG)
    m = json.loads((run_dir / "metrics.json").read_text())
    assert METRIC_KEYS <= set(m)
    assert m["scenario"] == "paper-4.1" and m["seed"] == 7 and m["method"] == "shoal"
    assert m["runtime"] == "inproc" and m["robots"] == 9 and m["all_foraged"] is True
    assert m["captures"][0]["target"] == 0 and m["mission_time_s"] == m["captures"][0]["time_s"]
    assert len(m["trajectory_sha256"]) == 64
    recomputed = json.loads(json.dumps(compute_metrics(*load_run(run_dir))))
    assert m == recomputed | {"faults": m["faults"]}  # metrics.json is computed from the log
    assert 'name = "paper-4.1"' in (run_dir / "scenario.toml").read_text()


def test_bad_scenario_path_exits_2_with_the_error_on_stderr(tmp_path, capsys):
    code = main(["run", str(tmp_path / "nope.toml"), "--runtime", "inproc", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and "shoal: error:" in err and "nope.toml" in err
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "b"\n[world]\nsize_m = [10, 10]\nspeed = 3\n[robots]\npositions = [[1, 1]]\n'
                   '[[targets]]\nposition = [5, 5]\n')
    assert main(["run", str(bad), "--runtime", "inproc", "--out", str(tmp_path / "o2")]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "'world.speed'" in err


@pytest.mark.parametrize("spec, says", [("explode:r1@3", "expected KIND:TARGET@T"),
                                         ("kill:r3@5+3", "a kill has no duration"),
                                         ("kill:r99@1", "robot 99 does not exist")])
def test_bad_fault_spec_exits_2_before_anything_runs(tmp_path, capsys, spec, says):
    code = main(["run", "paper-4.1", "--runtime", "inproc", "--out", str(tmp_path / "o"), "--fault", spec])
    assert code == 2 and says in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


# -- shoal check -------------------------------------------------------------------------------


def test_check_exits_0_on_the_run(cli_run, capsys):
    assert main(["check", str(cli_run[3])]) == 0
    assert "all invariants hold" in capsys.readouterr().out


def test_agreement_bound():
    assert agreement_bound_ticks(1, 3, 10) == 13
    assert agreement_bound_ticks(4, 3, 10) == 19
    assert agreement_bound_ticks(0, 3, 2) == 4


def test_check_finds_a_second_pilot(cli_run, tmp_path, capsys):
    def edit(rec):
        if rec["k"] == "tick" and 100 <= rec["t"] <= 104:
            for c in rec["cmds"]:
                if not c[5]:
                    c[5] = True
                    break
        return rec

    bad = copy_run(cli_run[3], tmp_path / "two-pilots", edit)
    violations = check_run(bad)
    assert len(violations) == 1, violations
    v = violations[0]
    assert v.startswith("[one pilot] tick 100:") and "group 0" in v
    assert main(["check", str(bad)]) == 1
    assert "1 violation(s)" in capsys.readouterr().out


def test_check_finds_an_obeyed_older_epoch(cli_run, tmp_path):
    def edit(rec):
        if rec["k"] == "tick" and 200 <= rec["t"] <= 201:
            c = rec["cmds"][2]
            c[3], c[7] = 1 << 16, 0  # reports epoch 1 but obeyed a sighting of epoch 0
        return rec

    violations = check_run(copy_run(cli_run[3], tmp_path / "fence", edit))
    fencing = [v for v in violations if v.startswith("[epoch fencing]")]
    assert len(fencing) == 1 and "ticks 200..201" in fencing[0] and "r2" in fencing[0]


def test_check_finds_a_lasting_disagreement_but_not_a_short_one(cli_run, tmp_path):
    def lasting(rec):
        if rec["k"] == "tick" and 150 <= rec["t"] < 170:
            rec["cmds"][4][3], rec["cmds"][4][7] = 1 << 16, -1
        return rec

    violations = check_run(copy_run(cli_run[3], tmp_path / "lasting", lasting))
    assert len(violations) == 1
    assert violations[0].startswith("[agreement] ticks 150..169 (20 ticks):")
    assert "r4" in violations[0] and "hop diameter 1" in violations[0]



@pytest.mark.parametrize("last_switch, ok", [(53, True), (54, False)])
def test_check_allows_a_new_epoch_to_spread_within_the_bound(cli_run, tmp_path, last_switch, ok):
    """r8 dies at tick 40 (t0); with hop diameter 1, silence 3 and beat silence 10 the bound is 13
    ticks, so every survivor must report the new epoch from tick 53 on."""
    def kill_r8(rec):
        if rec["k"] == "tick" and rec["t"] >= 40:
            if rec["t"] == 40:
                rec["ev"].append({"kind": "fault", "t": 40, "s": 4.0, "fault_kind": "kill", "target": "r8",
                                  "at_s": 4.0, "robots": [8], "spec": "kill:r8@4"})
            rec["poses"] = [p for p in rec["poses"] if p[0] != 8]
            rec["cmds"] = [c for c in rec["cmds"] if c[0] != 8]
            for c in rec["cmds"]:
                if rec["t"] >= (last_switch if c[0] == 0 else 43 + c[0] % 3):
                    c[3] = c[7] = 1 << 16
        return rec

    violations = check_run(copy_run(cli_run[3], tmp_path / "spread", kill_r8))
    if ok:
        assert violations == []
    else:
        assert len(violations) == 1 and violations[0].startswith("[agreement] tick 53:")
        assert "since tick 40" in violations[0] and "by r0;" in violations[0]


def test_check_replays_partitions(cli_run, tmp_path):
    """Two sides on different epochs are fine while a partition separates them, not once healed."""
    def split(rec, heal_at):
        if rec["k"] != "tick":
            return rec
        if rec["t"] == 50:
            rec["ev"].append({"kind": "fault", "t": 50, "s": 5.0, "fault_kind": "partition", "target": "x<36",
                              "at_s": 5.0, "duration_s": 10.0, "robots": [], "spec": "partition:x<36@5+10"})
        if rec["t"] == heal_at:
            rec["ev"].append({"kind": "fault_end", "t": heal_at, "fault_kind": "partition", "target": "x<36",
                              "robots": [], "spec": "partition:x<36@5+10"})
        if 55 <= rec["t"] < 100:
            xs = {p[0]: p[1] for p in rec["poses"]}
            for c in rec["cmds"]:
                c[3] = c[7] = (1 << 16) | (0 if xs[c[0]] < 36 else 2)
        return rec

    header, ticks, _ = load_run(cli_run[3])
    for r in ticks:
        if 55 <= r["t"] < 100:
            assert {p[1] < 36 for p in r["poses"]} == {True, False}, "robots on both sides"
    assert check_run(copy_run(cli_run[3], tmp_path / "held", lambda r: split(r, 100))) == []
    healed = check_run(copy_run(cli_run[3], tmp_path / "healed", lambda r: split(r, 60)))
    assert healed and all(v.startswith("[agreement]") for v in healed)
    assert "stable since tick 60" in healed[0]


# -- shoal plot field --------------------------------------------------------------------------


def test_plot_field_writes_a_png(cli_run, capsys):
    run_dir = cli_run[3]
    assert main(["plot", "field", str(run_dir), "--robot", "0", "--tick", "50"]) == 0
    printed = Path(capsys.readouterr().out.strip())
    assert printed.is_file() and printed.read_bytes().startswith(PNG)
    assert printed.parent == run_dir and printed.name.startswith("field-r0-t50-")


def test_plot_fields_forager_and_pilot(cli_run, tmp_path):
    run_dir = cli_run[3]
    m = json.loads((run_dir / "metrics.json").read_text())
    pilot = m["groups"][0]["pilots"][0]
    forager = next(r for r in range(9) if r != pilot)
    paths = plot_run_fields(run_dir, forager, 30, tmp_path / "f")
    assert [p.name for p in paths] == [f"field-r{forager}-t30-attraction.png", f"field-r{forager}-t30-repulsion.png"]
    one = plot_run_field(run_dir, pilot, 30, tmp_path / "pilot.png")
    assert one == tmp_path / "pilot.png" and one.read_bytes().startswith(PNG)
    assert list(tmp_path.glob("pilot*")) == [one]  # a pilot has the target field only


def test_field_reconstructs_the_obstacle_memory(cli_run):
    """Wall cells sensed up to tick T read the obstacle activity -DE/(A+E); the others do not."""
    run_dir = cli_run[3]
    header, ticks, _ = load_run(run_dir)
    robot, T = 0, 60  # robot 0 starts 5 m below the wall y = 30..31
    fields, title = run_fields(header, ticks, robot, T)
    assert f"r{robot} tick {T}" in title
    R = header["physics"]["sensing_radius_m"]
    poses = [(p[1], p[2]) for r in ticks if r["t"] <= T for p in r["poses"] if p[0] == robot]
    for name, (act, (x0, y0)) in fields.items():
        sensed = unsensed = 0
        for x in range(20, 51):
            for y in (30, 31):
                i, j = x - x0, y - y0
                if not (0 <= i < act.shape[0] and 0 <= j < act.shape[1]):
                    continue
                if any((x - px) ** 2 + (y - py) ** 2 <= R * R for px, py in poses):
                    assert act[i, j] < -0.5, (name, x, y)
                    sensed += 1
                else:
                    assert act[i, j] > -0.1, (name, x, y)
                    unsensed += 1
        assert sensed and unsensed, name
        assert act.max() > 0


def test_plot_field_errors(cli_run):
    run_dir = cli_run[3]
    with pytest.raises(ValueError, match="robot 99 is not in this run"):
        plot_run_field(run_dir, 99, 10, None)
    with pytest.raises(ValueError, match="tick 99999 is not in the log"):
        plot_run_field(run_dir, 0, 99999, None)
    with pytest.raises(ValueError, match="no group at tick 0"):
        plot_run_field(run_dir, 0, 0, None)


# -- the tick log survives a crash of its writer -----------------------------------------------


def test_truncated_tick_log_still_loads(cli_run, tmp_path):
    """A crash while a frame is being written loses that frame only: the end record, or the end
    record and the last tick."""
    run_dir = cli_run[3]
    data = (run_dir / "ticks.log").read_bytes()
    header, ticks, end = load_run(run_dir)
    assert end is not None and end["reason"] == "foraged"
    frames, pos = [], 0
    while pos < len(data):
        n = int.from_bytes(data[pos:pos + 4], "little")
        frames.append(4 + n)
        pos += 4 + n
    end_len, last_tick_len = frames[-1], frames[-2]
    for cut in (1, 3, end_len - 2, end_len, end_len + 1, end_len + 5, end_len + last_tick_len - 1):
        d = tmp_path / f"cut{cut}"
        d.mkdir()
        (d / "ticks.log").write_bytes(data[:-cut])
        h2, t2, e2 = load_run(d)
        assert h2 == header and e2 is None
        assert len(t2) == (len(ticks) if cut <= end_len else len(ticks) - 1)
        assert t2 == ticks[: len(t2)]
        m = compute_metrics(h2, t2, e2)
        assert m["end_reason"] == "crashed" and m["ticks"] == t2[-1]["t"]
    # a cut log loads (metrics say "crashed"), and `shoal check` says it is damaged
    assert main(["check", str(d)]) == 1


# -- shoal bench params ------------------------------------------------------------------------


def test_bench_params_shows_the_papers_trail_and_saturation(tmp_path, capsys):
    assert main(["bench", "params", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "(c) A = 0.2" in out and "saturated" in out
    assert (tmp_path / "params.png").read_bytes().startswith(PNG)
    rows = {r["case"]: r for r in json.loads((tmp_path / "params.json").read_text())["cases"]}
    assert len(rows) == 7
    reading = {k.split(")")[0] + ")": r["reading"] for k, r in rows.items() if k.startswith("(")}
    assert reading == {"(a)": "trail", "(b)": "local", "(c)": "saturated", "(d)": "local",
                       "(e)": "saturated", "(f)": "saturated"}
    default = rows["default A = 15, μ = 1"]
    assert rows["(a) A = 10"]["trail_rel"] > 3 * default["trail_rel"] > 3 * rows["(b) A = 50"]["trail_rel"]
    assert rows["(f) μ = 10"]["saturation"] > 0.9 and rows["(c) A = 0.2"]["saturation"] > 0.9
    assert rows["(d) μ = 0.1"]["saturation"] < 0.01


def test_a_split_soon_after_a_grouping_gets_the_protocol_waits():
    """A robot waits up to 2·hops after an assignment for a new source's first beat: a split
    within that long of the previous grouping may be noticed 2·D(previous) later."""
    from coordinator.check.invariants import _Episode, _protocol_waits

    before = {frozenset(range(10)): _Episode(t0=0, diameter=9)}  # a chain: bound 29, + 18 of grace
    alive = frozenset(range(10))
    # a split also gets D (9): the robots behind the break wait their hops to the stopped source
    assert _protocol_waits(20, frozenset({7, 8, 9}), before, 3, 10, alive) == 9 + 18
    assert _protocol_waits(46, frozenset({7, 8, 9}), before, 3, 10, alive) == 9 + 18
    assert _protocol_waits(47, frozenset({7, 8, 9}), before, 3, 10, alive) == 9
    assert _protocol_waits(47, frozenset(range(9)), before, 3, 10, frozenset(range(9))) == 0  # r9 died
    assert _protocol_waits(20, frozenset({11, 12}), before, 3, 10, alive) == 0  # not its robots
    assert _protocol_waits(47, frozenset(range(12)), before, 3, 10, alive) == 0  # a merge: no beat wait

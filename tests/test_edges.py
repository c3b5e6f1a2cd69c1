"""Nothing lost at the edges (issue #13): run directories that are never clobbered, a run that
fails before its first tick leaves nothing, an interrupted run still reports, ``shoal report``,
clear errors (exit 2, one line, no traceback) for every bad input, exit codes, help and version,
faults that did nothing are said so, overlapping partitions compose, simworld ends the run when
it loses the coordinator, and the router fails when it cannot listen.

Subprocess-level where exit codes and tracebacks matter (``run_shoal``), in-process otherwise.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import zlib
from pathlib import Path

import pytest

from coordinator.cli import build_parser, main
from coordinator.runtime.configs import PROCESSES_MAX_ROBOTS, load_run_scenario
from simworld.scenario import ScenarioError, load_scenario
from wire.logcheck import scan_ticklog
from wire.ticklog import TickRecord, read_ticklog
from wire.lifecycle import process_running

REPO = Path(__file__).resolve().parents[1]


def run_shoal(*argv: str, cwd: Path | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    """``python -m coordinator ARGV`` in a child process (this source tree first on the path)."""
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "coordinator", *argv], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=timeout)


def shoal(*argv: str) -> tuple[int, str, str]:
    """``main(argv)`` in this process: (exit code, stdout, stderr)."""
    o, e = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(o), contextlib.redirect_stderr(e):
        try:
            code = main(list(argv))
        except SystemExit as exc:  # argparse
            code = exc.code
    return code, o.getvalue(), e.getvalue()


def user_error(res, *says: str) -> None:
    """Exit 2, one ``shoal: error:``-style line naming what is wrong, no traceback."""
    out = res.stdout + res.stderr
    assert res.returncode == 2, out
    assert "Traceback" not in out, out
    for s in says:
        assert s in res.stderr, (s, res.stderr)


SHORT = """\
name = "short"
seed = 3
[world]
size_m = [40, 40]
max_time_s = {max_time}
[robots]
positions = [[5, 5], [8, 5], [5, 8]]
[[targets]]
position = [30, 30]
"""


@pytest.fixture
def short(tmp_path) -> Path:
    """A 3-robot scenario file that runs 2 s in-process."""
    p = tmp_path / "short.toml"
    p.write_text(SHORT.format(max_time=2))
    return p


@pytest.fixture(scope="module")
def done_run(tmp_path_factory) -> Path:
    """A whole in-process run of paper-4.2, by the CLI."""
    out = tmp_path_factory.mktemp("done") / "run"
    code, _o, err = shoal("run", "paper-4.2", "--runtime", "inproc", "--out", str(out), "--quiet")
    assert code == 0, err
    return out


# -- run directories ---------------------------------------------------------------------------


def test_a_run_never_writes_into_another_runs_directory(tmp_path, short):
    out = tmp_path / "X"
    assert shoal("run", str(short), "--runtime", "inproc", "--out", str(out), "--quiet")[0] == 0
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    code, _o, err = shoal("run", "paper-4.1", "--runtime", "inproc", "--seed", "5", "--out", str(out), "--quiet")
    assert code == 2 and f"--out {out}: exists and is not empty" in err and "--force" in err
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before  # untouched
    assert shoal("check", str(out))[0] == 0


def test_force_replaces_the_old_run_once_the_new_one_has_started(tmp_path, short):
    out = tmp_path / "X"
    assert shoal("run", str(short), "--runtime", "inproc", "--out", str(out), "--quiet")[0] == 0
    (out / "stray.txt").write_text("from before")
    code, _o, err = shoal("run", str(short), "--runtime", "inproc", "--seed", "9", "--out", str(out), "--quiet",
                          "--force")
    assert code == 0, err
    assert not (out / "stray.txt").exists()
    assert json.loads((out / "metrics.json").read_text())["seed"] == 9
    assert {r["seed"] for r in read_ticklog(out / "ticks.log") if r["k"] == "header"} == {9}  # one run only
    assert sorted(p.name for p in tmp_path.iterdir()) == ["X", "short.toml"]  # no leftover of the old one


def test_an_empty_out_directory_is_fine(tmp_path, short):
    (tmp_path / "empty").mkdir()
    assert shoal("run", str(short), "--runtime", "inproc", "--out", str(tmp_path / "empty"), "--quiet")[0] == 0
    assert (tmp_path / "empty" / "metrics.json").is_file()


def _failing_runtime(monkeypatch, exc):
    import coordinator.runtime.inproc as inproc

    def boom(*a, **k):
        raise exc

    monkeypatch.setattr(inproc, "run_inproc", boom)


def test_a_run_that_fails_before_its_first_tick_leaves_no_directory(tmp_path, short, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    _failing_runtime(monkeypatch, RuntimeError("boom"))
    assert main(["run", str(short), "--runtime", "inproc", "--quiet"]) == 70  # a bug: traceback, report line
    err = capsys.readouterr().err
    assert "Traceback" in err and "RuntimeError: boom" in err and "this is a bug in shoal" in err
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())
    assert main(["run", str(short), "--runtime", "inproc", "--out", str(tmp_path / "o"), "--quiet"]) == 70
    assert not (tmp_path / "o").exists()


def test_force_puts_the_old_run_back_when_the_new_one_fails_to_start(tmp_path, short, monkeypatch):
    out = tmp_path / "X"
    assert shoal("run", str(short), "--runtime", "inproc", "--out", str(out), "--quiet")[0] == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    _failing_runtime(monkeypatch, KeyboardInterrupt())
    assert shoal("run", str(short), "--runtime", "inproc", "--out", str(out), "--quiet", "--force")[0] == 130
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["X", "short.toml"]


def test_arguments_are_validated_before_anything_is_created(tmp_path, short):
    out = tmp_path / "o"
    for argv, says in [(["--seed", "-1"], "argument --seed: expected an integer in [0, 2^62], got -1"),
                       (["--seed", "18446744073709551616"], "argument --seed"),
                       (["--seed", "x"], "argument --seed"),
                       (["--fault", "kill:r1@1.2.3"], "--fault 'kill:r1@1.2.3': the time T '1.2.3' is not a number"),
                       (["--fault", "kill:r9@1"], "robot 9 does not exist"),
                       (["--clock", "realtime"], "--clock realtime needs --runtime processes"),
                       (["--view"], "--view needs --runtime processes"),
                       (["--tls"], "--tls needs --runtime processes")]:
        res = run_shoal("run", str(short), "--runtime", "inproc", "--out", str(out), *argv)
        user_error(res, says)
        assert not out.exists(), argv


def test_out_that_cannot_be_a_run_directory(tmp_path, short):
    afile = tmp_path / "afile"
    afile.write_text("x")
    user_error(run_shoal("run", str(short), "--runtime", "inproc", "--out", str(afile)),
               f"--out {afile}: exists and is not a directory")
    user_error(run_shoal("run", str(short), "--runtime", "inproc", "--out", str(afile / "sub")),
               "is not a directory")
    user_error(run_shoal("run", str(short), "--runtime", "inproc", "--out", "/proc/self/nope/x"), "--out /proc")


def test_out_on_a_read_only_mount(tmp_path, short):
    mnt = tmp_path / "ro"
    mnt.mkdir()
    if shutil.which("unshare") is None:
        pytest.skip("no unshare")
    env = dict(os.environ, PYTHONPATH=str(REPO))
    script = (f"mount -t tmpfs -o ro tmpfs {mnt} || exit 99; "
              f"{sys.executable} -m coordinator run {short} --runtime inproc --out {mnt}/run")
    res = subprocess.run(["unshare", "-m", "sh", "-c", script], env=env, capture_output=True, text=True, timeout=120)
    if res.returncode == 99 or "unshare failed" in res.stderr or "Operation not permitted" in res.stderr[:200]:
        pytest.skip(f"cannot mount a read-only tmpfs here: {res.stderr.strip()[:200]}")
    user_error(res, f"--out {mnt}/run: cannot write in {mnt}")


# -- interrupted runs and shoal report ---------------------------------------------------------


def test_ctrl_c_on_an_in_process_run_still_writes_its_report(tmp_path):
    out = tmp_path / "int"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    p = subprocess.Popen([sys.executable, "-m", "coordinator", "run", "paper-4.3", "--runtime", "inproc", "--out",
                          str(out), "--quiet"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not ((out / "ticks.log").is_file()
                                               and (out / "ticks.log").stat().st_size > 50_000):
        time.sleep(0.1)
    p.send_signal(signal.SIGINT)
    stdout, stderr = p.communicate(timeout=120)
    assert p.returncode == 130, stderr
    assert "Traceback" not in stderr and "end: interrupted" in stdout
    for name in ("metrics.json", "run.json", "trajectories.png", "ticks.log"):
        assert (out / name).is_file(), name
    assert json.loads((out / "metrics.json").read_text())["end_reason"] == "interrupted"
    assert json.loads((out / "run.json").read_text())["ended"] == "interrupted"
    scan = scan_ticklog(out / "ticks.log")
    assert scan.damage is None and scan.end["reason"] == "interrupted"
    assert run_shoal("check", str(out)).returncode == 0


def test_shoal_report_rebuilds_metrics_and_figures_from_the_log(done_run, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(done_run, copy)
    wrote = (copy / "metrics.json").read_text()
    (copy / "metrics.json").unlink()
    (copy / "trajectories.png").unlink()
    res = run_shoal("report", str(copy))
    assert res.returncode == 0, res.stderr
    assert (copy / "metrics.json").read_text() == wrote  # identical (an in-process run has no wall clock)
    assert (copy / "trajectories.png").read_bytes() == (done_run / "trajectories.png").read_bytes()
    assert "all foraged" in res.stdout


@pytest.mark.slow
def test_shoal_report_rebuilds_a_processes_runs_metrics(tmp_path, short):
    """A processes run's metrics.json is the log's report plus the live sections (messages and
    processes, which only the running coordinator saw): ``shoal report`` gives it back whole."""
    out = tmp_path / "procs"
    code, _o, err = shoal("run", str(short), "--runtime", "processes", "--out", str(out), "--quiet")
    assert code == 0, err
    wrote = json.loads((out / "metrics.json").read_text())
    (out / "trajectories.png").unlink()
    res = run_shoal("report", str(out))
    assert res.returncode == 0, res.stderr
    assert json.loads((out / "metrics.json").read_text()) == wrote
    assert (out / "trajectories.png").is_file()


def test_shoal_report_of_a_cut_log_reports_up_to_the_damage(done_run, tmp_path):
    cut = tmp_path / "cut"
    shutil.copytree(done_run, cut)
    data = (cut / "ticks.log").read_bytes()
    (cut / "ticks.log").write_bytes(data[:-37])
    res = run_shoal("report", str(cut))
    assert res.returncode == 1 and "Traceback" not in res.stderr
    assert "[log] damaged tick log" in res.stderr and "reported from the ticks before the damage only" in res.stderr
    m = json.loads((cut / "metrics.json").read_text())
    assert m["end_reason"] == "crashed" and "log_damage" in m


def test_report_and_check_need_a_run_directory(tmp_path):
    afile = tmp_path / "f"
    afile.write_text("x")
    for cmd in ("check", "report"):
        user_error(run_shoal(cmd, str(afile)), f"{afile}: not a run directory (it is a file")
        user_error(run_shoal(cmd, str(tmp_path / "nope")), "no such run directory")
        user_error(run_shoal(cmd, str(tmp_path)), "no ticks.log here")


# -- shoal check sees damage -------------------------------------------------------------------


def _damaged(done_run: Path, tmp_path: Path, name: str, data: bytes) -> Path:
    d = tmp_path / name
    d.mkdir()
    (d / "ticks.log").write_bytes(data)
    return d


@pytest.mark.parametrize("how, says", [
    ("cut37", "a frame of"),
    ("appended", "trailing byte(s) after the end record"),
    ("header_only", "no end record: the log stops after the header"),
    ("not_msgpack", "not msgpack"),
    ("not_a_record", "not a record"),
    ("record_missing_fields", "a tick record without 's'"),
    ("no_pc", "a 'tick' record without 'pc' in a log with the CRC chain"),
])
def test_shoal_check_names_the_damage(done_run, tmp_path, how, says):
    import msgpack

    data = (done_run / "ticks.log").read_bytes()
    header_len = 4 + int.from_bytes(data[:4], "little")

    def frame(body: bytes) -> bytes:
        return len(body).to_bytes(4, "little") + body

    bad = {"cut37": data[:-37], "appended": data + os.urandom(23), "header_only": data[:header_len],
           "not_msgpack": data[:header_len] + frame(b"\xc1\xc1\xc1"),
           "not_a_record": data[:header_len] + frame(msgpack.packb([1, 2, 3])),
           "record_missing_fields": data[:header_len] + frame(msgpack.packb({"k": "tick", "t": 0,
                                                                             "pc": zlib.crc32(data[4:header_len])})),
           "no_pc": data[:header_len] + frame(msgpack.packb({"k": "tick", "t": 0}))}[how]
    d = _damaged(done_run, tmp_path, how, bad)
    res = run_shoal("check", str(d))
    assert res.returncode == 1 and "Traceback" not in res.stdout + res.stderr, res.stdout + res.stderr
    first = res.stdout.splitlines()[0]
    assert first.startswith("[log] damaged tick log: frame ") and says in first, first
    assert "all invariants hold" not in res.stdout
    # the other commands that read a log read what they can or say what is wrong in one line
    for argv in (["plot", "field", str(d), "--robot", "0", "--tick", "5"], ["report", str(d)]):
        r = run_shoal(*argv)
        assert "Traceback" not in r.stderr and (r.returncode == 0 or r.stderr.strip()), (argv, r.stderr)
        assert r.returncode in (0, 1, 2) and (argv[0] != "report" or r.returncode == 1), (argv, r.returncode)


def test_a_msgpack_frame_that_is_not_a_record_reads_as_a_clear_error(done_run, tmp_path):
    import msgpack

    data = (done_run / "ticks.log").read_bytes()
    body = msgpack.packb("just a string")
    d = _damaged(done_run, tmp_path, "str", data + len(body).to_bytes(4, "little") + body)
    res = run_shoal("plot", "field", str(d), "--robot", "0", "--tick", "50")
    user_error(res, "is not a tick-log record")
    body = b"\xc1"
    d = _damaged(done_run, tmp_path, "c1", data[:200_000] + len(body).to_bytes(4, "little") + body)
    res = run_shoal("plot", "field", str(d), "--robot", "0", "--tick", "50")
    user_error(res, "is not msgpack")
    assert res.stderr.strip() != "shoal: error:"


# -- other inputs ------------------------------------------------------------------------------


def test_plot_field_out_an_existing_file(done_run, tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    user_error(run_shoal("plot", "field", str(done_run), "--robot", "0", "--tick", "50", "--out", str(afile)),
               f"--out {afile}: exists and is not a directory")


def test_scenario_inputs_name_the_file(tmp_path):
    latin = tmp_path / "latin.toml"
    latin.write_bytes('name = "caf\xe9"\n'.encode("latin-1"))
    user_error(run_shoal("run", str(latin), "--runtime", "inproc"), f"{latin}: not UTF-8")
    user_error(run_shoal("run", str(tmp_path) + "/", "--runtime", "inproc"), "is a directory, not a scenario file")
    user_error(run_shoal("run", "nosuch", "--runtime", "inproc"), "nosuch: not a built-in scenario")


def test_a_local_file_named_like_a_builtin(tmp_path):
    (tmp_path / "paper-4.1").write_text(SHORT.format(max_time=2).replace('"short"', '"mine"'))
    res = run_shoal("run", "paper-4.1", "--runtime", "inproc", "--out", "a", "--quiet", cwd=tmp_path)
    assert res.returncode == 0 and "paper-4.1 [shoal/inproc]" in res.stdout
    assert "shoal: note: 'paper-4.1' is the built-in scenario; ./paper-4.1 in this directory is not used" in res.stderr
    res = run_shoal("run", "./paper-4.1", "--runtime", "inproc", "--out", "b", "--quiet", cwd=tmp_path)
    assert res.returncode == 0 and res.stdout.splitlines()[1].startswith("mine [shoal/inproc]")


def test_the_processes_runtime_caps_the_robot_count(tmp_path):
    pts = ", ".join(f"[{2 + (i % 20) * 2}, {2 + (i // 20) * 2}]" for i in range(PROCESSES_MAX_ROBOTS + 1))
    path = tmp_path / "big.toml"
    path.write_text(f'name = "big"\n[world]\nsize_m = [60, 60]\n[robots]\npositions = [{pts}]\n'
                    "[[targets]]\nposition = [58, 58]\n")
    with pytest.raises(ScenarioError, match=rf"{path}: key 'robots': expected at most {PROCESSES_MAX_ROBOTS} "
                                            r"robots for the processes runtime .* got 101; --allow-large"):
        load_run_scenario(path, runtime="processes")
    assert len(load_run_scenario(path, runtime="processes", allow_large=True).robots) == 101
    assert len(load_run_scenario(path, runtime="inproc").robots) == 101
    user_error(run_shoal("run", str(path), "--out", str(tmp_path / "o")), "at most 100 robots", "--allow-large")
    assert not (tmp_path / "o").exists()


# -- exit codes, help, version -----------------------------------------------------------------


def test_version_and_plain_help():
    res = run_shoal("--version")
    assert res.returncode == 0 and res.stdout.startswith("shoal ")
    res = run_shoal("--help")
    assert res.returncode == 0 and "``" not in res.stdout and ":mod:" not in res.stdout
    assert "exit status: 0 success, 1 a run or check found a problem, 2 a usage or input error" in res.stdout


def _parsers(p: argparse.ArgumentParser, path=("shoal",)):
    yield path, p
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sp in a.choices.items():
                yield from _parsers(sp, path + (name,))


def test_every_option_has_help():
    missing = [(" ".join(path), a.dest) for path, p in _parsers(build_parser()) for a in p._actions
               if not isinstance(a, (argparse._HelpAction, argparse._SubParsersAction))
               and (a.help is None or a.help == argparse.SUPPRESS)]
    assert missing == []


def test_a_usage_error_exits_2_and_an_unknown_command_too():
    assert run_shoal("run").returncode == 2
    assert run_shoal("frobnicate").returncode == 2
    assert run_shoal("bench", "scale", "--robots", "ten").returncode == 2


def test_a_run_that_ends_abnormally_exits_1(monkeypatch, tmp_path, short):
    import coordinator.runtime.run as run

    real = run.finish_run

    def ended_in_error(run_dir, extra=None, quiet=False):
        m = real(run_dir, extra, quiet)
        m["end_reason"] = "error"
        return m

    monkeypatch.setattr(run, "finish_run", ended_in_error)
    assert shoal("run", str(short), "--runtime", "inproc", "--out", str(tmp_path / "o"), "--quiet")[0] == 1


# -- faults that did nothing, partitions that overlap ------------------------------------------


def test_a_fault_that_never_applied_is_recorded(tmp_path):
    code, _o, err = shoal("run", "paper-4.2", "--runtime", "inproc", "--out", str(tmp_path / "o"), "--quiet",
                          "--fault", "kill:pilot@999", "--method", "fira", "--fault", "kill:pilot@2")
    assert code == 0, err
    faults = json.loads((tmp_path / "o" / "metrics.json").read_text())["faults"]
    by = {(f["target"], f["at_s"]): f for f in faults}
    late, no_pilot = by[("pilot", 999.0)], by[("pilot", 2.0)]
    assert late["applied"] is False
    assert "the run ended at" in late["not_applied"] and "before 999 s" in late["not_applied"]
    assert no_pilot["applied"] is False and "no running robot was pilot at 2 s" in no_pilot["not_applied"]
    assert "did nothing" in err
    # `shoal report` tells the same from the log alone
    (tmp_path / "o" / "metrics.json").unlink()
    assert shoal("report", str(tmp_path / "o"))[0] == 0
    assert json.loads((tmp_path / "o" / "metrics.json").read_text())["faults"] == faults


def test_overlapping_partitions_compose_in_the_world():
    from simworld.session import WorldSession

    s = WorldSession(load_scenario("paper-4.2"), lambda rec: None, {})
    w = s.world
    left_low = next(r for r in w.robots.values() if r.x_m < 35 and r.y_m < 20)
    right_low = next(r for r in w.robots.values() if r.x_m >= 35 and r.y_m < 20)
    pair = left_low.robot_id, right_low.robot_id

    def hears() -> bool:
        w._nbr_tick = None
        return pair[1] in w.in_range(pair[0])

    assert hears()
    s.set_partition("x<35")
    assert not hears()
    s.set_partition("y<20")  # overlaps the first
    assert not hears()
    s.set_partition("y<20", end=True)  # the second's end removes only its own rule
    assert not hears()
    s.set_partition("x<35", end=True)
    assert hears()
    s.set_partition("y<20")
    s.set_partition("x<35")
    s.set_partition("x<35", end=True)  # the first ended: the second still cuts nothing between them
    assert hears()


def test_overlapping_partitions_in_an_in_process_run_and_its_check(tmp_path):
    code, _o, err = shoal("run", "paper-4.2", "--runtime", "inproc", "--out", str(tmp_path / "o"), "--quiet",
                          "--fault", "partition:x<35@2+6", "--fault", "partition:y<30@4+2")
    assert code == 0, err
    from coordinator.check.comm_graph import comm_timeline

    scan = scan_ticklog(tmp_path / "o" / "ticks.log")
    active = {g.tick: g.partition for _r, g in comm_timeline(scan.header, [TickRecord.of(r) for r in scan.ticks])}
    assert active[30] == "partition:x<35@2+6"
    assert active[50] == "partition:x<35@2+6 + partition:y<30@4+2"
    assert active[70] == "partition:x<35@2+6"  # y<30 ended at 6 s; x<35 holds until 8 s
    assert active[90] is None
    assert shoal("check", str(tmp_path / "o"))[0] == 0


# -- the coordinator's liveliness: simworld ends the run when it is lost ------------------------


def test_simworld_holds_the_world_and_ends_the_run_when_the_coordinator_token_goes():
    import threading

    import simworld.process as sp
    from simworld.node import SimworldNode
    from simworld.session import WorldSession
    from wire.keys import Keys
    from wire.memory_bus import MemoryNetwork

    keys = Keys("edge")
    net = MemoryNetwork(1)
    records: list[dict] = []
    scenario = dataclasses.replace(load_scenario("paper-4.2"), max_time_s=60.0)
    node = SimworldNode(WorldSession(scenario, records.append, {}), keys, "lockstep")
    driver = sp.SimworldDriver(node, net.endpoint("simworld"), watch_coordinator=True)
    coordinator = net.endpoint("coordinator")
    coordinator.declare_token(keys.alive_coordinator())
    result: dict = {}
    t = threading.Thread(target=lambda: result.update(reason=driver.run(0.001, scenario.dt_s)), daemon=True)
    t.start()
    time.sleep(0.5)
    assert t.is_alive() and node.tick > 0  # ticking (no robot answers: each tick waits its deadline)
    coordinator.close()  # its token vanishes, as when the coordinator process dies
    lost_at = time.monotonic()
    time.sleep(0.2)
    held = node.tick
    t.join(timeout=sp.COORDINATOR_GRACE_S + 3)
    assert result.get("reason") == "coordinator_lost"
    assert time.monotonic() - lost_at < sp.COORDINATOR_GRACE_S + 2
    assert node.tick <= held + 1  # the world held still meanwhile
    assert records[-1]["k"] == "end" and records[-1]["reason"] == "coordinator_lost"


@pytest.mark.slow
def test_a_sigkilled_coordinator_ends_the_run_in_seconds(tmp_path):
    out = tmp_path / "k"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    p = subprocess.Popen([sys.executable, "-m", "coordinator", "run", "paper-4.2", "--out", str(out), "--quiet"],
                         env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not ((out / "ticks.log").is_file()
                                               and (out / "ticks.log").stat().st_size > 40_000):
        time.sleep(0.1)
    p.kill()
    p.wait()
    killed_at = time.monotonic()
    pids = json.loads((out / "logs" / "pids.json").read_text())
    while time.monotonic() - killed_at < 15 and process_running(pids["simworld"]):
        time.sleep(0.1)
    if time.monotonic() - killed_at >= 10:
        status = Path(f"/proc/{pids['simworld']}/status")
        state = next((line for line in status.read_text().splitlines() if line.startswith("State:")), "?") \
            if status.exists() else "gone"
        log_tail = (out / "logs" / "simworld.log").read_text(errors="replace")[-1500:]
        pytest.fail(f"simworld outlived its coordinator ({state}); its log ends:\n{log_tail}")
    scan = scan_ticklog(out / "ticks.log")
    assert scan.damage is None and scan.end["reason"] == "coordinator_lost"
    # no empty world ticking on: once robots drop out (they die with the coordinator), a tick or two
    counts = [len(r["poses"]) for r in scan.ticks]
    first_short = next((i for i, n in enumerate(counts) if n < 9), len(counts))
    assert len(counts) - first_short <= 3, counts[-12:]
    assert "coordinator_lost" in (out / "logs" / "simworld.log").read_text()
    res = run_shoal("report", str(out))  # the coordinator wrote no metrics: the log alone has them
    assert res.returncode == 0 and "end: coordinator_lost" in res.stdout, res.stderr
    assert json.loads((out / "metrics.json").read_text())["end_reason"] == "coordinator_lost"


@pytest.mark.slow
def test_a_stopped_coordinator_is_lost_through_its_token_past_the_acl(tmp_path):
    """SIGSTOP keeps the coordinator's process (no parent watch fires) but its zenoh lease runs
    out: simworld sees the token vanish through the run's ACL, holds, then ends the run. paper-4.3
    (650 ticks): its lockstep ticks on after the stop for longer than the coordinator's 3 s lease
    (paper-4.2's 253 ticks foraged first once that lease was 3 s, not 2)."""
    out = tmp_path / "s"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    p = subprocess.Popen([sys.executable, "-m", "coordinator", "run", "paper-4.3", "--out", str(out), "--quiet"],
                         env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not ((out / "ticks.log").is_file()
                                                   and (out / "ticks.log").stat().st_size > 10_000):
            time.sleep(0.1)
        p.send_signal(signal.SIGSTOP)
        stopped_at = time.monotonic()
        log = out / "logs" / "simworld.log"
        while time.monotonic() - stopped_at < 20 and "simworld ended" not in log.read_text():
            time.sleep(0.1)
        lost_after = time.monotonic() - stopped_at
    finally:
        p.send_signal(signal.SIGCONT)
    stdout, _err = p.communicate(timeout=120)
    assert "simworld ended: coordinator_lost" in log.read_text() and lost_after < 8, lost_after
    assert p.returncode == 1 and "end: coordinator_lost" in stdout  # a run that ended abnormally


# -- the router --------------------------------------------------------------------------------


def test_the_router_exits_non_zero_when_it_cannot_listen():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        res = run_shoal("router", "--listen", f"tcp/127.0.0.1:{port}", timeout=60)
        assert res.returncode == 2 and "Traceback" not in res.stderr and "cannot start router" in res.stderr
    for bad in ("garbage", "tcp/127.0.0.1:notaport"):
        res = run_shoal("router", "--listen", bad, timeout=60)
        assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr

"""The router and simworld crash and come back with nothing lost: a lockstep run's trajectory
is unchanged, the tick log stays one file with no gap and no duplicated tick, and the outage is
an event in it."""

from __future__ import annotations

import pytest

from coordinator.check.invariants import check_run
from coordinator.runtime.faults import FaultPlan, FaultSpecError
from coordinator.runtime.run import run_scenario
from simworld.recovery import RecoveryError, resume_session
from simworld.scenario import load_scenario
from wire.ticklog import TickLogWriter, TickRecord, read_ticklog


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    """paper-4.2 in one process: the reference trajectory and its tick log."""
    out = tmp_path_factory.mktemp("clean") / "run"
    metrics = run_scenario(load_scenario("paper-4.2"), "inproc", out=out, quiet=True)[1]
    return metrics["trajectory_sha256"], out / "ticks.log"


def _events(log) -> list[tuple[int, str]]:
    return [(r["t"], e["kind"]) for r in read_ticklog(log) if r["k"] == "tick" for e in r["ev"]]


def _ticks(log) -> list[int]:
    return [r["t"] for r in read_ticklog(log) if r["k"] == "tick"]


def test_a_resumed_session_replays_its_log_exactly(clean, tmp_path):
    """Cut the clean log after tick 150 mid-frame, resume, redo the rest from the clean log's
    commands: the same poses and the same trajectory hash."""
    want_hash, log = clean
    records = list(read_ticklog(log))
    cut = tmp_path / "ticks.log"
    with TickLogWriter(cut) as w:
        for rec in records:
            if rec["k"] == "tick" and rec["t"] > 150:
                break
            w.write(rec)
    with open(cut, "ab") as f:
        f.write(b"\x40\x00\x00\x00half a frame")  # what a SIGKILL mid-write leaves
    written: list[dict] = []
    session = resume_session(load_scenario("paper-4.2"), cut, written.append)
    assert session.tick == 151 and cut.read_bytes().endswith(b"half a frame") is False
    for rec in records:
        if rec["k"] == "tick" and rec["t"] > 150 and rec["cmds"]:
            tick = TickRecord.of(rec)
            assert [list(p) for p in session.world.poses()] == [list(p) for p in tick.poses]
            session.replay(tick)
    session.close()
    assert written[-1]["k"] == "end" and written[-1]["trajectory_sha256"] == want_hash


def test_an_ended_log_is_not_resumed(clean, tmp_path):
    with pytest.raises(RecoveryError, match="already ended"):
        resume_session(load_scenario("paper-4.2"), clean[1], lambda rec: None)


def test_the_in_process_runtime_refuses_a_router_crash_at_start():
    with pytest.raises(FaultSpecError, match="no router process"):
        FaultPlan.parse(["kill:router@1+2"]).check_runtime("inproc")
    with pytest.raises(FaultSpecError, match="wall seconds"):
        FaultPlan.parse(["kill:simworld@1"])


@pytest.mark.slow
@pytest.mark.parametrize("process, events", [("router", {"router_lost", "router_back"}),
                                             ("simworld", {"simworld_restart"})])
def test_a_crash_and_restart_leaves_a_lockstep_trajectory_unchanged(clean, tmp_path, process, events):
    out = tmp_path / "run"
    metrics = run_scenario(load_scenario("paper-4.2"), "processes", out=out, quiet=True,
                           faults=[f"kill:{process}@10+2"])[1]
    assert metrics["all_foraged"] and metrics["trajectory_sha256"] == clean[0]
    assert metrics["messages"]["beacon_timeouts"] == 0
    seen = {kind for _t, kind in _events(out / "ticks.log")}
    assert events <= seen and {"fault", "fault_end"} <= seen
    ticks = _ticks(out / "ticks.log")
    assert ticks == list(range(0, ticks[-1] + 1))  # no gap, no repeated tick
    assert check_run(out) == []


def test_liveliness_with_no_news_is_not_derived_again():
    """A driver takes liveliness twice a tick: with no token change since a take that held
    nothing back, ``take`` answers at once, without copying and comparing the swarm's token
    sets (it still asks the link, so outages are counted as before); a change, or a loss held
    back, makes it look again."""
    from wire.liveliness import StableLiveliness

    now, link = [100.0], [True]
    live = StableLiveliness(lambda: link[0], clock=lambda: now[0], settle_s=0.25)
    for k in range(100):
        live.on_change(f"r{k}", True)
    assert len(live.take()) == 100
    derived = []

    class CountingSet(set):  # the tokens told, counting the set algebra a take does on them
        def __sub__(self, other):
            derived.append(1)
            return set.__sub__(self, other)

    live._told = CountingSet(live._told)
    assert live.take() == [] and live.take() == [] and derived == []
    live.on_change("r7", False)
    assert live.take() == [] and derived  # held back: looked at, no news yet
    now[0] += 0.3
    assert live.take() == [("r7", False)]
    link[0] = False  # the link is still asked each take: an outage is counted
    assert live.take() == [] and live.outages == 1


def test_a_loss_is_news_only_once_it_lasted_with_the_link_up():
    """zenoh calls a dying router's token-loss callbacks before the session shows the link down:
    a loss taken at once would read the outage as deaths. It is held ``settle_s``; if the link
    is down by then it is no news, and a token back within the hold never was gone."""
    from wire.liveliness import StableLiveliness

    now, link = [100.0], [True]
    live = StableLiveliness(lambda: link[0], grace_s=3.0, clock=lambda: now[0], settle_s=0.25)
    for k in ("a", "b", "c"):
        live.on_change(k, True)
    assert live.take() == [("a", True), ("b", True), ("c", True)]
    live.on_change("a", False)  # a real death
    assert live.take() == [] and live.next_news_in_s() == 0.25
    now[0] += 0.3
    assert live.next_news_in_s() == 0.0 and live.take() == [("a", False)]
    assert live.next_news_in_s() is None
    live.on_change("b", False)  # the router dies: callbacks first ...
    live.on_change("c", False)
    assert live.take() == []
    link[0] = False  # ... then the link shows it
    now[0] += 0.3
    assert live.take() == []
    link[0] = True
    now[0] += 1.0
    live.on_change("b", True)
    live.on_change("c", True)
    now[0] += 3.0
    assert live.take() == []  # both back: an outage, no deaths
    live.on_change("c", False)  # a blip shorter than the hold
    now[0] += 0.1
    live.on_change("c", True)
    now[0] += 0.5
    assert live.take() == [] and live.next_news_in_s() is None

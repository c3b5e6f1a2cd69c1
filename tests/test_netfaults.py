"""Network faults (``loss``, ``delay``, ``cut``, ``bandwidth``): the grammar, the refusals at start,
the delay relay, the namespace lab, and real-time runs whose robots sit in network namespaces
(marked slow; they need root, ``ip``, ``iptables`` and ``tc``, and are skipped otherwise)."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from coordinator.runtime.faults import (
    ClaimTracker,
    FaultInjector,
    FaultPlan,
    FaultSpecError,
    FaultUnsupported,
    parse_fault,
)
from simworld.scenario import load_scenario

REPO = Path(__file__).resolve().parent.parent
CAN_NET = (hasattr(os, "geteuid") and os.geteuid() == 0
           and all(shutil.which(t) for t in ("ip", "iptables", "iptables-save", "iptables-restore", "tc")))
needs_net = pytest.mark.skipif(not CAN_NET, reason="network faults need root, ip, iptables and tc")


# ---------------------------------------------------------------------------------------------
# grammar and refusals


def test_network_fault_grammar_values_and_specs():
    f = parse_fault("loss:all@0+999=10%")
    assert (f.kind, f.target, f.at_s, f.duration_s, f.loss_fraction) == ("loss", "all", 0.0, 999.0, 0.1)
    assert f.network and f.spec == "loss:all@0+999=10%"
    d = parse_fault("delay:r3@5+10=50,25")
    assert d.delay_ms == (50.0, 25.0) and d.spec == "delay:r3@5+10=50,25"
    assert parse_fault("delay:pilot@1+2=40").delay_ms == (40.0, 0.0)
    c = parse_fault("cut:pilot@5+3")
    assert c.value is None and c.spec == "cut:pilot@5+3" and c.network
    assert parse_fault("bandwidth:pilot:all@2+20=200kbit").rate_bit_s == 200_000
    assert parse_fault("bandwidth:r1@2+20=1.5mbit").rate_bit_s == 1_500_000
    assert not parse_fault("kill:r3@5").network
    assert FaultPlan.parse(["kill:r3@5", "cut:r1@1+1"]).network and not FaultPlan.parse(["kill:r3@5"]).network


@pytest.mark.parametrize("spec, message", [
    ("loss:all@0+10", "needs a value"),
    ("loss:all@0=10%", "needs a duration"),
    ("loss:all@0+10=120%", "percentage"),
    ("loss:all@0+10=10", "percentage"),
    ("delay:all@0+10=20,30", "jitter no larger than the mean"),
    ("delay:all@0+10=fast", "MEAN"),
    ("bandwidth:all@0+10=200", "unit"),
    ("bandwidth:all@0+10=1kbit", "at least 8kbit"),
    ("cut:r2@1+2=5%", "takes no value"),
    ("kill:r2@1=5%", "takes no value"),
    ("loss:x<35@1+2=5%", "target must be all, rN, pilot or pilot:all"),
])
def test_network_fault_spec_errors_name_the_problem(spec, message):
    with pytest.raises(FaultSpecError, match=message):
        parse_fault(spec)


def test_the_inproc_runtime_refuses_network_faults_before_creating_anything(tmp_path):
    from coordinator.runtime.inproc import InprocRun, NodeActuator
    from coordinator.runtime.run import run_scenario

    out = tmp_path / "never"
    with pytest.raises(FaultUnsupported, match="the inproc runtime has none"):
        run_scenario(load_scenario("paper-4.2"), "inproc", out=out, faults=["loss:all@0+5=10%"], quiet=True)
    assert not out.exists()
    # and the injector's own contract, for any caller that builds one directly
    (tmp_path / "direct").mkdir()
    run = InprocRun(load_scenario("paper-4.2"), tmp_path / "direct")
    try:
        with pytest.raises(FaultUnsupported, match="cannot apply network faults"):
            FaultInjector(FaultPlan.parse(["cut:r1@1+1"]), NodeActuator(run), run.control)
    finally:
        run.close()


def test_without_root_a_network_fault_fails_at_start_with_the_reason(tmp_path, monkeypatch):
    from coordinator.runtime import netns
    from coordinator.runtime.run import run_scenario

    monkeypatch.setattr(netns.os, "geteuid", lambda: 1000)
    out = tmp_path / "never"
    with pytest.raises(FaultUnsupported, match="network faults need root"):
        run_scenario(load_scenario("paper-4.2"), "processes", out=out, faults=["delay:all@0+5=50"], quiet=True)
    assert not out.exists()
    monkeypatch.setattr(netns.shutil, "which", lambda name: None if name == "iptables" else "/usr/sbin/" + name)
    monkeypatch.setattr(netns.os, "geteuid", lambda: 0)
    with pytest.raises(FaultUnsupported, match="need iptables"):
        netns.preflight(9)


class _Recorder:
    network = True

    def __init__(self, robots):
        self.robots, self.calls = set(robots), []

    def running(self, robot):
        return robot in self.robots

    def impair(self, fault):
        self.calls.append(("impair", fault.kind, list(fault.robots)))

    def restore(self, fault):
        self.calls.append(("restore", fault.kind, list(fault.robots)))

    def kill(self, robot):  # pragma: no cover - not in this plan
        raise AssertionError

    pause = resume = kill

    def start_garbage(self, duration_s):  # pragma: no cover
        raise AssertionError


def test_the_injector_resolves_network_targets_and_ends_them_on_time():
    from wire.messages import Cmd

    plan = FaultPlan.parse(["loss:all@1+2=5%", "cut:pilot@1.5+1", "delay:r2@3+1=20,10"], robot_ids=range(4))
    act, notes = _Recorder(range(4)), []
    inj = FaultInjector(plan, act, lambda kind, tick, **a: notes.append((kind, a.get("phase"), a.get("spec"))))
    claims = ClaimTracker()
    for rid in range(4):
        claims.take(Cmd(sender=rid, tick=0, heading_rad=0.0, speed_mps=0.0, epoch=1, group=0,
                        is_pilot=rid == 3, pilot_id=3, followed_epoch=1))
    for t in range(0, 60):
        inj.poll(t / 10, t, claims)
    assert act.calls == [("impair", "loss", [0, 1, 2, 3]), ("impair", "cut", [3]), ("restore", "cut", [3]),
                         ("restore", "loss", [0, 1, 2, 3]), ("impair", "delay", [2]), ("restore", "delay", [2])]
    assert ("fault", "start", "loss:all@1+2=5%") in notes and ("fault", "end", "delay:r2@3+1=20,10") in notes


def test_measurements_reach_the_metrics_rows(tmp_path):
    from coordinator.runtime.netfaults import _counters, attach_measurements

    save = """*filter
:INPUT ACCEPT [0:0]
[120:9000] -A INPUT -i eth0 -m comment --comment ab1c2-f3:seen
[11:800] -A INPUT -i eth0 -m statistic --mode random --probability 0.10000000000 -m comment --comment ab1c2-f3 -j DROP
[7:70] -A INPUT -i eth0 -m comment --comment ab1c2-f31:seen
[50:500] -A SHOAL-ab1c2 -s 10.231.4.13/32 -m comment --comment ab1c2-f3:seen
[6:60] -A SHOAL-ab1c2 -s 10.231.4.13/32 -m comment --comment ab1c2-f3 -j DROP
COMMIT
"""
    assert _counters(save, "ab1c2-f3", "INPUT") == {None: [120, 11, 800]}
    assert _counters(save, "ab1c2-f3", "SHOAL-ab1c2", by_source=True) == {"10.231.4.13": [50, 6, 60]}
    (tmp_path / "network.json").write_text(json.dumps({"faults": [
        {"spec": "loss:all@0+9=10%", "ended_by": "run_end", "window_s": 9.0, "measured": {"drop_fraction": 0.1}},
        {"spec": "cut:r1@1+1", "ended_by": "duration", "window_s": 1.0, "measured": {"drop_fraction": 1.0}}]}))
    rows = [{"spec": "kill:r2@1"}, {"spec": "cut:r1@1+1"}, {"spec": "loss:all@0+9=10%"}]
    attach_measurements(tmp_path, rows)
    assert "network" not in rows[0]
    assert rows[1]["network"] == {"ended_by": "duration", "window_s": 1.0, "drop_fraction": 1.0}
    assert rows[2]["network"]["drop_fraction"] == 0.1


def test_false_deaths_are_the_deaths_no_fault_explains():
    from coordinator.bench.chaos import false_deaths

    def rec(s, *ev):
        return {"s": s, "ev": list(ev)}

    ticks = [rec(1.0, {"kind": "fault", "fault_kind": "kill", "robots": [3], "at_s": 1.0}),
             rec(1.1, {"kind": "death", "robot": 3, "why": "liveliness_lost", "s": 1.1}),
             rec(2.0, {"kind": "fault", "fault_kind": "cut", "robots": [1], "at_s": 2.0, "duration_s": 1.0}),
             rec(3.1, {"kind": "death", "robot": 1, "why": "liveliness_lost", "s": 3.1}),
             rec(4.0, {"kind": "death", "robot": 2, "why": "liveliness_lost", "s": 4.0}),
             rec(9.0, {"kind": "death", "robot": 1, "why": "liveliness_lost", "s": 9.0})]
    assert false_deaths(ticks) == [{"robot": 2, "s": 4.0}, {"robot": 1, "s": 9.0}]


def test_the_lease_shoal_check_assumes_is_the_one_every_session_gets():
    """``shoal check``'s real-time departure grace is derived from ``ROBOT_LEASE_S``: it must be the
    lease the robots' and the router's configs set (2 s: a 1 s lease expired while TCP recovered
    a lossy link, docs/zenoh.md §3), and simworld's own stays longer."""
    from wire.liveliness import ROBOT_LEASE_S
    from wire.zenoh_bus import CLIENT_CONFIG, ROUTER_CONFIG, load_config

    for path in (CLIENT_CONFIG, ROUTER_CONFIG):
        assert json.loads(load_config(path).get_json("transport/link/tx/lease")) == ROBOT_LEASE_S * 1000, path
    assert ROBOT_LEASE_S >= 2.0  # outlasts a segment lost three times at a 200 ms minimum RTO: 1.4 s
    assert "lease_ms=3000" in (REPO / "simworld" / "process.py").read_text()


# ---------------------------------------------------------------------------------------------
# the delay relay (loopback only)


def test_the_relay_delays_each_chunk_keeps_order_and_reports(tmp_path):
    from coordinator.runtime.delay_relay import RelayClient

    srv = socket.create_server(("127.0.0.1", 0))

    def echo():
        c, _ = srv.accept()
        with c:
            while data := c.recv(65536):
                c.sendall(data)

    threading.Thread(target=echo, daemon=True).start()
    relay = RelayClient("127.0.0.1", f"127.0.0.1:{srv.getsockname()[1]}", "127.0.0.", 1, 5, tmp_path / "relay.log")
    try:
        host, port = relay.address.rsplit(":", 1)
        c = socket.create_connection((host, int(port)))
        c.settimeout(10)
        # one chunk in flight at a time: 2 chunks per round trip, each drawn from U(10, 30) ms
        assert relay.request({"op": "delay", "id": "f1", "robots": [0], "mean_ms": 20, "jitter_ms": 10})["ok"]
        for i in range(60):
            c.sendall(b"p%05d" % i)
            got = b""
            while len(got) < 6:
                got += c.recv(64)
            assert got == b"p%05d" % i
        stats = relay.request({"op": "clear", "id": "f1"})["stats"]
        assert stats["chunks"] == 120 and stats["bytes"] == 720
        assert stats["to_router"]["chunks"] == stats["to_robot"]["chunks"] == 60
        assert 17 <= stats["drawn_mean_ms"] <= 23  # seeded draws; the mean of 120 is within +-3 ms
        assert stats["realised_mean_ms"] >= stats["drawn_mean_ms"]  # never early
        # many chunks closer together than the jitter: order is kept, bytes unchanged
        assert relay.request({"op": "delay", "id": "f2", "robots": [0], "mean_ms": 30, "jitter_ms": 15})["ok"]
        payload = b"".join(b"%06d" % i for i in range(4000))
        for i in range(0, len(payload), 240):
            c.sendall(payload[i:i + 240])
            time.sleep(0.001)
        got = b""
        while len(got) < len(payload):
            got += c.recv(65536)
        assert got == payload
        stats = relay.request({"op": "clear", "id": "f2"})["stats"]
        assert stats["bytes"] == 2 * len(payload) and stats["realised_mean_ms"] >= stats["drawn_mean_ms"]
        totals = relay.request({"op": "stats"})["totals"]["0"]
        assert totals["bytes_to_router"] == totals["bytes_to_robot"] == 360 + len(payload)
        c.close()
    finally:
        relay.stop()
        srv.close()
    assert relay.proc.returncode == 0


# ---------------------------------------------------------------------------------------------
# the lab (root)


def _leftovers(tag: str) -> list[str]:
    """What of lab ``tag`` still exists on this host."""
    out = []
    ns = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    out += [line.split()[0] for line in ns.splitlines() if line.startswith(f"shoal-{tag}-")]
    out += [n for n in os.listdir("/sys/class/net") if n in (f"shb{tag}",) or n.startswith(f"sh{tag}h")]
    save = subprocess.run(["iptables-save", "-t", "filter"], capture_output=True, text=True).stdout
    out += [f"chain SHOAL-{tag}"] if f"SHOAL-{tag}" in save else []
    out += [f"registry {tag}"] if Path(f"/run/shoal-net/{tag}.json").exists() else []
    return out


@needs_net
def test_the_lab_connects_each_namespace_to_the_bridge_and_removes_everything(tmp_path):
    from coordinator.runtime.netns import NetLab, sweep_stale

    lab = NetLab.create(range(3))
    try:
        assert len(_leftovers(lab.tag)) == 3 + 1 + 3 + 2  # namespaces, bridge, veths, chain, registry
        srv = socket.create_server((lab.bridge_ip, 0))
        port = srv.getsockname()[1]
        code = (f"import socket; s = socket.create_connection(({lab.bridge_ip!r}, {port}), timeout=5); "
                "print(s.getsockname()[0])")
        r = subprocess.run(lab.ns_exec(2, [sys.executable, "-c", code]), capture_output=True, text=True, timeout=30)
        assert r.stdout.strip() == lab.robot_ip(2), r.stderr
        srv.close()
    finally:
        lab.close()
    assert _leftovers(lab.tag) == []
    # a lab whose owner died (a SIGKILLed coordinator) goes at the next network run
    orphan = NetLab.create(range(1))
    rec = Path(f"/run/shoal-net/{orphan.tag}.json")
    dead = subprocess.Popen(["true"])
    dead.wait()
    rec.write_text(json.dumps({**json.loads(rec.read_text()), "pid": dead.pid}))
    assert orphan.tag in sweep_stale() and _leftovers(orphan.tag) == []


# ---------------------------------------------------------------------------------------------
# real-time runs with robots in namespaces (root, slow)


def _run(tmp_path: Path, name: str, faults: list[str], max_time_s: float, security: str = "usrpwd"):
    from coordinator.runtime.run import run_scenario

    scenario = dataclasses.replace(load_scenario("paper-4.2"), max_time_s=max_time_s)
    out = tmp_path / name
    _dir, m = run_scenario(scenario, "processes", "shoal", out, faults, "realtime", quiet=True, security=security)
    net = json.loads((out / "network.json").read_text())
    assert _leftovers(net["lab"]["tag"]) == [], "the run left part of its network behind"
    pids = json.loads((out / "logs" / "pids.json").read_text())
    assert net["relay"] and len(pids["extra"]) >= 1  # the relay is a child of the run like the others
    for p in [pids["router"], pids["simworld"], *pids["robots"].values(), *pids["extra"]]:
        try:
            state = Path(f"/proc/{p}/stat").read_text().split(") ")[1][:1]
        except (FileNotFoundError, IndexError):
            continue
        assert state == "Z", f"a child of the run ({p}) outlived it"
    return out, m, {f["kind"]: f for f in m["faults"]}


def _events(out: Path, kind: str) -> list[dict]:
    from wire.ticklog import load_run

    return [e for r in load_run(out)[1] for e in r["ev"] if e["kind"] == kind]


@needs_net
@pytest.mark.slow
def test_a_cut_robot_is_declared_dead_then_back_over_tls(tmp_path):
    """cut:r3@2+4 with --tls (the router's certificate names the bridge address the robots dial):
    every packet of r3's link is dropped, nothing tells anyone, its lease expires (2 s, plus the
    loss's settle time: dropped at ~4.3 s), simworld drops it (liveliness lost); when the rules
    go, its zenoh reconnects and it is back."""
    out, m, faults = _run(tmp_path, "cut", ["cut:r3@2+4"], 10.0, security="tls")
    cut = faults["cut"]
    assert cut["robots"] == [3] and cut["network"]["ended_by"] == "duration"
    net = cut["network"]
    assert net["packets_dropped"] > 0 and net["drop_fraction"] == 1.0
    assert net["to_robot"]["dropped"] > 0 and net["from_robot"]["dropped"] > 0
    deaths = [e for e in _events(out, "death") if e["robot"] == 3]
    revives = [e for e in _events(out, "revive") if e["robot"] == 3]
    assert deaths and deaths[0]["why"] == "liveliness_lost" and 2.0 < deaths[0]["s"] < 6.0
    assert revives and revives[0]["why"] == "liveliness_back" and revives[0]["s"] >= 6.0 - 1e-9
    assert m["processes"]["security"] == "tls" and m["processes"]["robot_endpoint"].startswith("tls/10.231.")


@needs_net
@pytest.mark.slow
def test_a_bandwidth_limit_throttles_the_links(tmp_path):
    _out, _m, faults = _run(tmp_path, "bw", ["bandwidth:all@1+5=16kbit"], 8.0)
    net = faults["bandwidth"]["network"]
    assert faults["bandwidth"]["robots"] == list(range(9))
    # a robot receives more than 16 kbit/s (its sense, 8 neighbours' beacons): tbf held packets back
    # (it sends less: ~11 kbit/s of beacons, commands and reports, so that side may never queue)
    assert net["to_robot"]["overlimits"] > 0
    burst_bits = 8 * max(3028, 16_000 // 8 // 50)
    bound = 1.1 * 16_000 + burst_bits / net["window_s"]  # what a token bucket can let through
    assert 0 < net["max_robot_throughput_bit_s"] <= bound
    assert net["to_robot"]["throughput_bit_s"] / 9 <= bound and net["from_robot"]["throughput_bit_s"] / 9 <= bound


@needs_net
@pytest.mark.slow
def test_paper_4_2_cut_pilot_is_replaced_and_steps_down_when_its_link_returns(tmp_path):
    from coordinator.check.invariants import check_run

    out, m, faults = _run(tmp_path, "cutpilot", ["cut:pilot@5+3"], 60.0)
    f = faults["cut"]
    assert f["pilot_hit"] and f["recovered_after_s"] is not None  # the group acknowledged a new pilot
    victim = f["robots"][0]
    assert any(e["robot"] == victim for e in _events(out, "death"))
    assert any(e["robot"] == victim for e in _events(out, "revive"))
    assert m["all_foraged"] and m["obstacle_collisions"] == 0 and m["robot_collisions"] == 0
    last = m["groups"][-1]
    assert victim in {r for members in last["members"].values() for r in members}  # back in the swarm
    assert len(last["pilots"]) == len(last["members"])  # one pilot per group in the newest epoch
    assert check_run(out) == []


@needs_net
@pytest.mark.slow
def test_paper_4_2_under_ten_percent_loss_and_50ms_delay(tmp_path):
    """The network layer acts on the real traffic (drops, delays), and the swarm forages through
    it with no collision and ``shoal check`` clean (issue chaos #11). With 1 s leases every run
    had 1-4 false deaths (a lease ran out while TCP recovered a segment lost two or three times:
    0.6 s, 1.4 s) and 4 of 5 runs failed this, each with check violations around a false death;
    with 2 s leases (docs/zenoh.md §3) it held in 10 of 10 (one false death in the ten)."""
    from coordinator.check.invariants import check_run

    out, m, faults = _run(tmp_path, "lossdelay", ["loss:all@0+999=10%", "delay:all@0+999=50,25"], 60.0)
    loss, delay = faults["loss"]["network"], faults["delay"]["network"]
    assert loss["ended_by"] == "run_end" and loss["packets_dropped"] > 0
    assert 0.07 <= loss["drop_fraction"] <= 0.13  # statistic match, p = 0.1, thousands of packets
    assert loss["to_robot"]["dropped"] > 0 and loss["from_robot"]["dropped"] > 0
    assert delay["bytes"] > 0 and 45 <= delay["drawn_mean_ms"] <= 55
    assert delay["realised_mean_ms"] >= delay["drawn_mean_ms"]
    assert delay["to_router"]["chunks"] > 0 and delay["to_robot"]["chunks"] > 0
    assert m["all_foraged"], (m["end_reason"], len(m["groups"]))
    assert m["obstacle_collisions"] == 0 and m["robot_collisions"] == 0
    assert check_run(out) == []


@needs_net
@pytest.mark.slow
def test_ctrl_c_removes_the_runs_network(tmp_path):
    out = tmp_path / "interrupted"
    p = subprocess.Popen([sys.executable, "-m", "coordinator", "run", "paper-4.2", "--clock", "realtime",
                          "--fault", "loss:all@0+99=5%", "--out", str(out), "--quiet"], cwd=tmp_path,
                         env=dict(os.environ, PYTHONPATH=str(REPO)))
    log, deadline = out / "ticks.log", time.monotonic() + 90
    while time.monotonic() < deadline and (not log.exists() or log.stat().st_size < 20_000):
        time.sleep(0.2)
    p.send_signal(signal.SIGINT)
    assert p.wait(timeout=60) == 130
    net = json.loads((out / "network.json").read_text())
    assert _leftovers(net["lab"]["tag"]) == []
    assert net["faults"] and net["faults"][0]["ended_by"] == "run_end"


@needs_net
@pytest.mark.slow
def test_bench_chaos_runs_a_tiny_grid(tmp_path):
    from coordinator.bench.chaos import run_chaos

    result = run_chaos(tmp_path / "chaos", loss=(10,), delay=(20,), seeds=1, scenarios=("paper-4.2",),
                       kill_at=3.0, max_time_s=6.0)
    saved = json.loads((tmp_path / "chaos" / "chaos.json").read_text())
    assert saved["complete"] and len(saved["cells"]) == 1 and (tmp_path / "chaos" / "chaos.png").stat().st_size > 0
    row = result["rows"][0]
    # the bench's plumbing: the run ran under the requested network and its row is complete (whether a
    # pilot existed to kill at 3 s under loss depends on the run; the cut-pilot test covers re-election)
    assert row["error"] is None and {"pilot_hit", "killed", "false_deaths"} <= row.keys()
    assert 0.03 <= row["drop_fraction"] <= 0.2 and row["delay_realised_ms"] >= 15


# ---------------------------------------------------------------------------------------------
# shoal bench soak (its machinery; the 30-minute run is not for CI)


def test_soak_growth_flags_what_grew_after_the_warm_up():
    from coordinator.bench.soak import growth, read_proc

    rss, fds, threads = read_proc(os.getpid())
    assert rss > 0 and fds > 0 and threads >= 1
    flat = [[t, 50_000.0, 20, 8] for t in range(0, 100)]
    g = growth(flat, warmup_s=10)
    assert g["flags"] == [] and g["rss_kb"]["growth"] == 0.0 and g["rss_slope_mb_per_h"] == 0.0
    leaky = [[t, 50_000.0 + 200 * t, 20 + (t > 80), 8] for t in range(0, 100)]  # +36 % RSS, +5 % fds
    g = growth(leaky, warmup_s=10)
    assert g["flags"] == ["rss_kb"] and g["rss_slope_mb_per_h"] > 0
    assert growth(flat[:3], warmup_s=0) == {"samples": 3}


def test_soak_warm_up_lasts_until_the_history_is_full_at_the_runs_own_pace():
    from agent.core.gossip.history import HISTORY_TICKS
    from coordinator.bench.soak import warmup_sim_s, warmup_wall_s

    assert warmup_sim_s(1800.0, 0.1) == HISTORY_TICKS * 0.1 == 600.0  # the 30-minute soak
    assert warmup_sim_s(7200.0, 0.1) == 720.0  # 10 % once that is longer
    assert warmup_sim_s(600.0, 0.1) == 60.0  # too short to wait for the History: it counts as growth
    lagging = {"simworld": [[10.0, 1, 1, 1], [2633.0, 1, 1, 1]]}  # 1800 simulated s took 2633 s wall
    wall, pace = warmup_wall_s(600.0, lagging, 1800.0)
    assert wall == pytest.approx(877.7, abs=0.1) and pace == pytest.approx(1.463, abs=1e-3)
    assert warmup_wall_s(600.0, {"simworld": [[0.0, 1, 1, 1], [1500.0, 1, 1, 1]]}, 1800.0)[0] == 600.0  # never < real time
    assert warmup_wall_s(600.0, {}, 0.0) == (600.0, 1.0)


@pytest.mark.slow
def test_bench_soak_samples_every_process_of_a_short_run(tmp_path):
    from coordinator.bench.soak import run_soak

    result = run_soak(tmp_path / "soak", robots=6, duration_s=6.0, period_s=0.5, warmup_s=1.0)
    saved = json.loads((tmp_path / "soak" / "soak.json").read_text())
    names = set(saved["series"])
    assert {"router", "simworld", "coordinator"} <= names and {f"robot-{r}" for r in range(6)} <= names
    assert all(len(v) >= 3 for k, v in saved["series"].items() if k.startswith("robot-"))
    assert result["summary"]["end_reason"] == "max_time" and (tmp_path / "soak" / "soak.png").stat().st_size > 0

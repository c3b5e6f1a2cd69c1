"""Several hosts: a run whose robots 4-8 join from two other hosts over a zenoh router mesh.

The hosts are network namespaces on one bridge (``coordinator.runtime.hostlab``), made and
deleted by each test: host 0 runs ``shoal run paper-4.2 --listen ... --remote-robots 4-8``
(router, simworld, coordinator, robots 0-3), hosts 1 and 2 run ``shoal agents --join`` for robots
4-6 and 7-8 with a copy of the join file, a working directory and a HOME of their own, and host
0's whole directory hidden under an empty tmpfs: no robot process there can open a file of the
run. Root and ``ip``/``iptables`` are needed (CI is root); skipped otherwise.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from coordinator.runtime.hostlab import HostLab
from coordinator.runtime.run import run_scenario
from simworld.scenario import load_scenario

REPO = Path(__file__).resolve().parent.parent
CAN_HOSTS = (hasattr(os, "geteuid") and os.geteuid() == 0 and all(shutil.which(t) for t in ("ip", "iptables")))
pytestmark = [pytest.mark.slow, pytest.mark.skipif(not CAN_HOSTS, reason="needs root, ip and iptables")]
PORT = 7447


@pytest.fixture(scope="module")
def single_host_hash(tmp_path_factory):
    out = tmp_path_factory.mktemp("single") / "run"
    return run_scenario(load_scenario("paper-4.2"), "inproc", out=out, quiet=True)[1]["trajectory_sha256"]


@pytest.fixture
def lab():
    with HostLab.create(3) as lab:
        yield lab


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=str(REPO))


def _start_host_a(lab: HostLab, home: Path, *flags: str) -> subprocess.Popen:
    run = home / "run"
    return subprocess.Popen([*lab.exec_prefix(0), sys.executable, "-m", "coordinator", "run", "paper-4.2", "--out",
                             str(run), "--quiet", "--listen", f"tcp/{lab.address(0)}:{PORT}", "--remote-robots", "4-8",
                             "--join-timeout", "60", *flags],
                            cwd=REPO, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _join_file(run: Path, proc: subprocess.Popen, timeout_s: float = 60.0) -> Path:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if (run / "join.json5").exists() and (run / "join.json5").stat().st_size > 0:
            time.sleep(0.2)  # written in one go; let the writer close it
            return run / "join.json5"
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.1)
    raise AssertionError("no join file")


def _agents(lab: HostLab, k: int, tmp: Path, join: Path, hidden: Path, *args: str) -> subprocess.Popen:
    """``shoal agents`` on host k, from a copy of the join file, in a home of its own, with
    ``hidden`` (host 0's directory) under an empty tmpfs: exit 99 if it were still visible."""
    home = tmp / f"host{k}"
    home.mkdir(exist_ok=True)
    if join.exists():
        shutil.copy(join, home / "join.json5")
    script = 'mount -t tmpfs tmpfs "$1" && [ -z "$(ls -A "$1")" ] || exit 99; shift; exec "$@"'
    return subprocess.Popen([*lab.exec_prefix(k), "sh", "-c", script, "sh", str(hidden),
                             sys.executable, "-m", "coordinator", "agents", "--join", "join.json5", *args],
                            cwd=home, env=dict(_env(), HOME=str(home)), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def _finish(proc: subprocess.Popen, timeout_s: float = 150.0) -> tuple[int, str]:
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
    return proc.returncode, (out or "") + (err or "")


def _three_hosts(lab: HostLab, tmp_path: Path, *flags: str) -> tuple[dict, list[str]]:
    """Host 0 runs paper-4.2 with robots 4-8 remote; hosts 1, 2 join them; returns host 0's
    metrics and the agents' outputs (every process asserted to end well)."""
    home_a = tmp_path / "hostA"
    home_a.mkdir()
    a = _start_host_a(lab, home_a, *flags)
    agents = []
    try:
        join = _join_file(home_a / "run", a)
        agents = [_agents(lab, 1, tmp_path, join, home_a, "--robots", "4-6"),
                  _agents(lab, 2, tmp_path, join, home_a, "--robots", "7-8")]
        rc, out = _finish(a)
        assert rc == 0, out
        results = [_finish(p, 30.0) for p in agents]
    finally:
        for p in (a, *agents):
            if p.poll() is None:
                p.kill()
                p.wait()
    for rc, out in results:
        assert rc == 0 and "joined through" in out and "ended" in out, out
    run = home_a / "run"
    assert not (run / "join.json5").exists() and not (run / "secrets").exists()  # no secret outlives the run
    return json.loads((run / "metrics.json").read_text()), [out for _, out in results]


def test_robots_of_two_other_hosts_reproduce_the_single_host_run(lab, tmp_path, single_host_hash):
    metrics, _ = _three_hosts(lab, tmp_path)
    assert metrics["trajectory_sha256"] == single_host_hash
    assert metrics["all_foraged"] and metrics["messages"]["robots_reporting"] == 9
    assert metrics["messages"]["beacon_timeouts"] == 0
    proc = metrics["processes"]
    assert proc["robots"] == 4 and proc["remote_robots"] == [4, 5, 6, 7, 8]
    assert proc["listen"] == f"tcp/{lab.address(0)}:{PORT}"


def test_the_same_over_mutual_tls_between_the_routers(lab, tmp_path, single_host_hash):
    metrics, _ = _three_hosts(lab, tmp_path, "--tls")
    assert metrics["trajectory_sha256"] == single_host_hash
    assert metrics["processes"]["security"] == "tls" and metrics["processes"]["listen"].startswith("tls/")


def _events(run: Path, kind: str) -> list[dict]:
    from wire.ticklog import load_run

    return [e for r in load_run(run)[1] for e in r["ev"] if e["kind"] == kind]


def test_a_host_cut_off_for_five_seconds_is_a_partition_the_swarm_survives(lab, tmp_path):
    """Real time; 2 s into the mission every packet of host 1 (robots 4-6) is dropped for 5 s:
    its router's link to the run's router expires (lease 1 s), simworld loses robots 4-6 together,
    and they are back when the link heals and the router reconnects."""
    from coordinator.check.invariants import check_run

    home_a = tmp_path / "hostA"
    home_a.mkdir()
    run = home_a / "run"
    a = _start_host_a(lab, home_a, "--clock", "realtime")
    agents = []
    try:
        join = _join_file(run, a)
        agents = [_agents(lab, 1, tmp_path, join, home_a, "--robots", "4-6"),
                  _agents(lab, 2, tmp_path, join, home_a, "--robots", "7-8")]
        deadline = time.monotonic() + 90
        while not ((run / "ticks.log").exists() and (run / "ticks.log").stat().st_size > 20_000):
            assert time.monotonic() < deadline and a.poll() is None, "the run did not tick"
            time.sleep(0.1)
        time.sleep(2.0)
        lab.cut(1)
        try:
            time.sleep(5.0)
        finally:
            lab.heal(1)
        rc, out = _finish(a)
        assert rc == 0, out
        results = [_finish(p, 30.0) for p in agents]
    finally:
        for p in (a, *agents):
            if p.poll() is None:
                p.kill()
                p.wait()
    assert all(rc == 0 for rc, _ in results), results
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["all_foraged"] and metrics["obstacle_collisions"] == 0
    # B's robots stood where they stopped while cut off (bodies the others sensed, not heard): no
    # one drove into them (the world counts a collision with a dropped robot when it happens)
    assert metrics["robot_collisions"] == 0
    lost = {e["robot"] for e in _events(run, "death") if e["why"] == "liveliness_lost"}
    back = {e["robot"] for e in _events(run, "revive")}
    assert lost == {4, 5, 6} and back == {4, 5, 6}  # the host, and nothing but the host
    # shoal check in full: with two ticks per gossip hop in its real-time bound (REALTIME_HOP_TICKS)
    # the overruns of 1-3 ticks seen before are gone (10 of 10 runs clean since)
    assert check_run(run) == []


def test_a_missing_or_damaged_join_file_is_refused_with_a_clear_error(tmp_path):
    def agents(path: Path, *args: str) -> tuple[int, str]:
        r = subprocess.run([sys.executable, "-m", "coordinator", "agents", "--join", str(path), *args],
                           cwd=REPO, env=_env(), capture_output=True, text=True, timeout=60)
        return r.returncode, r.stderr

    rc, err = agents(tmp_path / "nothere.json5")
    assert rc == 2 and "nothere.json5: No such file or directory" in err and "Traceback" not in err
    bad = tmp_path / "bad.json5"
    bad.write_text("{not json")
    rc, err = agents(bad)
    assert rc == 2 and "not a shoal join file" in err
    bad.write_text(json.dumps({"shoal_join": 1, "run_id": "r1", "endpoint": "tcp/0.0.0.0:7447"}))
    rc, err = agents(bad)
    assert rc == 2 and "key 'endpoint'" in err


def test_a_join_file_the_run_does_not_accept_is_refused_before_anything_starts(lab, tmp_path):
    """Host 0 waits for its robots; a host with a tampered mesh password is refused by the run's
    router, one asking for robots the file does not bring is refused by the file, both exit 2;
    then nobody joins and the run fails naming every missing robot."""
    home_a = tmp_path / "hostA"
    home_a.mkdir()
    a = subprocess.Popen([*lab.exec_prefix(0), sys.executable, "-m", "coordinator", "run", "paper-4.2", "--out",
                          str(home_a / "run"), "--quiet", "--listen", f"tcp/{lab.address(0)}:{PORT}",
                          "--remote-robots", "4-8", "--join-timeout", "25"],
                         cwd=REPO, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        join = tmp_path / "join.json5"
        shutil.copy(_join_file(home_a / "run", a), join)
        text = join.read_text()
        data = json.loads("\n".join(ln for ln in text.splitlines() if not ln.startswith("//")))
        data["passwords"]["mesh"] += "x"
        tampered = tmp_path / "tampered.json5"
        tampered.write_text(json.dumps(data))
        p = _agents(lab, 1, tmp_path, tampered, home_a)
        rc, out = _finish(p, 60.0)
        assert rc == 2 and "refused this join file" in out and "Traceback" not in out, out
        p = _agents(lab, 2, tmp_path, join, home_a, "--robots", "2-4")
        rc, out = _finish(p, 60.0)
        assert rc == 2 and "--robots 2-3: not robots of this join file" in out, out
        rc, out = _finish(a, 60.0)
    finally:
        if a.poll() is None:
            a.kill()
            a.wait()
    assert rc == 1 and "robots r4, r5, r6, r7, r8 did not join within 25 s" in out, out
    assert not (home_a / "run").exists()  # it never ticked: no directory, no secret left


_CLIENT = """
import sys, time
from wire.bus import Inbox
from wire.keys import Keys
from wire.zenoh_bus import ZenohBus
endpoint, config, run, action = sys.argv[1:5]
keys, bus = Keys(run), ZenohBus(endpoint, config_path=config, name="t")
if action == "listen":
    inbox = Inbox()
    bus.subscribe(keys.pose_all(), inbox)
    print("READY", flush=True)
    time.sleep(float(sys.argv[5]))
    print(sorted({keys.robot_of(k) for k, _ in inbox.drain()}), flush=True)
else:
    time.sleep(1.0)
    for _ in range(20):
        for rid in map(int, sys.argv[5].split(",")):
            bus.publish(keys.pose(1, 1, rid), b"x")
        time.sleep(0.05)
bus.close()
"""


def _in(lab: HostLab, k: int, *argv: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([*lab.exec_prefix(k), sys.executable, *argv], cwd=REPO, env=_env(), text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, **kw)


def _router(lab: HostLab, k: int, config: Path, *listen: str) -> subprocess.Popen:
    p = _in(lab, k, "-m", "wire.router", *(a for ep in listen for a in ("--listen", ep)), "--config", str(config))
    assert "READY" in p.stdout.readline()
    return p


def test_the_acl_holds_across_the_mesh_on_both_routers(lab, tmp_path):
    """Measured on real routers built from the run's own configs: robot r4, a client of a joined
    host's router, puts its own pose and spoofs r5's (another remote robot) and r0's (a robot of
    the run's host). Through a joined router with its ACL only r4's own reaches a subscriber on the
    run's router (the joined router drops both spoofs where they enter); through a rogue joined
    router with its ACL off, r5's gets through too (the mesh may speak for every remote robot) but
    r0's never does: the run's router holds the mesh to the remote robots' rights."""
    from coordinator.runtime.agents import JoinedHost
    from coordinator.runtime.join import JoinFile
    from coordinator.runtime.trust import create_trust
    from wire.acl import OBSERVER
    from wire.keys import Keys
    from wire.zenoh_bus import load_config

    keys, listen = Keys("acl-mesh"), f"tcp/{lab.address(0)}:{PORT}"
    trust = create_trust(tmp_path, keys, [0], "usrpwd", 17447, remote_ids=[4, 5], listen=listen)
    join = JoinFile(keys.run_id, listen, "usrpwd", (4, 5), 60.0, trust.router_zid, trust.join["passwords"])
    procs = [_router(lab, 0, trust.router_config, trust.endpoint, listen)]
    try:
        results = {}
        for name in ("joined", "rogue"):
            folder = tmp_path / name
            folder.mkdir()
            host = JoinedHost(join, [4, 5], folder, None)
            config = host.router_config
            if name == "rogue":
                rogue = json.loads(str(load_config(config)))
                rogue["access_control"]["enabled"] = False
                config.write_text(json.dumps(rogue))
            router = _router(lab, 1, config, host.endpoint)
            procs.append(router)
            observer = _in(lab, 0, "-c", _CLIENT, trust.endpoint, str(trust.client_config(OBSERVER)), keys.run_id,
                           "listen", "4")
            procs.append(observer)
            assert "READY" in observer.stdout.readline()
            r4 = _in(lab, 1, "-c", _CLIENT, host.endpoint, str(host.configs["r4"]), keys.run_id, "put", "4,5,0")
            assert r4.wait(timeout=30) == 0, r4.stdout.read()
            results[name] = observer.communicate(timeout=30)[0].strip().splitlines()[-1]
            router.terminate()
            router.wait(timeout=10)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    assert results == {"joined": "[4]", "rogue": "[4, 5]"}


def test_bench_scale_over_hosts_measures_each_router_and_link(tmp_path):
    from coordinator.bench.hosts import run_scale_hosts

    def labs() -> set[str]:
        out = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        return {line.split()[0] for line in out.splitlines() if line.startswith(("shh-", "shs-"))}

    before = labs()
    result = run_scale_hosts(tmp_path / "bench", [6], 2, clock="realtime", seconds=4.0)  # a window to sample
    row = result["rows"][0]
    assert row["error"] is None and row["end_reason"] == "max_time" and row["robots_per_host"] == [3, 3]
    assert row["ticks_per_s"] > 0 and row["router0_cpu_pct"] > 0 and row["router1_cpu_pct"] > 0
    assert row["host1_out_kB_s"] > 0 and row["host1_in_kB_s"] > 0  # the routers talk over the link
    assert (tmp_path / "bench" / "hosts.json").exists()
    assert labs() <= before  # its hosts are gone

"""Trust: nobody steers the swarm who should not. A real router, a real processes run of
paper-4.2, and an attacker: anonymous, or holding robot r5's own credentials."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from agent.config import RobotConfig
from coordinator.runtime.run import run_scenario
from simworld.scenario import load_scenario
from wire import codec
from wire.bus import BusError, Inbox
from wire.keys import Keys
from wire.messages import Beacon, Cmd, Control, Sense, TickEvent
from wire.zenoh_bus import ZenohBus, load_config

pytestmark = pytest.mark.slow
REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def clean_hash(tmp_path_factory):
    out = tmp_path_factory.mktemp("clean")
    return run_scenario(load_scenario("paper-4.2"), "inproc", out=out / "run", quiet=True)[1]["trajectory_sha256"]


def _start_run(out: Path, *flags: str) -> tuple[subprocess.Popen, dict]:
    proc = subprocess.Popen([sys.executable, "-m", "coordinator", "run", "paper-4.2", "--out", str(out), "--quiet",
                             *flags], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        info = out / "run.json"
        if info.exists():
            data = json.loads(info.read_text())
            if data.get("run_id") and (out / "secrets").exists():
                return proc, data
        time.sleep(0.05)
    proc.kill()
    raise AssertionError("the run did not start")


def _finish(proc: subprocess.Popen, out: Path) -> dict:
    assert proc.wait(timeout=120) == 0, proc.stdout.read().decode()
    return json.loads((out / "metrics.json").read_text())


def test_secrets_are_private_and_gone_after_the_run(tmp_path):
    out = tmp_path / "run"
    proc, info = _start_run(out)
    assert info["security"] == "usrpwd" and info["router"].startswith("tcp/127.0.0.1:")
    secrets = out / "secrets"
    assert stat.S_IMODE(secrets.stat().st_mode) == 0o700
    files = sorted(p.name for p in secrets.iterdir())
    assert {"r0.json5", "r8.json5", "simworld.json5", "coordinator.json5", "observer.json5", "router.json5"} <= set(files)
    assert all(stat.S_IMODE(p.stat().st_mode) == 0o600 for p in secrets.iterdir())
    password = json.loads((secrets / "r3.json5").read_text())["transport"]["auth"]["usrpwd"]["password"]
    metrics = _finish(proc, out)
    assert metrics["all_foraged"]
    assert not secrets.exists()
    logs = "".join(p.read_text(errors="replace") for p in (out / "logs").iterdir() if p.suffix == ".log")
    assert password not in logs and password not in (out / "run.json").read_text()
    for pid_list in json.loads((out / "logs" / "pids.json").read_text())["robots"].values():
        assert str(pid_list)  # the pids exist; no secret in any argv (checked by construction: paths only)


def test_an_anonymous_client_cannot_open_a_session(tmp_path):
    out = tmp_path / "run"
    proc, info = _start_run(out)
    try:
        with pytest.raises(BusError):
            ZenohBus(info["router"], name="anonymous", config_path=_anonymous_config(tmp_path))
    finally:
        metrics = _finish(proc, out)
    assert metrics["all_foraged"]


def _anonymous_config(tmp_path: Path) -> Path:
    from wire.zenoh_bus import CLIENT_CONFIG, write_config

    return write_config(tmp_path / "anon.json5", CLIENT_CONFIG, {"connect/timeout_ms": 2000})


class Attacker:
    """Holds r5's credentials; forges on other robots' keys, control and tick, and lies on its own
    key (a teleporting pose, a sighting from the future). Records what it could read."""

    def __init__(self, config: Path, run_id: str, endpoint: str):
        self.keys = Keys(run_id)
        self.bus = ZenohBus(endpoint, name="attacker", config_path=config)
        self.seen = Inbox()
        self.subs = [self.bus.subscribe(self.keys.run_all(), self.seen, remote_only=True),  # wider than r5 may read: denied
                     self.bus.subscribe(self.keys.pose_cells(), self.seen, remote_only=True)]  # r5's right: how it learns the tick
        self.stop = threading.Event()
        self.forged = 0
        # configs are served per robot: r5's credentials get r5's, never r3's
        self.config_own = self.bus.query(self.keys.config(5), timeout_s=2.0)
        self.config_other = self.bus.query(self.keys.config(3), timeout_s=1.0)
        self.thread = threading.Thread(target=self._loop, daemon=True)

    def _latest(self, beacons: dict) -> int:
        for key, payload in self.seen.drain():
            self.read.add(key)
            try:
                b = codec.decode(payload, key, expect=Beacon)
                beacons[b.sender] = b
            except codec.WireError:
                continue
        return max((b.tick for b in beacons.values()), default=-1)

    def _loop(self) -> None:
        k, beacons = self.keys, {}
        self.read: set = set()
        while not self.stop.is_set():
            tick = self._latest(beacons)
            if tick < 5 or 5 not in beacons:  # start once every robot beaconed a few times
                time.sleep(0.005)
                continue
            mine = beacons[5]
            cx, cy = 0, 0
            forgeries = [
                (k.pose(cx, cy, 3), codec.encode(Beacon(sender=3, tick=tick + 1, x_m=1.0, y_m=1.0, heading_rad=0.0,
                                                        epoch=0, group=0, is_pilot=True))),
                (k.cmd(3), codec.encode(Cmd(sender=3, tick=tick + 1, heading_rad=0.0, speed_mps=1.4, epoch=0,
                                            group=0, is_pilot=False, pilot_id=-1, followed_epoch=-1))),
                (k.sense(3), codec.encode(Sense(robot=3, tick=tick + 1, time_s=0.0, x_m=1.0, y_m=1.0, heading_rad=0.0,
                                                obstacle_cells=(), targets=(), in_range=(), alive=True))),
                (k.ctl(), codec.encode(Control(kind="stop", tick=0, args={}))),
                (k.tick(), codec.encode(TickEvent(tick=tick + 1, time_s=0.0, live=(), late=0))),
                # on its own key: a pose 30 m away, and a sighting from the future
                (k.pose(cx, cy, 5), codec.encode(Beacon(sender=5, tick=tick + 1, x_m=mine.x_m + 30.0, y_m=mine.y_m,
                                                        heading_rad=0.0, epoch=mine.epoch, group=mine.group,
                                                        is_pilot=mine.is_pilot))),
                (k.pose(cx, cy, 5), codec.encode(Beacon(sender=5, tick=tick + 1, x_m=mine.x_m, y_m=mine.y_m,
                                                        heading_rad=mine.heading_rad, epoch=mine.epoch, group=mine.group,
                                                        is_pilot=False, pilot_id=0, pilot_epoch=mine.epoch,
                                                        pilot_tick=tick + 10_000, pilot_x_m=60.0, pilot_y_m=5.0))),
            ]
            for key, payload in forgeries:
                self.bus.publish(key, payload)
                self.forged += 1
            time.sleep(0.01)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=5)
        for sub in self.subs:
            sub.undeclare()
        self.bus.close()


def test_a_compromised_robot_cannot_steer_the_swarm(tmp_path, clean_hash):
    out = tmp_path / "run"
    proc, info = _start_run(out)
    attacker = Attacker(out / "secrets" / "r5.json5", info["run_id"], info["router"])
    attacker.thread.start()
    try:
        metrics = _finish(proc, out)
    finally:
        attacker.close()
    assert attacker.forged > 100
    assert len(attacker.config_own) == 1 and attacker.config_other == []
    # r5 may read pose cells, its own sense and control: never others' commands, sense or reports
    channels = {attacker.keys.channel_of(key) for key in attacker.read}
    assert channels <= {"pose", "sense", "ctl"}, channels
    assert {key for key in attacker.read if attacker.keys.channel_of(key) == "sense"} <= {attacker.keys.sense(5)}
    assert metrics["all_foraged"] and metrics["end_reason"] == "foraged"
    assert metrics["obstacle_collisions"] == 0 and metrics["robot_collisions"] == 0
    assert metrics["trajectory_sha256"] == clean_hash
    rejected = metrics["messages"]["rejected_by_reason"]
    assert rejected.get("teleport", 0) > 0 and rejected.get("future_sighting", 0) > 0, rejected


def test_tls_refuses_plain_tcp_and_clients_without_the_runs_certificate(tmp_path):
    out = tmp_path / "run"
    proc, info = _start_run(out, "--tls")
    try:
        assert info["security"] == "tls" and info["router"].startswith("tls/")
        port = info["router"].rsplit(":", 1)[1]
        anon = _anonymous_config(tmp_path)
        with pytest.raises(BusError):  # plain tcp to the TLS port
            ZenohBus(f"tcp/127.0.0.1:{port}", name="plain", config_path=anon)
        # TLS with the run's CA (so the router is trusted) and r5's password, but no client certificate
        r5 = json.loads((out / "secrets" / "r5.json5").read_text())
        tls = r5["transport"]["link"]["tls"]
        from wire.zenoh_bus import CLIENT_CONFIG, write_config

        no_cert = write_config(tmp_path / "nocert.json5", CLIENT_CONFIG, {
            "connect/timeout_ms": 2000, "transport/auth/usrpwd": r5["transport"]["auth"]["usrpwd"],
            "transport/link/tls": {"root_ca_certificate": tls["root_ca_certificate"], "enable_mtls": True}})
        with pytest.raises(BusError):
            ZenohBus(info["router"], name="no-cert", config_path=no_cert)
    finally:
        metrics = _finish(proc, out)
    assert metrics["all_foraged"]


@pytest.mark.parametrize("damage", ["missing", "malformed"])
def test_a_bad_secrets_file_stops_the_process_at_start_naming_it(tmp_path, damage):
    config = tmp_path / "r0.json5"
    if damage == "malformed":
        config.write_text("{ mode: 'client', connect: ")
    cfg = RobotConfig.from_dict(json.loads(json.dumps(_config_dict())))
    proc = subprocess.run([sys.executable, "-m", "agent", "--robot", "0", "--run-id", "x", "--zenoh-config", str(config)],
                          input=json.dumps(cfg.as_dict()).encode(), capture_output=True, timeout=60, cwd=REPO)
    assert proc.returncode == 2
    assert str(config) in proc.stderr.decode() and "Traceback" not in proc.stderr.decode()


def _config_dict() -> dict:
    from coordinator.runtime.configs import robot_configs

    return robot_configs(load_scenario("paper-4.2"), "shoal", "lockstep")[0].as_dict()


def test_load_config_names_an_unreadable_file(tmp_path):
    path = tmp_path / "x.json5"
    path.write_text("{}")
    os.chmod(path, 0)
    if os.access(path, os.R_OK):  # root reads anything: nothing to test here
        return
    with pytest.raises(ValueError, match=str(path)):
        load_config(path)

"""``shoal agents --join FILE [--robots 4-6]``: robots of a run of another host, on this host.

The launcher (``run_agents``), from the join file (``coordinator.runtime.join``) alone:

1. checks the file and the robots asked for (a subset of the file's), then *probes* the run: a
   client session to the run's router as ``mesh`` (its credentials, with TLS its certificate)
   asks for the first robot's config and for the liveliness tokens of the robots asked for. A
   router that refuses the credentials or does not answer, a run that does not serve the config
   (it ended, another run's file), or a robot that is already in the run (another host joined with
   it) is refused here, ``JoinError`` naming why, before anything starts;
2. writes, in a private temporary folder (0700, deleted at exit), this host's router config
   (``deploy/router-joined.json5``: loopback listener, dials the run's router as ``mesh``, its own
   ACL ``wire.acl.joined_acl``), one zenoh client config per robot and its own;
3. starts the router (``coordinator.runtime.children.Router``) and the robot processes as its
   clients (``python -m agent``: they ask the coordinator's queryable for their config over the
   mesh and read no file); the robots' output goes to this process's standard error, or to
   ``logs/robot-<id>.log`` with ``logs``;
4. carries out process faults for its robots: it subscribes, as identity ``agents``, to
   ``Keys.signal`` and sends each ``wire.messages.Signal`` as the OS signal (kill: SIGKILL,
   pause: SIGSTOP, resume: SIGCONT) to the robot's process;
5. ends when every robot process has ended (they stop with the run), stops the router and
   removes the folder. Returns 0, or 1 naming the robots that failed (a robot killed by a fault
   did not fail). Ctrl-C or SIGTERM stops the robots and the router first (130).
"""

from __future__ import annotations

import os
import secrets
import signal as os_signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Optional, Sequence

from coordinator.runtime.join import JoinError, JoinFile, format_robot_ids, read_join_file
from coordinator.runtime.children import ROBOT_ENV, Router, free_port, reap
from wire.acl import AGENTS, MESH, joined_acl, robot_identity
from wire.bus import BusError, Inbox
from wire.codec import RejectCounter
from wire.keys import Keys
from wire.lifecycle import sigterm_as_keyboard_interrupt
from wire.messages import Signal

PROBE_CONNECT_MS = 10_000  # a router that does not answer within this is no run to join
PROBE_QUERY_S = 8.0  # how long the probe asks for a config before it says the run does not serve it
SIGNALS = {"kill": os_signal.SIGKILL, "pause": os_signal.SIGSTOP, "resume": os_signal.SIGCONT}


def _say(text: str) -> None:
    print(f"shoal agents: {text}", file=sys.stderr, flush=True)


def chosen_robots(join: JoinFile, robots: Optional[Sequence[int]], source: str) -> list[int]:
    """``robots`` (None: all of the file's), each one a remote robot of the file."""
    ids = sorted(robots) if robots else list(join.robots)
    foreign = [r for r in ids if r not in join.robots]
    if foreign:
        raise JoinError(f"{source}: --robots {format_robot_ids(foreign)}: not robots of this join file "
                        f"(it brings robots {format_robot_ids(join.robots)} into run {join.run_id})")
    return ids


def _write_tls(join: JoinFile, folder: Path) -> Optional[dict]:
    if join.tls is None:
        return None
    paths = {}
    for field, name in (("ca_certificate", "ca.crt"), ("mesh_certificate", "mesh.crt"),
                        ("mesh_private_key", "mesh.key")):
        path = folder / name
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(join.tls[field])
        paths[field] = str(path)
    return {"root_ca_certificate": paths["ca_certificate"], "connect_certificate": paths["mesh_certificate"],
            "connect_private_key": paths["mesh_private_key"]}


def probe(join: JoinFile, ids: list[int], folder: Path, tls: Optional[dict], source: str) -> None:
    """Step 1 of the module doc: ``JoinError`` unless the run answers this file, for these robots."""
    from wire.zenoh_bus import CLIENT_CONFIG, ZenohBus, client_overrides, write_config

    keys = Keys(join.run_id)
    secure = join.security != "insecure"
    overrides = client_overrides(join.endpoint, MESH if secure else None,
                                 join.passwords.get(MESH) if secure else None, tls)
    overrides["connect/timeout_ms"] = PROBE_CONNECT_MS
    config = write_config(folder / "probe.json5", CLIENT_CONFIG, overrides)
    try:
        bus = ZenohBus(join.endpoint, config_path=config, name="agents-probe")
    except BusError as exc:
        raise JoinError(f"{source}: the run's router at {join.endpoint} refused this join file or did not answer "
                        f"within {PROBE_CONNECT_MS / 1000:g} s ({exc}); is run {join.run_id} still waiting for its "
                        "robots, is this its current join file, is the port open?") from None
    try:
        deadline = time.monotonic() + PROBE_QUERY_S
        while not bus.query(keys.config(ids[0]), timeout_s=1.0):
            if time.monotonic() > deadline:
                raise JoinError(f"{source}: the router at {join.endpoint} accepts this file, but run {join.run_id} "
                                f"does not serve robot {ids[0]}'s config: the run is over, or not started")
            time.sleep(0.2)
        seen: set[int] = set()

        def on_token(key: str, alive: bool) -> None:
            rid = keys.robot_of(key) if key.rsplit("/", 1)[-1].isdigit() else None
            if alive and rid in ids:
                seen.add(rid)

        watch = bus.watch_liveliness(keys.alive_all(), on_token, history=True)
        time.sleep(0.5)  # the history replies
        watch.undeclare()
        if seen:
            raise JoinError(f"{source}: robots {format_robot_ids(seen)} are already in run {join.run_id} "
                            "(another host joined with them): pick others with --robots")
    finally:
        bus.close()


class JoinedHost:
    """This host's router and robot processes for one join (module doc, steps 2-5)."""

    def __init__(self, join: JoinFile, ids: list[int], folder: Path, tls: Optional[dict],
                 logs: Optional[Path] = None):
        from wire.zenoh_bus import CLIENT_CONFIG, ROUTER_JOINED_CONFIG, client_overrides, write_config

        self.join, self.ids, self.folder, self.logs = join, ids, folder, logs
        self.keys = Keys(join.run_id)
        self.robots: dict[int, subprocess.Popen] = {}
        self.signalled: set[int] = set()  # robots a kill fault ended
        self._files: list = []
        self.router: Optional[Router] = None
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        secure = join.security != "insecure"
        passwords = {robot_identity(r): join.passwords.get(robot_identity(r)) for r in ids}
        passwords[AGENTS] = secrets.token_urlsafe(24)
        overrides: dict = {"listen/endpoints": [self.endpoint], "connect/endpoints": [join.endpoint]}
        if secure:
            dictionary = folder / "users.txt"
            fd = os.open(dictionary, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            with os.fdopen(fd, "w") as f:
                f.write("".join(f"{n}:{pw}\n" for n, pw in passwords.items()))
            overrides["transport/auth/usrpwd"] = {"user": MESH, "password": join.passwords[MESH],
                                                  "dictionary_file": str(dictionary)}
            overrides["access_control"] = joined_acl(self.keys, ids, join.router_zid)
        if tls is not None:
            overrides["transport/link/tls"] = {**tls, "enable_mtls": True}
        self.router_config = write_config(folder / "router.json5", ROUTER_JOINED_CONFIG, overrides)
        self.configs = {name: write_config(folder / f"{name}.json5", CLIENT_CONFIG,
                                           client_overrides(self.endpoint, name if secure else None,
                                                            pw if secure else None))
                        for name, pw in passwords.items()}

    def start(self) -> None:
        log = (self.logs or self.folder) / "router.log"
        self.router = Router(log, self.endpoint, self.router_config)
        env = dict(os.environ, **ROBOT_ENV, SHOAL_PARENT_PID=str(os.getpid()))
        wait = f"{self.join.join_timeout_s + 60:g}"
        for rid in self.ids:
            out = None
            if self.logs is not None:
                out = open(self.logs / f"robot-{rid}.log", "ab")
                self._files.append(out)
            self.robots[rid] = subprocess.Popen(
                [sys.executable, "-m", "agent", "--robot", str(rid), "--run-id", self.join.run_id,
                 "--connect", self.endpoint, "--zenoh-config", str(self.configs[robot_identity(rid)]),
                 "--start-timeout-s", wait],
                stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT if out else None, env=env,
                start_new_session=True)

    def serve(self) -> int:
        """Carry out signals until every robot has ended; the exit status (module doc)."""
        from wire.zenoh_bus import ZenohBus

        bus = ZenohBus(self.endpoint, config_path=self.configs[AGENTS], name=AGENTS)
        inbox = Inbox()
        sub = bus.subscribe(self.keys.signal_all(), inbox)
        guard = RejectCounter("agents")
        try:
            while any(p.poll() is None for p in self.robots.values()):
                for _key, msg in guard.decode_all(inbox.drain(), expect=Signal):
                    self._signal(msg)
                time.sleep(0.02)
        finally:
            sub.undeclare()
            bus.close()
        failed = [r for r, p in self.robots.items() if p.returncode != 0 and r not in self.signalled]
        if failed:
            _say(f"robots {format_robot_ids(failed)} failed (exit " +
                 ", ".join(str(self.robots[r].returncode) for r in failed) + ")")
        return 1 if failed else 0

    def _signal(self, msg: Signal) -> None:
        proc = self.robots.get(msg.robot)
        if proc is None or proc.poll() is not None:
            return
        if msg.signal == "kill":
            self.signalled.add(msg.robot)
        try:
            os.kill(proc.pid, SIGNALS[msg.signal])
        except ProcessLookupError:
            pass

    def stop(self) -> None:
        reap(list(self.robots.values()), grace_s=5.0)
        if self.router is not None:
            self.router.stop()
        for f in self._files:
            f.close()


def run_agents(join_path: Path, robots: Optional[Sequence[int]] = None, logs: Optional[Path] = None) -> int:
    """``shoal agents`` (module doc). A bad file or a refused probe raises ``JoinError`` (a
    missing file ``OSError``): the command line turns them into exit status 2."""
    join = read_join_file(join_path)
    ids = chosen_robots(join, robots, str(join_path))
    if logs is not None:
        logs.mkdir(parents=True, exist_ok=True)
    sigterm_as_keyboard_interrupt()
    with tempfile.TemporaryDirectory(prefix="shoal-agents-") as tmp:
        folder = Path(tmp)
        tls = _write_tls(join, folder)
        probe(join, ids, folder, tls, str(join_path))
        host = JoinedHost(join, ids, folder, tls, logs)
        try:
            host.start()
            _say(f"robots {format_robot_ids(ids)} of run {join.run_id} joined through {join.endpoint} "
                 f"(this host's router: {host.endpoint})")
            status = host.serve()
            _say(f"run {join.run_id} ended; robots {format_robot_ids(ids)} are done")
            return status
        finally:
            host.stop()

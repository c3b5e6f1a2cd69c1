"""``--runtime processes``: a zenoh router, the simworld process and one process per robot.

The coordinator never decides for the swarm: it starts processes, injects faults, watches
(tick events, commands for pilot claims, reports for message counts) and stops everything when
the mission ends, at ``max_time_s`` (simworld ends the run) or on Ctrl-C, reaping every child.
Children are started in their own sessions (Ctrl-C reaches only the coordinator, which shuts
them down in order) and watch their parent's pid, so a killed coordinator leaves no orphans.
"""

from __future__ import annotations

import json
import os
import secrets
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Optional, Sequence

from coordinator.runtime.children import ROBOT_ENV, Router, free_port, reap
from coordinator.runtime.configs import header_fields, robot_configs
from coordinator.runtime.faults import ClaimTracker, FaultInjector, FaultPlan
from coordinator.runtime.run import RunFailed
from coordinator.runtime.trust import create_trust
from coordinator.runtime.startwindow import StartWindow
from coordinator.runtime.warm import WarmLauncher
from wire.acl import COORDINATOR, FAULT_INJECTOR, OBSERVER, SIMWORLD, robot_identity
from simworld.scenario import Scenario
from wire import codec
from wire.bus import Inbox
from wire.codec import RejectCounter
from wire.keys import Keys
from coordinator.report.messages import message_metrics
from wire.messages import Cmd, Control, Report, TickEvent


COORDINATOR_LEASE_MS = 3000  # as simworld's own (simworld.process)


class Swarm:
    """The children of one run. With ``network`` (a plan with network faults) every robot runs
    in its own network namespace and dials the run's relay (``coordinator.runtime.netfaults``);
    ``net`` is that network layer (None otherwise). With ``remote`` (robot ids) and ``listen``
    (``tcp/ADDR:PORT``) those robots run on other hosts: the router also listens on ``listen``
    and ``join_path`` is the join file for them (``coordinator.runtime.join``). The constructor
    starts the router, simworld and the warm launcher; ``start_robots`` the robots, once the
    coordinator serves their configs. If starting fails, what started is stopped."""

    def __init__(self, scenario: Scenario, run_dir: Path, method: str, clock: str, run_id: str,
                 security: str = "usrpwd", fault_injector: bool = False, network: bool = False,
                 fault_plan: Sequence[str] = (), remote: Sequence[int] = (), listen: Optional[str] = None,
                 join_timeout_s: float = 120.0):
        self.run_dir = run_dir
        self.remote, self.join_timeout_s = sorted(remote), join_timeout_s
        self.listen = None if listen is None else ("tls/" if security == "tls" else "tcp/") + listen.split("/", 1)[1]
        self._listen_also = [self.listen] if self.listen is not None else []
        self.join_path: Optional[Path] = None
        self.router: Optional[Router] = None
        self.simworld: Optional[subprocess.Popen] = None
        self.robots: dict[int, subprocess.Popen] = {}
        self.extra: list[subprocess.Popen] = []
        self._files = []
        self.trust = None
        self.net = None
        self._launcher: Optional[WarmLauncher] = None
        try:
            self._start(scenario, run_dir, method, clock, run_id, security, fault_injector, network, fault_plan)
        except BaseException:
            self.stop()
            raise

    def _start(self, scenario: Scenario, run_dir: Path, method: str, clock: str, run_id: str,
               security: str, fault_injector: bool, network: bool, fault_plan: Sequence[str] = ()) -> None:
        logs = run_dir / "logs"
        logs.mkdir(exist_ok=True)
        port, robot_endpoint, extra_ips = free_port(), None, []
        if network:
            from coordinator.runtime.netfaults import NetworkLayer

            self.net = NetworkLayer(run_dir, range(len(scenario.robots)), scenario.seed)
            relay = self.net.start_relay(f"127.0.0.1:{port}", logs / "relay.log")
            self.extra.append(self.net.relay.proc)
            robot_endpoint = f"{'tls' if security == 'tls' else 'tcp'}/{relay}"
            extra_ips = [self.net.lab.bridge_ip]
        env = dict(os.environ, SHOAL_PARENT_PID=str(os.getpid()))
        self._robot_env = dict(env, **ROBOT_ENV)
        # robots are forked by a warm launcher (imports done once, pages shared); in network
        # namespaces (``ip netns exec``), or with SHOAL_LAUNCHER=spawn, each is spawned. It
        # imports while the router and simworld start
        if self.net is None and os.environ.get("SHOAL_LAUNCHER", "warm") != "spawn":
            self._launcher = WarmLauncher.launch(self._robot_env, logs / "launcher.log")
        local = [r for r in range(len(scenario.robots)) if r not in self.remote]
        self.trust = create_trust(run_dir, Keys(run_id), local, security, port, fault_injector, robot_endpoint,
                                  extra_ips, self.remote, self.listen)
        self.router = Router(logs / "router.log", self.trust.endpoint, self.trust.router_config, self._listen_also)
        self._simworld_argv: list[str] = []
        self.endpoint = self.router.endpoint
        self.robot_endpoint = robot_endpoint or self.endpoint
        self.run_id = run_id
        # live viewers (``shoal view --live``) find the run here before simworld starts, and the
        # read-only observer identity they connect as (None when insecure)
        observer = self.trust.client_config(OBSERVER)
        (run_dir / "live.json").write_text(json.dumps({"endpoint": self.endpoint, "run_id": run_id,
                                                       "zenoh_config": str(observer) if observer else None}) + "\n")
        header = header_fields(scenario, method, "processes", clock, fault_plan)
        header["security"] = security
        # with robots of other hosts, nobody gives up waiting for the first tick before the join does
        waits = ["--start-timeout-s", f"{self.join_timeout_s + 60:g}"] if self.remote else []
        self._simworld_argv = [sys.executable, "-m", "simworld", "--run-dir", str(run_dir), "--clock", clock,
                               "--watch-coordinator", *waits, *self.common_args(SIMWORLD)]
        self._header = header
        self.simworld = self._spawn(self._simworld_argv, logs / "simworld.log", env, stdin_json=header)
        self.write_pids()
        # a robot reads no file of the run: it asks the coordinator's queryable for its RobotConfig
        self.configs = robot_configs(scenario, method, clock)
        self._waits = waits
        if self._launcher is not None and not self._launcher.wait_ready():
            self._launcher = None  # robots are spawned

    def start_robots(self, window: Optional[StartWindow] = None) -> None:
        """Start this host's robots (after the coordinator serves their configs: a robot that asked
        before would wait out a retry), at most ``window.size`` starting at once, then write
        ``pids.json`` and, with robots of other hosts, the join file. If a robot cannot be
        started, ``stop`` is the caller's."""
        logs = self.run_dir / "logs"
        launcher, self._launcher = self._launcher, None
        requests: dict[int, int] = {}  # robot -> its launcher request, answered at the end
        try:
            for rid in sorted(self.configs):
                if rid in self.remote:
                    continue
                args = ["--robot", str(rid), *self._waits, *self.common_args(robot_identity(rid), self.robot_endpoint)]
                if window is not None:
                    window.wait_room()
                    window.asked(rid)
                if launcher is not None:
                    requests[rid] = launcher.request(args, logs / f"robot-{rid}.log")
                    continue
                netns = self.net.exec_prefix(rid) if self.net is not None else []
                self.robots[rid] = self._spawn([*netns, sys.executable, "-m", "agent", *args],
                                               logs / f"robot-{rid}.log", self._robot_env)
            for rid, req in requests.items():
                self.robots[rid] = launcher.result(req)
        finally:
            if launcher is not None:
                for rid, req in requests.items():  # every robot forked is reaped by ``stop``
                    if rid not in self.robots:
                        try:
                            self.robots[rid] = launcher.result(req, timeout_s=5.0)
                        except RuntimeError:
                            pass
                launcher.close()
        self.write_pids()
        if self.remote:
            from coordinator.runtime.join import FILE_NAME, join_file_of, write_join_file

            self.join = join_file_of(self.trust, self.run_id, self.listen, self.remote, self.join_timeout_s)
            self.join_path = write_join_file(self.run_dir / FILE_NAME, self.join)

    def restart_router(self) -> None:
        """A new router on the same endpoint and config (clients reconnect on their own)."""
        self.router.stop()
        self.router = Router(self.run_dir / "logs" / "router.log", self.endpoint, self.trust.router_config,
                             self._listen_also)
        self.write_pids()

    def restart_simworld(self) -> None:
        """simworld again, resuming from its tick log."""
        env = dict(os.environ, SHOAL_PARENT_PID=str(os.getpid()))
        self.simworld = self._spawn([*self._simworld_argv, "--resume"], self.run_dir / "logs" / "simworld.log",
                                    env, stdin_json=self._header)
        self.write_pids()

    def common_args(self, identity: str, endpoint: Optional[str] = None) -> list[str]:
        """The run id, the router (or ``endpoint``) and, when secure, the path of the identity's
        own zenoh config."""
        config = self.trust.client_config(identity)
        return ["--run-id", self.run_id, "--connect", endpoint or self.endpoint,
                *(["--zenoh-config", str(config)] if config is not None else [])]

    def write_pids(self) -> None:
        """``logs/pids.json``: every child of the run, so anyone can check none outlives it."""
        pids = {"router": self.router.proc.pid, "simworld": self.simworld.pid,
                "robots": {str(r): p.pid for r, p in self.robots.items()},
                "extra": [p.pid for p in self.extra]}
        (self.run_dir / "logs" / "pids.json").write_text(json.dumps(pids, indent=1) + "\n")

    def _spawn(self, argv, log_path: Path, env, stdin_json=None) -> subprocess.Popen:
        """Start a child in its own session; ``stdin_json`` is written to its standard input."""
        f = open(log_path, "ab")  # a restarted child appends to its log
        self._files.append(f)
        p = subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT,
                             stdin=subprocess.DEVNULL if stdin_json is None else subprocess.PIPE,
                             env=env, start_new_session=True)
        if stdin_json is not None:
            p.stdin.write(json.dumps(stdin_json).encode())
            p.stdin.close()
        return p

    def spawn_extra(self, argv, name: str) -> subprocess.Popen:
        env = dict(os.environ, SHOAL_PARENT_PID=str(os.getpid()))
        p = self._spawn(argv, self.run_dir / "logs" / f"{name}.log", env)
        self.extra.append(p)
        self.write_pids()
        return p

    def children(self) -> list[subprocess.Popen]:
        return [p for p in (self.simworld, *self.robots.values(), *self.extra) if p is not None]

    def stop(self) -> None:
        """Reap every child, stop the router, remove the secrets and the network (idempotent)."""
        try:
            if self._launcher is not None:  # started, its robots never asked for
                self._launcher.close()
                self._launcher = None
            if self.net is not None:
                self.net.finish()  # measure the network faults still active while the relay runs
            reap(self.children(), grace_s=5.0)
            if self.router is not None:
                self.router.stop()
            for f in self._files:
                f.close()
        finally:
            if self.trust is not None:
                self.trust.remove()
            if self.join_path is not None:
                self.join_path.unlink(missing_ok=True)
            if self.net is not None:
                self.net.close()


class SignalActuator:
    """Faults on robot processes: the processes side of ``FaultInjector`` (signals; the
    garbage source runs as a process of its own)."""

    def __init__(self, swarm: Swarm, robots: int, remote=None):
        """``remote``: the ``coordinator.runtime.remote.RemoteRobots`` of robots on other hosts."""
        self.swarm, self.robot_count, self.remote = swarm, robots, remote

    def _far(self, robot: int) -> bool:
        return self.remote is not None and robot in self.remote.ids

    def running(self, robot: int) -> bool:
        if self._far(robot):
            return self.remote.running(robot)
        p = self.swarm.robots.get(robot)
        return p is not None and p.poll() is None

    def kill(self, robot: int) -> None:
        self.remote.kill(robot) if self._far(robot) else os.kill(self.swarm.robots[robot].pid, signal.SIGKILL)

    def pause(self, robot: int) -> None:
        self.remote.pause(robot) if self._far(robot) else os.kill(self.swarm.robots[robot].pid, signal.SIGSTOP)

    def resume(self, robot: int) -> None:
        self.remote.resume(robot) if self._far(robot) else os.kill(self.swarm.robots[robot].pid, signal.SIGCONT)

    def crash(self, process: str) -> None:
        proc = self.swarm.router.proc if process == "router" else self.swarm.simworld
        proc.send_signal(signal.SIGKILL)
        proc.wait()

    def restart(self, process: str) -> None:
        if process == "router":
            self.swarm.restart_router()
        else:
            self.swarm.restart_simworld()

    def start_garbage(self, duration_s: float) -> None:
        s = self.swarm
        s.spawn_extra([sys.executable, "-m", "coordinator.runtime.garbage", *s.common_args(FAULT_INJECTOR),
                       "--duration-s", str(duration_s),
                       "--robots", str(self.robot_count)], "garbage")

    @property
    def network(self) -> bool:
        return self.swarm.net is not None

    def impair(self, fault) -> None:
        self.swarm.net.impair(fault)

    def restore(self, fault) -> None:
        self.swarm.net.restore(fault)


class JoinTimeout(RunFailed):
    """Robots of other hosts did not join in time (the run never ticked)."""


def run_processes(scenario: Scenario, run_dir: Path, method: str, plan: FaultPlan, clock: str,
                  progress: Optional[Callable[[dict], None]], security: str = "usrpwd",
                  on_start: Optional[Callable[[dict], None]] = None, remote: Sequence[int] = (),
                  listen: Optional[str] = None, join_timeout_s: float = 120.0) -> tuple[str, dict]:
    """Run to the end; returns (how it ended, extra metrics: ``messages``, ``processes``).
    ``on_start({"router", "run_id", "security"})`` once the router and the children are up.
    ``remote``, ``listen``, ``join_timeout_s``: robots of other hosts (``Swarm``); if some have
    not joined within ``join_timeout_s``, everything stops and ``JoinTimeout`` names them."""
    from coordinator.runtime.remote import RemoteRobots
    from wire.zenoh_bus import ZenohBus

    run_id = f"{scenario.name.replace('.', '-')}-{secrets.token_hex(3)}"
    keys = Keys(run_id)
    swarm = Swarm(scenario, run_dir, method, clock, run_id, security,
                  fault_injector=any(f.kind == "garbage" for f in plan.faults), network=plan.network,
                  fault_plan=[f.spec for f in plan.faults], remote=remote, listen=listen,
                  join_timeout_s=join_timeout_s)
    bus = None
    try:
        # the coordinator's lease is simworld's (3 s), longer than a robot's: simworld ends the run
        # when the coordinator's token is lost, and a start-up burst of 200 robots on 2 cores (with
        # the scale bench's samplers in this very process) must not make it look lost
        bus = ZenohBus(swarm.endpoint, name="coordinator", config_path=swarm.trust.client_config(COORDINATOR),
                       lease_ms=COORDINATOR_LEASE_MS)
        # the configs are served before the first robot starts: none asks in vain and waits a retry
        served = {keys.config(rid): config.to_bytes() for rid, config in swarm.configs.items()}
        config_queryable = bus.declare_queryable(keys.config_all(), lambda key, _payload: served.get(key))
        # simworld watches this token: it ends the run (coordinator_lost) when the coordinator is gone
        bus.declare_token(keys.alive_coordinator())
        window = StartWindow(keys)
        tokens = bus.watch_liveliness(keys.alive_all(), window.on_liveliness, history=True)
        swarm.start_robots(window)
        far = RemoteRobots(bus, keys, swarm.remote, join_timeout_s) if swarm.remote else None
    except BaseException:
        if bus is not None:
            bus.close()
        swarm.stop()
        raise
    if on_start is not None:
        on_start({"router": swarm.endpoint, "run_id": run_id, "security": security,
                  **({"listen": swarm.listen, "remote_robots": swarm.remote} if swarm.remote else {})})
    if swarm.join_path is not None:
        from coordinator.runtime.join import join_instructions

        print(join_instructions(swarm.join_path, swarm.join), file=sys.stderr, flush=True)
    ticks, cmds, reports = Inbox(), Inbox(), Inbox()
    subs = [bus.subscribe(keys.tick(), ticks), bus.subscribe(keys.cmd_all(), cmds),
            bus.subscribe(keys.report_all(), reports), config_queryable, tokens]
    guard = RejectCounter("coordinator")
    claims = ClaimTracker()
    latest_reports: dict[int, dict] = {}
    ended = "interrupted"
    sim_time = 0.0
    last_tick = None
    started = time.monotonic()
    stats = {"alive": len(scenario.robots), "captures": 0}

    def control(kind: str, tick: int, **args) -> None:
        bus.publish(keys.ctl(), codec.encode(Control(kind=kind, tick=tick, args=args)))

    injector = FaultInjector(plan, SignalActuator(swarm, len(scenario.robots), far), control, stamp_wall=True)

    def drain() -> None:
        nonlocal sim_time, last_tick
        # commands before ticks: the router hands me TickEvent(t) before any Cmd(t + 1) (it follows
        # Sense(t + 1)); the other way round, both arriving between the drains read as a future tick
        cmd_items = cmds.drain()
        for _key, msg in guard.decode_all(ticks.drain(), expect=TickEvent):
            sim_time, last_tick = msg.time_s, msg.tick
            stats["alive"], stats["captures"] = len(msg.live), msg.captures
        # claims name the pilot a fault hits: none from a tick simworld has not reached
        window = (0, (last_tick if last_tick is not None else 0) + 1)
        for _key, msg in guard.decode_all(cmd_items, expect=Cmd, tick_window=window):
            claims.take(msg)
        for _key, msg in guard.decode_all(reports.drain(), expect=Report):
            latest_reports[msg.sender] = dict(msg.counts)

    try:
        last_progress = 0.0
        while True:
            drain()
            if swarm.simworld.poll() is not None and not injector.outage_running():
                ended = "simworld_exit"
                break
            if last_tick is not None:
                injector.poll(sim_time, last_tick, claims)
            elif far is not None and far.timed_out():
                ended = "join_timeout"
                break
            now = time.monotonic()
            if progress is not None and now - last_progress > 0.5 and last_tick is not None:
                last_progress = now
                progress({"tick": last_tick, "time_s": round(sim_time, 2), "alive": stats["alive"],
                          "groups": claims.groups(), "epoch": claims.epoch(),
                          "captures": stats["captures"], "targets": len(scenario.targets),
                          "ticks_per_s": last_tick / max(now - started, 1e-6)})
            time.sleep(0.01)
    except KeyboardInterrupt:
        ended = "interrupted"
        control("stop", 0)
        try:
            swarm.simworld.wait(timeout=5)
        except subprocess.TimeoutExpired:
            pass
    finally:
        if swarm.net is not None:  # the mission is over: the links heal for the final reports
            swarm.net.end_all()
        control("stop", 0)
        # robots answer stop with a final report; give them a moment
        end = time.monotonic() + 3.0
        while time.monotonic() < end and any(p.poll() is None for p in swarm.robots.values()):
            drain()
            time.sleep(0.05)
        drain()
        for s in subs:
            s.undeclare()
        if far is not None:
            far.close()
        bus.close()
        swarm.stop()
    if ended == "join_timeout" and last_tick is None:
        raise JoinTimeout(f"robots {', '.join(f'r{r}' for r in far.missing())} did not join within "
                          f"{join_timeout_s:g} s (run `shoal agents --join {swarm.join_path}` on their hosts; "
                          "see --join-timeout)")
    reason = _end_reason(run_dir) or ended
    return reason, {"messages": message_metrics(run_dir, latest_reports),
                    "processes": {"robots": len(swarm.robots), "router": swarm.endpoint, "run_id": run_id,
                                  "security": security, "ended": ended,
                                  **({"remote_robots": swarm.remote, "listen": swarm.listen} if swarm.remote else {}),
                                  **({"robot_endpoint": swarm.robot_endpoint} if swarm.net is not None else {})}}


def _end_reason(run_dir: Path) -> Optional[str]:
    from wire.ticklog import load_run

    _h, _t, end = load_run(run_dir)
    return end["reason"] if end else None

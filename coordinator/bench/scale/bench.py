"""``shoal bench scale``: how the processes runtime scales with the number of robots.

For each N: a generated scenario (world 200 x 200 m, N robots placed at random in
[20, 180]^2, comm radius 25 m via ``[params] comm_radius_m``, four targets in the corners, at
least ~25 m from every robot, so nobody forages within the run and everyone keeps moving,
``max_time_s = seconds``), run through ``run_scenario(runtime="processes")`` while this module
watches from the side:

- ``coordinator.bench.scale.proc_stats.ChildSampler`` samples ``/proc`` of the router, simworld and every
  robot process every 0.05-0.25 s (CPU = utime+stime, % of one core; peak RSS = VmHWM; the
  main thread's run-queue wait from ``schedstat``);
- a passive zenoh observer on the run's router (its own client session, found from the
  children's command lines) hears ``tick`` events, so every CPU sample knows its tick, and
  every robot ``report`` (cumulative counters, every 20 ticks), so message rates can be cut to
  a steady-state window.

Steady state = ticks from ``warm_tick`` (the first report tick >= 30 % of the run) to the end.
Row keys (``scale.json`` ``rows``):

- ``ticks``: ticks integrated; ``ticks_per_s``: ticks per wall second from the first tick to
  the last (tick log ``wall_s``; startup excluded); ``ticks_per_s_steady``: the same from
  ``warm_tick``; ``startup_wall_s``: wall seconds from simworld's start to tick 0's record;
- ``late_tick_fraction``: ticks with at least one late command / ticks;
  ``late_command_fraction``: late commands / robot ticks;
- ``robot_cpu_pct_mean`` / ``_max``, ``router_cpu_pct``, ``simworld_cpu_pct``: from tick
  ``cpu_window_from_tick`` on (the steady window, or 0 for a short run); ``cpu_window_from_tick``
  None: the ticks fit between two samples and the numbers cover each process's whole life;
  ``robot_rss_mb`` (mean VmHWM, MiB) / ``robot_rss_mb_max``;
- whole-run per robot per tick (``metrics.json`` ``messages``): ``msgs_out``, ``bytes_out``,
  ``msgs_in``, ``bytes_in``, ``pose_received_per_robot_tick``, ``in_range_per_robot_tick``,
  ``gossip_bytes_per_robot_tick``, ``pose_latency_p50_ms`` / ``_p99_ms`` (a beacon's age when
  the receiving robot's loop takes it out of its inbox, not when zenoh delivered it);
- the same rates over the steady window, from the reports: ``steady_*``;
- ``robot_runqueue_wait_ms_per_tick`` / ``robot_wakeups_per_tick`` (a robot main thread's
  scheduling latency and times scheduled in, per tick; simworld's too);
- failure evidence: ``deaths`` / ``revives`` (simworld dropped a robot whose liveliness token
  vanished, and re-admitted it), ``mass_death_tick`` (half the swarm dropped in one tick: the
  signature of simworld's own zenoh session being lost), ``ticks_without_robots``,
  ``robots_exited_early`` (robot processes gone before the run ended, with their log's last line);
- context: ``machine`` (``/proc/stat`` busy / idle / steal % of both CPUs over the run, CPU
  pressure), ``other_cpu_pct`` (processes not ours), load averages, ``launch_to_first_tick_s``.

At the largest N a profile of one robot and of simworld is taken in the steady window
(``py-spy record``, if installed, plus per-thread CPU from /proc), summarised in ``profile.txt``.
Writes ``scale.json``, ``scale.png`` and ``profile.txt``; every run dir is ``<out>/n<N>/``.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Optional

from agent.core.gossip import quiet_payload_bound_bytes
from coordinator.bench.scale import proc_stats
from simworld.scenario import Scenario, load_scenario_text
from wire.bus import Inbox

WORLD_M = 200
COMM_RADIUS_M = 25.0
TARGETS = 4  # in the corners (scale_scenario)
REPORT_EVERY = 20  # agent/process.py reports every 20 ticks


def scale_scenario(n: int, seconds: float, seed: int = 11) -> Scenario:
    """N robots spread over a 200 x 200 m world, targets in the corners (far from everyone)."""
    w = WORLD_M
    text = f"""
name = "scale-{n}"
seed = {seed}
[world]
size_m = [{w}, {w}]
dt_s = 0.1
max_time_s = {float(seconds)!r}
[robots]
count = {n}
region = [20, 20, {w - 20}, {w - 20}]
[[targets]]
position = [2, 2]
[[targets]]
position = [{w - 3}, 2]
[[targets]]
position = [2, {w - 3}]
[[targets]]
position = [{w - 3}, {w - 3}]
[params]
comm_radius_m = {COMM_RADIUS_M!r}
"""
    return load_scenario_text(text, f"<bench scale n={n}>")


# ------------------------------------------------------------------------------------------------
# the side observer


class _TimedInbox(Inbox):
    """An ``Inbox`` (so ``ZenohBus`` runs its callback on zenoh's rx thread, indirect=False)
    that records ``(arrival monotonic, key, payload)`` and nothing else."""

    def __init__(self) -> None:
        super().__init__()
        self.items: list[tuple[float, str, bytes]] = []

    def put(self, key: str, payload: bytes) -> None:
        self.items.append((time.monotonic(), key, payload))


class RunObserver:
    """A passive zenoh client on the run's router: latest tick and every report, with arrival
    time; with ``timeline``, also every sense, beacon and command of the run (for
    ``tick_timeline``: one more subscriber of every message, so it perturbs the run a little)."""

    def __init__(self, timeline: bool = False) -> None:
        self.timeline = _TimedInbox() if timeline else None
        self.tick: Optional[int] = None
        self.reports: dict[int, list[tuple[float, int, dict]]] = {}
        self._bus = None
        self._subs = []
        self._lock = threading.Lock()
        self.error: Optional[str] = None

    def attach(self, sampler: proc_stats.ChildSampler) -> None:
        from wire import codec
        from wire.keys import Keys
        from wire.messages import Report, TickEvent
        from wire.zenoh_bus import ZenohBus

        keys = Keys(sampler.run_id)
        guard = codec.RejectCounter("bench-observer")

        def on_tick(key: str, payload: bytes) -> None:
            msg = guard.decode(payload, key, expect=TickEvent)
            if msg is not None and (self.tick is None or msg.tick > self.tick):
                self.tick = msg.tick

        def on_report(key: str, payload: bytes) -> None:
            msg = guard.decode(payload, key, expect=Report)
            if msg is not None:
                with self._lock:
                    self.reports.setdefault(msg.sender, []).append((time.monotonic(), msg.tick, dict(msg.counts)))

        try:
            observer = Path(sampler.run_dir) / "secrets" / "observer.json5"  # the run's read-only identity
            self._bus = ZenohBus(sampler.endpoint, name="bench-observer",
                                 config_path=observer if observer.exists() else None)
            self._subs = [self._bus.subscribe(keys.tick(), on_tick),
                          self._bus.subscribe(keys.report_all(), on_report)]
            if self.timeline is not None:
                for expr in (keys.sense_all(), keys.pose_all(), keys.cmd_all()):
                    self._subs.append(self._bus.subscribe(expr, self.timeline))
        except Exception as exc:  # the bench goes on without steady-state rates
            self.error = f"{type(exc).__name__}: {exc}"

    def close(self) -> None:
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass
        if self._bus is not None:
            self._bus.close()


# ------------------------------------------------------------------------------------------------
# profiling one robot and simworld


class Profiler:
    """From ``at_tick`` for ``duration_s``: ``py-spy record`` on simworld and on a few robots
    (``--gil``: where Python CPU goes; ``--idle --threads``, simworld and the first robot only:
    where the main thread's wall time goes), and per-thread CPU / run-queue wait from /proc."""

    def __init__(self, out_dir: Path, at_tick: int, duration_s: float = 8.0, robots: tuple = (0,)):
        self.out_dir = out_dir
        self.at_tick = at_tick
        self.duration_s = duration_s
        self.robots = robots
        self.started = False
        self.procs: list[subprocess.Popen] = []
        self.threads: dict[str, dict] = {}
        self.targets: dict[str, int] = {}
        self.notes: list[str] = []
        self._t0: dict[str, tuple[float, dict]] = {}
        self.window_s = 0.0
        self.ticks_in_window: Optional[int] = None

    @staticmethod
    def pyspy() -> Optional[str]:
        local = Path(sys.executable).parent / "py-spy"
        return str(local) if local.exists() else shutil.which("py-spy")

    def maybe_start(self, sampler: proc_stats.ChildSampler, tick: Optional[int]) -> None:
        if self.started or tick is None or tick < self.at_tick:
            return
        self.started = True
        robots = {p.robot: p.pid for p in sampler.by_role("robot")}
        sim = sampler.by_role("simworld")
        if sim:
            self.targets["simworld"] = sim[0].pid
        for r in self.robots:
            if r in robots:
                self.targets[f"robot-{r}"] = robots[r]
        pyspy = self.pyspy()
        first_robot = next((n for n in self.targets if n.startswith("robot-")), None)
        for name, pid in self.targets.items():
            self._t0[name] = (time.monotonic(), proc_stats.thread_sched(pid))
            if pyspy is None:
                continue
            modes = [("cpu", ["--gil"])]
            if name in ("simworld", first_robot):
                modes.append(("wall", ["--idle", "--threads"]))
            for mode, flags in modes:
                out = self.out_dir / f"pyspy-{name}-{mode}.txt"
                err = open(self.out_dir / f"pyspy-{name}-{mode}.log", "wb")
                self.procs.append(subprocess.Popen(
                    [pyspy, "record", "--pid", str(pid), "--duration", str(int(self.duration_s)), "--rate", "100",
                     "--format", "raw", "--nonblocking", *flags, "--output", str(out)],
                    stdout=err, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL))
                err.close()
        if pyspy is None:
            self.notes.append("py-spy not found: no stacks, per-thread CPU only")
        self._tick0 = tick
        self._sampler = sampler
        threading.Thread(target=self._snapshots, daemon=True).start()

    def _snapshots(self) -> None:
        """Per-thread counters every 0.5 s until the window ends or the processes are gone."""
        end = time.monotonic() + self.duration_s
        while True:
            time.sleep(0.5)
            if not self._snapshot() or time.monotonic() >= end:
                return

    def _snapshot(self) -> bool:
        tick1 = self._sampler.progress()
        got = False
        for name, pid in self.targets.items():
            t0, before = self._t0[name]
            after = proc_stats.thread_sched(pid)
            dt = time.monotonic() - t0
            if not after:
                continue
            got = True
            rows = {}
            for k in sorted(set(after) | set(before)):
                c0, w0, n0 = before.get(k, (0.0, 0.0, 0))
                c1, w1, n1 = after.get(k, (0.0, 0.0, 0))
                rows[k] = {"cpu_pct": round(100.0 * (c1 - c0) / dt, 2), "runq_wait_pct": round(100.0 * (w1 - w0) / dt, 2),
                           "switches_per_s": round((n1 - n0) / dt, 1)}
            self.threads[name] = rows
            self.window_s = dt
            self.ticks_in_window = (tick1 - self._tick0) if isinstance(tick1, int) else None
        return got

    def finish(self, timeout_s: float = 20.0) -> None:
        end = time.monotonic() + timeout_s
        for p in self.procs:
            try:
                p.wait(timeout=max(end - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(timeout=3)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()


def _frame_label(frame: str, line: bool = True) -> str:
    """py-spy raw frame 'func (path/to/file.py:123)' -> 'func (file.py:123)' (or 'func (file.py)')."""
    if " (" in frame and frame.endswith(")"):
        func, loc = frame.rsplit(" (", 1)
        loc = loc[:-1].rsplit("/", 1)[-1]
        if not line:
            loc = loc.rsplit(":", 1)[0]
        return f"{func} ({loc})"
    return frame


def read_pyspy(path: Path, main_thread_only: bool = False) -> list[tuple[list[str], int]]:
    """Stacks (outermost first, the thread frame removed) and sample counts of a raw file."""
    out = []
    if not path.exists():
        return out
    for line in path.read_text().splitlines():
        stack, _, n = line.rpartition(" ")
        if not stack or not n.isdigit():
            continue
        frames = stack.split(";")
        if frames and frames[0].startswith("thread ("):
            if main_thread_only and not frames[0].endswith("MainThread"):
                continue
            frames = frames[1:]
        if frames:
            out.append((frames, int(n)))
    return out


def summarise_stacks(stacks: list[tuple[list[str], int]], top: int = 12) -> list[str]:
    """Top self frames (by line) and inclusive functions of py-spy stacks, in % of samples."""
    total = sum(n for _f, n in stacks)
    if total == 0:
        return ["    (no samples)"]
    self_c: Counter = Counter()
    incl_c: Counter = Counter()
    for frames, n in stacks:
        self_c[_frame_label(frames[-1])] += n
        for f in {_frame_label(f, line=False) for f in frames}:
            incl_c[f] += n
    skip = {"<module> (__main__.py)", "_run_module_as_main (<frozen runpy>)", "_run_code (<frozen runpy>)",
            "Thread._bootstrap (threading.py)", "Thread._bootstrap_inner (threading.py)", "Thread.run (threading.py)"}
    out = [f"    {total} samples; self (leaf line):"]
    out += [f"      {100 * c / total:5.1f} %  {f}" for f, c in self_c.most_common(top)]
    out.append("    inclusive (function on the stack):")
    out += [f"      {100 * c / total:5.1f} %  {f}" for f, c in incl_c.most_common(top + len(skip)) if f not in skip][:top + 6]
    return out


def _q(xs: list[float], q: float) -> Optional[float]:
    if not xs:
        return None
    xs = sorted(xs)
    return xs[min(int(q * len(xs)), len(xs) - 1)]


def tick_timeline(items: list[tuple[float, str, bytes]], warm_tick: int) -> Optional[dict]:
    """Where a tick's wall time goes, from every sense/beacon/cmd as the observer heard it
    (beacons carry their publisher's CLOCK_MONOTONIC, so ``sense->beacon`` is exact at the
    robot end). Medians and p90 in ms over the ticks >= ``warm_tick``:

    - ``period``: first Sense(t) to first Sense(t+1);
    - ``sense_span``: first to last Sense(t) (simworld publishes them one by one);
    - ``sense_to_beacon``: a robot's Sense(t) arrival to its beacon's publication (wake-up,
      subscription moves, ``agent.beacon``);
    - ``beacon_to_cmd``: its beacon's publication to its Cmd(t) arrival (waiting for the
      neighbours' beacons, ``decide``, publish);
    - ``sense_to_cmd``: per robot, the sum of the two; ``last_cmd``: first Sense(t) to the last
      Cmd(t) (what lockstep waits for);
    - ``turnaround``: last Cmd(t) to first Sense(t+1) (simworld: integrate, log, sense_all, encode).
    """
    from wire import codec
    from wire.messages import Beacon, Cmd, Sense

    sense: dict[int, dict[int, float]] = {}
    beacon: dict[int, dict[int, float]] = {}
    cmd: dict[int, dict[int, float]] = {}
    for at, key, payload in items:
        ch = key.split("/")[3] if key.count("/") >= 3 else ""
        try:
            if ch == "sense":
                m = codec.decode(payload, key, expect=Sense)
                sense.setdefault(m.tick, {}).setdefault(m.robot, at)
            elif ch == "pose":
                b = codec.decode(payload, key, expect=Beacon)
                beacon.setdefault(b.tick, {}).setdefault(b.sender, b.sent_ns / 1e9 if b.sent_ns else at)
            elif ch == "cmd":
                m = codec.decode(payload, key, expect=Cmd)
                cmd.setdefault(m.tick, {}).setdefault(m.sender, at)
        except Exception:
            continue
    ph: dict[str, list[float]] = {k: [] for k in ("period", "sense_span", "sense_to_beacon", "beacon_to_cmd",
                                                   "sense_to_cmd", "last_cmd", "turnaround")}
    ticks = sorted(t for t in sense if t >= warm_tick and t + 1 in sense and t in cmd)
    for t in ticks:
        s0 = min(sense[t].values())
        ph["period"].append(min(sense[t + 1].values()) - s0)
        ph["sense_span"].append(max(sense[t].values()) - s0)
        for r, sa in sense[t].items():
            ba = beacon.get(t, {}).get(r)
            ca = cmd[t].get(r)
            if ba is not None:
                ph["sense_to_beacon"].append(ba - sa)
                if ca is not None:
                    ph["beacon_to_cmd"].append(ca - ba)
            if ca is not None:
                ph["sense_to_cmd"].append(ca - sa)
        last = max(cmd[t].values())
        ph["last_cmd"].append(last - s0)
        ph["turnaround"].append(min(sense[t + 1].values()) - last)
    if not ticks:
        return None
    out = {"ticks": len(ticks)}
    # Sense and Cmd are stamped on arrival at the observer, beacons at their robot: if the
    # observer's own process is starved its stamps lag, and sense->beacon goes negative
    s2b = ph["sense_to_beacon"]
    out["observer_lagged"] = bool(s2b) and _q(s2b, 0.5) < -0.002
    for k, v in ph.items():
        out[f"{k}_p50_ms"] = None if not v else round(1e3 * _q(v, 0.5), 2)
        out[f"{k}_p90_ms"] = None if not v else round(1e3 * _q(v, 0.9), 2)
    return out


# ------------------------------------------------------------------------------------------------
# one size


def _pct(v: Optional[float]) -> Optional[float]:
    return None if v is None else round(v, 2)


def _report_window(obs: RunObserver, warm_tick: int) -> Optional[dict]:
    """Summed counter deltas between each robot's first report at >= warm_tick and its last."""
    with obs._lock:
        reports = {r: list(v) for r, v in obs.reports.items()}
    if not reports:
        return None
    delta: Counter = Counter()
    robots = 0
    for rid, rs in reports.items():
        first = next((r for r in rs if r[1] >= warm_tick), None)
        last = rs[-1]
        if first is None or last[2].get("ticks", 0) <= first[2].get("ticks", 0):
            continue
        robots += 1
        for k, v in last[2].items():
            if isinstance(v, int) and not k.startswith("lat_b"):
                delta[k] += v - first[2].get(k, 0)
    if robots == 0 or delta["ticks"] <= 0:
        return None
    t = delta["ticks"]
    return {"robots": robots, "robot_ticks": t,
            "msgs_out": delta["tx_msgs"] / t, "bytes_out": delta["tx_bytes"] / t,
            "msgs_in": delta["rx_msgs"] / t, "bytes_in": delta["rx_bytes"] / t,
            "pose_received": delta["rx_pose"] / t, "gossip_bytes": delta["gossip_tx_bytes"] / t,
            "beacons_used": delta["beacons_used"] / t, "beacon_timeouts": delta["beacon_timeouts"] / t,
            "gossip_quiet_fraction": delta["gossip_quiet_beacons"] / t,
            "gossip_quiet_bytes_per_beacon": (delta["gossip_quiet_bytes"] / delta["gossip_quiet_beacons"]
                                              if delta["gossip_quiet_beacons"] else None),
            "gossip_census_bytes": (delta["gossip_tx_bytes"] - delta["gossip_quiet_bytes"]) / t,
            "epochs_started_per_robot_s": delta["gossip_epochs_started"] / t * 10.0}


def run_one(n: int, run_dir: Path, clock: str, seconds: float, profile_dir: Optional[Path] = None,
            seed: int = 11) -> tuple[dict, Optional[Profiler]]:
    from wire.ticklog import load_run
    from coordinator.runtime.run import run_scenario

    scenario = scale_scenario(n, seconds, seed)
    total_ticks = scenario.max_ticks
    warm_tick = REPORT_EVERY * math.ceil(0.3 * total_ticks / REPORT_EVERY)
    if warm_tick >= total_ticks:
        warm_tick = 0
    obs = RunObserver(timeline=profile_dir is not None)
    # profile early enough to catch a large run before it degrades (liveliness loss at N=100)
    profiler = (Profiler(profile_dir, at_tick=max(2, min(warm_tick + 2, 10)), robots=(0, n // 3, (2 * n) // 3))
                if profile_dir is not None else None)
    # sample often enough for short runs of few robots, rarely enough not to load the machine at 100
    sampler = proc_stats.ChildSampler(run_dir, period_s=min(max(n / 400, 0.05), 0.25), progress=lambda: obs.tick)
    sampler.on_discover.append(obs.attach)
    if profiler is not None:
        def tick_watch():
            while not stop.is_set():
                profiler.maybe_start(sampler, obs.tick)
                stop.wait(0.1)
        stop = threading.Event()
        threading.Thread(target=tick_watch, daemon=True).start()
    shm_seen: list[float] = []
    shm_stop = threading.Event()

    def shm_watch():  # zenoh's shared-memory pools (/dev/shm/*.zenoh) in use during the run
        while not shm_stop.wait(2.0):
            shm_seen.append(proc_stats.dev_shm_zenoh_mb())
    threading.Thread(target=shm_watch, daemon=True).start()
    other_before = proc_stats.all_cpu()
    machine_before = proc_stats.machine_cpu()
    load_before = Path("/proc/loadavg").read_text().split()[:3]
    t_start = time.monotonic()
    sampler.start()
    error = None
    try:
        run_dir, metrics = run_scenario(scenario, runtime="processes", out=run_dir, clock=clock, quiet=True,
                                        argv=["bench", "scale", str(n), clock])
    except Exception as exc:  # keep the other sizes going; report precisely
        metrics, error = {}, f"{type(exc).__name__}: {exc}"
    finally:
        shm_stop.set()
        sampler.stop()
        if profiler is not None:
            stop.set()
            profiler.finish()
        obs.close()
    wall_total = time.monotonic() - t_start
    dev_shm_mb = max(shm_seen) if shm_seen else None
    load_after = Path("/proc/loadavg").read_text().split()[:3]
    ours = set(sampler.procs) | {p.pid for p in (profiler.procs if profiler else [])}
    other_after = proc_stats.all_cpu()
    machine = proc_stats.machine_delta(machine_before, proc_stats.machine_cpu())
    other_cpu = sum(other_after[p] - other_before[p] for p in other_after
                    if p in other_before and p not in ours and p != os.getpid())

    row: dict = {"robots": n, "clock": clock, "run_dir": str(run_dir), "error": error,
                 "end_reason": metrics.get("end_reason"), "warm_tick": warm_tick}
    try:
        _header, ticks, _end = load_run(run_dir)
    except (ValueError, FileNotFoundError) as exc:
        ticks = []
        row["error"] = row["error"] or f"no tick log: {exc}"
    recs = [r for r in ticks if r.get("cmds") or r.get("late")]  # ticks some robot was live for
    row["ticks"] = len(recs)
    walls = [(r["t"], r["wall_s"]) for r in recs if "wall_s" in r]
    row["ticks_per_s"] = row["ticks_per_s_steady"] = row["startup_wall_s"] = None
    if len(walls) >= 2 and walls[-1][1] > walls[0][1]:
        row["ticks_per_s"] = round((walls[-1][0] - walls[0][0]) / (walls[-1][1] - walls[0][1]), 3)
        row["startup_wall_s"] = round(walls[0][1], 2)
        steady = [w for w in walls if w[0] >= warm_tick]
        if len(steady) >= 2 and steady[-1][1] > steady[0][1]:
            row["ticks_per_s_steady"] = round((steady[-1][0] - steady[0][0]) / (steady[-1][1] - steady[0][1]), 3)
    late_ticks = sum(1 for r in recs if r.get("late"))
    late_cmds = sum(len(r.get("late", [])) for r in recs)
    robot_ticks = sum(len(r["cmds"]) + len(r.get("late", [])) for r in recs)
    row["late_tick_fraction"] = round(late_ticks / len(recs), 4) if recs else None
    row["late_command_fraction"] = round(late_cmds / robot_ticks, 5) if robot_ticks else None
    steady_late = [r for r in recs if r["t"] >= warm_tick]
    row["late_tick_fraction_steady"] = (round(sum(1 for r in steady_late if r.get("late")) / len(steady_late), 4)
                                        if steady_late else None)

    # liveliness: simworld drops a robot whose token vanished (and re-admits it when it comes back)
    deaths = [(r["t"], ev) for r in ticks for ev in r["ev"] if ev["kind"] == "death"]
    row["deaths"] = len(deaths)
    row["revives"] = sum(1 for r in ticks for ev in r["ev"] if ev["kind"] == "revive")
    per_tick = Counter(t for t, _ev in deaths)
    mass = [t for t, c in sorted(per_tick.items()) if c >= max(2, n // 2)]
    row["mass_death_tick"] = mass[0] if mass else None
    row["mass_death_wall_s"] = next((ev.get("wall_s") for t, ev in deaths if mass and t == mass[0]), None)
    # ticks integrated with no live robot at all (simworld's close record excluded)
    row["ticks_without_robots"] = sum(1 for r in ticks[:-1] if not r.get("cmds") and not r.get("late"))
    last_tick = recs[-1]["t"] if recs else 0
    def start(tk):
        return tk >= warm_tick
    def stop_(tk):
        return tk >= last_tick
    sims = sampler.by_role("simworld")
    if not sims or proc_stats.window_bounds(sims[0], start, stop_) is None:  # a short run: every tick
        warm_cpu = 0
        def start(tk):
            return tk >= warm_cpu
        row["cpu_window_from_tick"] = 0
    else:
        row["cpu_window_from_tick"] = warm_tick
    robot_cpu = [c for c in (proc_stats.window_cpu_pct(p, start, stop_) for p in sampler.by_role("robot"))
                 if c is not None]
    if not robot_cpu:  # the ticks fit between two samples: each process's whole life, startup included
        row["cpu_window_from_tick"] = None
        robot_cpu = [c for c in map(proc_stats.lifetime_cpu_pct, sampler.by_role("robot")) if c is not None]
    row["robot_cpu_pct_mean"] = _pct(sum(robot_cpu) / len(robot_cpu)) if robot_cpu else None
    row["robot_cpu_pct_max"] = _pct(max(robot_cpu)) if robot_cpu else None
    row["robot_cpu_pct_total"] = _pct(sum(robot_cpu)) if robot_cpu else None
    row["robots_sampled"] = len(robot_cpu)
    for role in ("router", "simworld"):
        ps = sampler.by_role(role)
        cpu = proc_stats.window_cpu_pct(ps[0], start, stop_) if ps else None
        if ps and row["cpu_window_from_tick"] is None:
            cpu = proc_stats.lifetime_cpu_pct(ps[0])
        row[f"{role}_cpu_pct"] = _pct(cpu)
    def sched(p):
        w = proc_stats.window_samples(p, start, stop_)
        if w is None or w[1][2] <= w[0][2]:
            return None
        dt_ticks = w[1][2] - w[0][2]
        return 1e3 * (w[1][3] - w[0][3]) / dt_ticks, (w[1][4] - w[0][4]) / dt_ticks
    rs = [x for x in (sched(p) for p in sampler.by_role("robot")) if x is not None]
    row["robot_runqueue_wait_ms_per_tick"] = round(sum(x[0] for x in rs) / len(rs), 2) if rs else None
    row["robot_wakeups_per_tick"] = round(sum(x[1] for x in rs) / len(rs), 2) if rs else None
    sw_ = [x for x in (sched(p) for p in sampler.by_role("simworld")) if x is not None]
    row["simworld_runqueue_wait_ms_per_tick"] = round(sw_[0][0], 2) if sw_ else None
    row["simworld_wakeups_per_tick"] = round(sw_[0][1], 2) if sw_ else None
    bounds = next((b for b in (proc_stats.window_bounds(p, start, stop_) for p in sampler.by_role("simworld")) if b), None)
    row["cpu_window_s"] = round(bounds[1] - bounds[0], 2) if bounds else None
    hwm = [p.hwm_kb / 1024 for p in sampler.by_role("robot") if p.hwm_kb]
    row["robot_rss_mb"] = round(sum(hwm) / len(hwm), 1) if hwm else None
    row["robot_rss_mb_max"] = round(max(hwm), 1) if hwm else None
    # RSS counts mapped shared memory in full (zenoh's 16 MB shm pools of *other* processes once
    # messages > 3 KB go through shm): PSS and private anonymous memory say what a robot costs
    for key, attr in (("robot_pss_mb", "pss_kb"), ("robot_anon_mb", "anon_kb"), ("robot_shared_mb", "shared_kb")):
        vals = [getattr(p, attr) / 1024 for p in sampler.by_role("robot") if getattr(p, attr)]
        row[key] = round(sum(vals) / len(vals), 1) if vals else None
    for role in ("router", "simworld"):
        ps = sampler.by_role(role)
        row[f"{role}_rss_mb"] = round(ps[0].hwm_kb / 1024, 1) if ps and ps[0].hwm_kb else None
        row[f"{role}_pss_mb"] = round(ps[0].pss_kb / 1024, 1) if ps and ps[0].pss_kb else None
    row["dev_shm_zenoh_mb"] = dev_shm_mb
    row["other_cpu_pct"] = round(100.0 * other_cpu / wall_total, 1)  # processes not ours, over the whole run
    row["loadavg_before"], row["loadavg_after"] = load_before, load_after
    row["machine"] = machine  # whole run: busy / idle / steal % of both CPUs, CPU pressure
    row["machine_steal_pct"] = machine.get("steal_pct")
    row["wall_s"] = round(wall_total, 1)
    # launch (router, simworld, N robots) until the first tick event: process startup + token wait
    firsts = [smp[0] for p in sampler.by_role("simworld") for smp in p.samples if smp[2] is not None][:1]
    row["launch_to_first_tick_s"] = round(firsts[0] - t_start, 1) if firsts else None

    m = metrics.get("messages", {})
    for k in ("msgs_out_per_robot_tick", "bytes_out_per_robot_tick", "msgs_in_per_robot_tick",
              "bytes_in_per_robot_tick", "pose_received_per_robot_tick", "in_range_per_robot_tick",
              "gossip_bytes_per_robot_tick", "pose_latency_p50_ms", "pose_latency_p99_ms", "beacon_timeouts",
              "late_beacons", "robots_reporting", "rejected_total"):
        v = m.get(k)
        row[k] = round(v, 3) if isinstance(v, float) else v
    sw = _report_window(obs, warm_tick)
    for k in ("msgs_out", "bytes_out", "msgs_in", "bytes_in", "pose_received", "gossip_bytes",
              "beacons_used", "beacon_timeouts", "gossip_census_bytes"):
        row[f"steady_{k}_per_robot_tick"] = round(sw[k], 3) if sw else None
    for k in ("gossip_quiet_fraction", "gossip_quiet_bytes_per_beacon", "epochs_started_per_robot_s"):
        row[f"steady_{k}"] = round(sw[k], 3) if sw and sw[k] is not None else None
    row["gossip_epochs_started_by_cause"] = m.get("gossip_epochs_started_by_cause")
    # robot processes that exited while the run still went on (a crash at import, a kill, ...)
    early = []
    for p in sorted(sampler.by_role("robot"), key=lambda p: p.robot):
        if p.gone and (p.gone_progress is None or p.gone_progress < last_tick):
            log = Path(run_dir) / "logs" / f"robot-{p.robot}.log"
            tail = log.read_text(errors="replace").strip().splitlines()[-1:] if log.exists() else []
            early.append({"robot": p.robot, "at_tick": p.gone_progress, "log_tail": tail[0] if tail else ""})
    row["robots_exited_early"] = early
    row["observer_error"] = obs.error
    if obs.timeline is not None:
        row["timeline"] = tick_timeline(obs.timeline.items, warm_tick)
    return row, profiler


# ------------------------------------------------------------------------------------------------
# the bench


COLUMNS = [("robots", "N", "{:>4}"), ("ticks", "ticks", "{:>5}"), ("ticks_per_s", "tick/s", "{:>6.2f}"),
           ("late_tick_fraction", "late", "{:>6.3f}"), ("robot_cpu_pct_mean", "rCPU%", "{:>6.1f}"),
           ("robot_cpu_pct_max", "rMax%", "{:>6.1f}"), ("robot_rss_mb", "rRSS", "{:>5.1f}"), ("robot_pss_mb", "rPSS", "{:>5.1f}"),
           ("router_cpu_pct", "rtr%", "{:>5.1f}"), ("simworld_cpu_pct", "sim%", "{:>5.1f}"),
           ("steady_msgs_out_per_robot_tick", "mOut", "{:>5.2f}"),
           ("steady_bytes_out_per_robot_tick", "bOut", "{:>6.0f}"),
           ("steady_bytes_in_per_robot_tick", "bIn", "{:>6.0f}"),
           ("pose_latency_p50_ms", "p50ms", "{:>6.2f}"), ("pose_latency_p99_ms", "p99ms", "{:>6.2f}"),
           ("pose_received_per_robot_tick", "rxPose", "{:>6.2f}"),
           ("in_range_per_robot_tick", "inRng", "{:>6.2f}"),
           ("steady_gossip_bytes_per_robot_tick", "gosB", "{:>6.0f}"),
           ("steady_gossip_quiet_bytes_per_beacon", "gosQ", "{:>5.1f}"),
           ("steady_gossip_quiet_fraction", "quiet", "{:>5.2f}"),
           ("steady_epochs_started_per_robot_s", "ep/s", "{:>5.2f}"),
           ("robot_runqueue_wait_ms_per_tick", "rqWms", "{:>6.1f}"),
           ("deaths", "dead", "{:>4}"), ("machine_steal_pct", "steal", "{:>5.1f}")]


def _steady_or_run(r: dict, k: str) -> tuple[Optional[float], bool]:
    """A steady-window rate, or the whole-run one (flagged) when the run never reached the window."""
    v = r.get(k)
    if v is None and k.startswith("steady_"):
        return r.get(k[len("steady_"):]), True
    return v, False


def format_table(rows: list[dict]) -> str:
    head = " ".join(f"{h:>{max(len(h), len(f.format(0)))}}" for _k, h, f in COLUMNS)
    lines = [head]
    flagged = False
    for r in rows:
        cells = []
        for k, h, f in COLUMNS:
            v, whole = _steady_or_run(r, k)
            width = max(len(h), len(f.format(0)))
            text = "-" if v is None else f.format(v).strip() + ("*" if whole else "")
            flagged |= whole and v is not None
            cells.append(f"{text:>{width}}")
        lines.append(" ".join(cells))
    if flagged:
        lines.append("* whole run: this run never reached the steady window")
    return "\n".join(lines)


LEGEND = """\
N robots; tick/s = simulated ticks per wall second after startup; late = ticks with any late command / ticks;
rCPU%/rMax% = robot process CPU (mean/max, % of one core, steady window); rRSS = mean peak RSS (MiB),
  rPSS = mean peak PSS (shared pages split: zenoh's shm pools inflate RSS once messages exceed 3 KB);
rtr%/sim% = router/simworld CPU; mOut/bOut/bIn = messages out, bytes out/in per robot per tick (steady window);
p50ms/p99ms = beacon age when taken by the receiver; rxPose/inRng = beacons received / robots in range per robot tick;
gosB = gossip bytes per robot per tick (steady); gosQ = bytes of a steady-state gossip payload (nothing in
  flight: digest + heartbeats); quiet = fraction of beacons that were steady-state; ep/s = census epochs
  started per robot per second (each is a membership event: split, merge, death, new target); rqWms = ms per tick a robot's main thread was runnable but
  waiting for a CPU (/proc/<pid>/schedstat); dead = robots simworld dropped on lost liveliness (each came back
  unless killed); steal = % of the machine's CPU time the hypervisor took (/proc/stat)."""


def _targets(rows: list[dict], clock: str) -> dict:
    by_n = {r["robots"]: r for r in rows}
    out = {}
    if clock == "lockstep" and 100 in by_n:
        v = by_n[100].get("ticks_per_s")
        out["lockstep_100_robots_ticks_per_s>=10"] = {"measured": v, "met": v is not None and v >= 10}
    if clock == "realtime" and 50 in by_n:
        r = by_n[50]
        ok = (r.get("late_tick_fraction") is not None and r["late_tick_fraction"] < 0.05
              and (r.get("ticks_per_s") or 0) >= 9.5)
        out["realtime_50_robots_10Hz_late<5%"] = {"measured": {"ticks_per_s": r.get("ticks_per_s"),
                                                               "late_tick_fraction": r.get("late_tick_fraction")},
                                                  "met": ok}
    quiet = [(r["robots"], r.get("steady_gossip_quiet_bytes_per_beacon")) for r in rows]
    quiet = [q for q in quiet if q[1] is not None]
    if quiet:
        bound = quiet_payload_bound_bytes(TARGETS)
        out["gossip_steady_state_bytes_bounded_independent_of_N"] = {
            "measured": {str(n): round(v, 1) for n, v in quiet}, "bound_bytes": bound,
            "note": "a beacon's gossip with nothing in flight (digest + one heartbeat per pilot and the root); "
                    "censuses (membership events) are counted in steady_gossip_census_bytes_per_robot_tick",
            "met": all(v <= bound for _n, v in quiet)}
    vals = [(r["robots"], *_steady_or_run(r, "steady_bytes_out_per_robot_tick")) for r in rows]
    vals = [v for v in vals if v[1]]
    if len(vals) >= 2:
        ratio = vals[-1][1] / vals[0][1]
        out["bytes_out_per_robot_tick_not_growing"] = {
            "measured": {str(n) + ("*" if whole else ""): round(v, 1) for n, v, whole in vals},
            "note": "steady window; * = whole run (that run never reached the window)",
            "ratio_largest_to_smallest_N": round(ratio, 3), "met": ratio <= 1.25}
    return out


def plot_scale(rows: list[dict], path: Path, clock: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ns = [r["robots"] for r in rows]

    def col(k):
        vals = [_steady_or_run(r, k)[0] for r in rows]
        return [v if v is not None else float("nan") for v in vals]

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    a1.plot(ns, col("ticks_per_s"), "o-", color="C0", label="ticks/s (wall)")
    a1.axhline(10, color="C0", ls=":", lw=1)
    a1.set_xlabel("robots N")
    a1.set_ylabel("simulated ticks per wall second", color="C0")
    a1.set_ylim(bottom=0)
    b = a1.twinx()
    b.plot(ns, col("robot_cpu_pct_mean"), "s--", color="C1", label="robot CPU % (mean)")
    b.plot(ns, col("robot_cpu_pct_max"), "^:", color="C1", alpha=0.6, label="robot CPU % (max)")
    b.plot(ns, col("router_cpu_pct"), "d--", color="C2", label="router CPU %")
    b.plot(ns, col("simworld_cpu_pct"), "v--", color="C3", label="simworld CPU %")
    b.set_ylabel("CPU % of one core")
    b.set_ylim(bottom=0)
    h1, l1 = a1.get_legend_handles_labels()
    h2, l2 = b.get_legend_handles_labels()
    a1.legend(h1 + h2, l1 + l2, fontsize=7, loc="upper right")
    a1.set_title(f"throughput and CPU ({clock}, 2 cores)")
    a2.plot(ns, col("steady_bytes_out_per_robot_tick"), "o-", label="bytes out")
    a2.plot(ns, col("steady_bytes_in_per_robot_tick"), "s-", label="bytes in")
    a2.plot(ns, col("steady_gossip_bytes_per_robot_tick"), "^--", label="gossip bytes (in beacons out)")
    a2.set_xlabel("robots N")
    a2.set_ylabel("bytes per robot per tick (steady)")
    a2.set_ylim(bottom=0)
    a2.legend(fontsize=7)
    a2.set_title("traffic per robot")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _thread_lines(profiler: Profiler, name: str) -> list[str]:
    th = profiler.threads.get(name)
    if not th:
        return ["  (no per-thread counters: the process was gone)"]
    total = sum(v["cpu_pct"] for v in th.values())
    out = [f"  threads over {profiler.window_s:.1f} s wall ({profiler.ticks_in_window} ticks): CPU % of one core "
           f"(total {total:.1f} %), run-queue wait % of wall (runnable but not running), times scheduled in per s:"]
    for k, v in sorted(th.items(), key=lambda kv: -kv[1]["cpu_pct"]):
        if v["cpu_pct"] > 0.05 or v["runq_wait_pct"] > 0.05:
            out.append(f"    {k:16s} cpu {v['cpu_pct']:5.1f} %  runq-wait {v['runq_wait_pct']:5.1f} %  "
                       f"{v['switches_per_s']:7.1f} /s")
    return out


def write_profile(path: Path, profiler: Optional[Profiler], row: Optional[dict], clock: str) -> None:
    n = row["robots"] if row else "?"
    lines = [f"Profile of the scale bench ({clock}), N = {n} robots (run {row['run_dir'] if row else '?'})."]
    if row:
        lines.append(f"Run: {row['ticks']} ticks at {row['ticks_per_s']} ticks/s; CPU in the steady window "
                     f"(% of one core; the machine has 200 %): robots {row.get('robot_cpu_pct_total')} in total "
                     f"({row.get('robot_cpu_pct_mean')} each), router {row.get('router_cpu_pct')}, simworld "
                     f"{row.get('simworld_cpu_pct')}; other processes on the machine {row.get('other_cpu_pct')} "
                     f"(whole run); load average {row.get('loadavg_before')} -> {row.get('loadavg_after')}; machine over the run "
                     f"(/proc/stat, % of both CPUs): {row.get('machine')}.")
        lines.append(f"Scheduling: a robot's main thread waited {row.get('robot_runqueue_wait_ms_per_tick')} ms per tick "
                     f"on a run queue and was scheduled in {row.get('robot_wakeups_per_tick')} times per tick; simworld's "
                     f"{row.get('simworld_runqueue_wait_ms_per_tick')} ms and {row.get('simworld_wakeups_per_tick')} times.")
        tl = row.get("timeline")
        if tl:
            lines.append(f"Tick timeline over {tl['ticks']} steady ticks (an extra zenoh subscriber heard every "
                         "sense, beacon and command; ms, p50 / p90):")
            if tl.get("observer_lagged"):
                lines.append("  (UNRELIABLE: the observer's own arrival stamps lagged the robots' beacon stamps "
                             "-- it was starved too; read only 'period' and 'last_cmd')")
            for k, what in (("period", "tick period (first Sense(t) -> first Sense(t+1))"),
                            ("sense_span", "simworld publishing the N Sense(t)"),
                            ("sense_to_beacon", "a robot's Sense(t) -> its beacon published"),
                            ("beacon_to_cmd", "its beacon -> its Cmd(t) (waiting for neighbours, decide)"),
                            ("sense_to_cmd", "a robot's Sense(t) -> its Cmd(t)"),
                            ("last_cmd", "first Sense(t) -> the last robot's Cmd(t)"),
                            ("turnaround", "last Cmd(t) -> first Sense(t+1) (simworld integrates, logs, senses)")):
                lines.append(f"  {tl.get(k + '_p50_ms')!s:>8} / {tl.get(k + '_p90_ms')!s:>8}  {what}")
    if profiler is None or not profiler.started:
        lines.append("(no profile: the run never reached the profiling tick)")
        path.write_text("\n".join(lines) + "\n")
        return
    lines.append(f"Profiles from tick {profiler.at_tick}, ~{profiler.duration_s:.0f} s, py-spy 100 Hz non-blocking.")
    lines += profiler.notes
    robots = [k for k in profiler.targets if k.startswith("robot-")]
    if "simworld" in profiler.targets:
        lines += ["", f"== simworld (pid {profiler.targets['simworld']})"]
        lines += _thread_lines(profiler, "simworld")
        lines.append("  CPU profile (py-spy --gil: the thread holding the GIL, i.e. running Python):")
        lines += summarise_stacks(read_pyspy(profiler.out_dir / "pyspy-simworld-cpu.txt"))
        lines.append("  wall-clock profile of the main thread (py-spy --idle: waiting included):")
        lines += summarise_stacks(read_pyspy(profiler.out_dir / "pyspy-simworld-wall.txt", main_thread_only=True))
    if robots:
        lines += ["", f"== robots {', '.join(robots)}"]
        for r in robots:
            lines.append(f" {r} (pid {profiler.targets[r]}):")
            lines += _thread_lines(profiler, r)
        stacks = [st for r in robots for st in read_pyspy(profiler.out_dir / f"pyspy-{r}-cpu.txt")]
        lines.append(f"  CPU profile, {len(robots)} robots together (py-spy --gil):")
        lines += summarise_stacks(stacks, top=20)
        lines.append(f"  wall-clock profile of {robots[0]}'s main thread (py-spy --idle):")
        lines += summarise_stacks(read_pyspy(profiler.out_dir / f"pyspy-{robots[0]}-wall.txt", main_thread_only=True))
    path.write_text("\n".join(lines) + "\n")


def run_scale(out_dir: Path, robots_list: list[int] = (10, 25, 50, 100), clock: str = "lockstep",
              seconds: float = 10.0, profile: bool = True) -> dict:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    robots_list = list(robots_list)
    rows = []
    profiler = None
    prof_row = None
    print(f"bench scale: clock {clock}, {seconds:g} s simulated per size, sizes {robots_list}", flush=True)
    for n in robots_list:
        is_largest = profile and n == max(robots_list)
        run_dir = out_dir / f"n{n}"
        if run_dir.exists():
            shutil.rmtree(run_dir)
        prof_dir = out_dir if is_largest else None
        row, prof = run_one(n, run_dir, clock, seconds, prof_dir)
        rows.append(row)
        if is_largest:
            profiler, prof_row = prof, row
        print(f"  N={n}: {row['ticks']} ticks, {row['ticks_per_s']} ticks/s, late {row['late_tick_fraction']}, "
              f"robot CPU {row['robot_cpu_pct_mean']} %, deaths {row['deaths']}, end {row['end_reason']}, "
              f"wall {row['wall_s']} s (first tick after {row['launch_to_first_tick_s']} s)"
              + (f", ERROR {row['error']}" if row["error"] else "")
              + (f", mass liveliness loss at tick {row['mass_death_tick']}, {row['ticks_without_robots']} ticks "
                 "with no live robot" if row["mass_death_tick"] is not None else "")
              + "".join(f"\n    robot {e['robot']} exited early (tick {e['at_tick']}): {e['log_tail']}"
                        for e in row["robots_exited_early"]), flush=True)
    table = format_table(rows)
    print(table)
    print(LEGEND)
    targets = _targets(rows, clock)
    for k, v in targets.items():
        print(f"target {k}: {'MET' if v['met'] else 'NOT MET'} (measured {v['measured']})")
    result = {"clock": clock, "seconds": seconds, "world_m": WORLD_M, "comm_radius_m": COMM_RADIUS_M,
              "profiled": profile, "rows": rows, "targets": targets, "table": table}
    (out_dir / "scale.json").write_text(json.dumps(result, indent=2) + "\n")
    try:
        plot_scale(rows, out_dir / "scale.png", clock)
    except Exception as exc:  # a figure must not lose the numbers
        print(f"scale.png not written: {exc}", file=sys.stderr)
    if profile:
        write_profile(out_dir / "profile.txt", profiler, prof_row, clock)
        print(f"profile: {out_dir / 'profile.txt'}")
    return result

"""The fields of one size's row (``scale.json`` ``rows``) from what its run left behind: the tick
log, the ``/proc`` samples of its processes, the robots' reports and its metrics.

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
  ``robots_exited_early`` (robot processes gone before the run ended, with their log's last line).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from coordinator.bench.scale import proc_stats
from coordinator.bench.scale.proc_stats import ChildSampler
from wire.startup import STARTUP_PREFIX

_MESSAGE_KEYS = ("msgs_out_per_robot_tick", "bytes_out_per_robot_tick", "msgs_in_per_robot_tick",
                 "bytes_in_per_robot_tick", "pose_received_per_robot_tick", "in_range_per_robot_tick",
                 "gossip_bytes_per_robot_tick", "pose_latency_p50_ms", "pose_latency_p99_ms", "beacon_timeouts",
                 "late_beacons", "robots_reporting", "rejected_total")
_STEADY_PER_TICK = ("msgs_out", "bytes_out", "msgs_in", "bytes_in", "pose_received", "gossip_bytes",
                    "beacons_used", "beacon_timeouts", "gossip_census_bytes")
_STEADY_OTHER = ("gossip_quiet_fraction", "gossip_quiet_bytes_per_beacon", "epochs_started_per_robot_s",
                 "pose_delivery_p50_ms", "pose_delivery_p99_ms", "beacon_age_p50_ms", "beacon_age_p99_ms")


def _pct(v: Optional[float]) -> Optional[float]:
    return None if v is None else round(v, 2)


def _mean(values: list[float], ndigits: int) -> Optional[float]:
    return round(sum(values) / len(values), ndigits) if values else None


def live_ticks(ticks: list[dict]) -> list[dict]:
    """The tick records some robot was live for (a command or a late one)."""
    return [r for r in ticks if r.get("cmds") or r.get("late")]


def pace_fields(recs: list[dict], warm_tick: int) -> dict:
    """``ticks``, the tick rates and startup, the late fractions (module doc), from ``live_ticks``."""
    row: dict = {"ticks": len(recs)}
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
    return row


def liveliness_fields(ticks: list[dict], n: int) -> dict:
    """Deaths and revives (simworld drops a robot whose token vanished, re-admits it when it comes
    back), the first tick half the swarm died at once, ticks integrated with no live robot."""
    deaths = [(r["t"], ev) for r in ticks for ev in r["ev"] if ev["kind"] == "death"]
    per_tick = Counter(t for t, _ev in deaths)
    mass = [t for t, c in sorted(per_tick.items()) if c >= max(2, n // 2)]
    return {"deaths": len(deaths),
            "revives": sum(1 for r in ticks for ev in r["ev"] if ev["kind"] == "revive"),
            "mass_death_tick": mass[0] if mass else None,
            "mass_death_wall_s": next((ev.get("wall_s") for t, ev in deaths if mass and t == mass[0]), None),
            # simworld's close record excluded
            "ticks_without_robots": sum(1 for r in ticks[:-1] if not r.get("cmds") and not r.get("late"))}


@dataclass(frozen=True)
class CpuWindow:
    """The samples that count: progress (tick) in [first, last)."""

    first: int
    last: int

    def start(self, tick) -> bool:
        return tick >= self.first

    def stop(self, tick) -> bool:
        return tick >= self.last


def cpu_window(sampler: ChildSampler, warm_tick: int, last_tick: int) -> CpuWindow:
    """The steady window, or every tick when simworld has not two samples in it (a short run)."""
    window = CpuWindow(warm_tick, last_tick)
    sims = sampler.by_role("simworld")
    if not sims or proc_stats.window_bounds(sims[0], window.start, window.stop) is None:
        return CpuWindow(0, last_tick)
    return window


def cpu_fields(sampler: ChildSampler, window: CpuWindow) -> dict:
    """CPU % of one core of the robots (mean, max, total), the router and simworld in ``window``
    (each process's whole life when the ticks fit between two samples)."""
    row: dict = {"cpu_window_from_tick": window.first}
    robots = sampler.by_role("robot")
    robot_cpu = [c for c in (proc_stats.window_cpu_pct(p, window.start, window.stop) for p in robots) if c is not None]
    if not robot_cpu:  # the ticks fit between two samples: each process's whole life, startup included
        row["cpu_window_from_tick"] = None
        robot_cpu = [c for c in map(proc_stats.lifetime_cpu_pct, robots) if c is not None]
    row["robot_cpu_pct_mean"] = _pct(sum(robot_cpu) / len(robot_cpu)) if robot_cpu else None
    row["robot_cpu_pct_max"] = _pct(max(robot_cpu)) if robot_cpu else None
    row["robot_cpu_pct_total"] = _pct(sum(robot_cpu)) if robot_cpu else None
    row["robots_sampled"] = len(robot_cpu)
    for role in ("router", "simworld"):
        ps = sampler.by_role(role)
        cpu = proc_stats.window_cpu_pct(ps[0], window.start, window.stop) if ps else None
        if ps and row["cpu_window_from_tick"] is None:
            cpu = proc_stats.lifetime_cpu_pct(ps[0])
        row[f"{role}_cpu_pct"] = _pct(cpu)
    return row


def sched_fields(sampler: ChildSampler, window: CpuWindow) -> dict:
    """Main-thread run-queue wait (ms) and times scheduled in, per tick, of robots and simworld."""
    def sched(p):
        w = proc_stats.window_samples(p, window.start, window.stop)
        if w is None or w[1][2] <= w[0][2]:
            return None
        dt_ticks = w[1][2] - w[0][2]
        return 1e3 * (w[1][3] - w[0][3]) / dt_ticks, (w[1][4] - w[0][4]) / dt_ticks

    rs = [x for x in map(sched, sampler.by_role("robot")) if x is not None]
    sw = [x for x in map(sched, sampler.by_role("simworld")) if x is not None]
    bounds = next((b for b in (proc_stats.window_bounds(p, window.start, window.stop)
                               for p in sampler.by_role("simworld")) if b), None)
    return {"robot_runqueue_wait_ms_per_tick": _mean([x[0] for x in rs], 2),
            "robot_wakeups_per_tick": _mean([x[1] for x in rs], 2),
            "simworld_runqueue_wait_ms_per_tick": round(sw[0][0], 2) if sw else None,
            "simworld_wakeups_per_tick": round(sw[0][1], 2) if sw else None,
            "cpu_window_s": round(bounds[1] - bounds[0], 2) if bounds else None}


def memory_fields(sampler: ChildSampler) -> dict:
    """Peak RSS of the robots (mean, max), their PSS / anonymous / shared memory, and the router's
    and simworld's RSS and PSS, in MiB."""
    robots = sampler.by_role("robot")
    hwm = [p.hwm_kb / 1024 for p in robots if p.hwm_kb]
    row = {"robot_rss_mb": _mean(hwm, 1), "robot_rss_mb_max": round(max(hwm), 1) if hwm else None}
    # RSS counts mapped shared memory in full (zenoh's 16 MB shm pools of *other* processes once
    # messages > 3 KB go through shm): PSS and private anonymous memory say what a robot costs
    for key, attr in (("robot_pss_mb", "pss_kb"), ("robot_anon_mb", "anon_kb"), ("robot_shared_mb", "shared_kb")):
        row[key] = _mean([getattr(p, attr) / 1024 for p in robots if getattr(p, attr)], 1)
    for role in ("router", "simworld"):
        ps = sampler.by_role(role)
        row[f"{role}_rss_mb"] = round(ps[0].hwm_kb / 1024, 1) if ps and ps[0].hwm_kb else None
        row[f"{role}_pss_mb"] = round(ps[0].pss_kb / 1024, 1) if ps and ps[0].pss_kb else None
    return row


def message_fields(metrics: dict, steady: Optional[dict]) -> dict:
    """Whole-run message rates (``metrics.json`` ``messages``), the steady-window ones
    (``observer.RunObserver.steady_rates``) and the census epochs by cause."""
    m = metrics.get("messages", {})
    row = {}
    for k in _MESSAGE_KEYS:
        v = m.get(k)
        row[k] = round(v, 3) if isinstance(v, float) else v
    for k in _STEADY_PER_TICK:
        row[f"steady_{k}_per_robot_tick"] = round(steady[k], 3) if steady else None
    for k in _STEADY_OTHER:
        row[f"steady_{k}"] = round(steady[k], 3) if steady and steady[k] is not None else None
    row["gossip_epochs_started_by_cause"] = m.get("gossip_epochs_started_by_cause")
    return row


def early_exits(sampler: ChildSampler, run_dir: Path, last_tick: int) -> list[dict]:
    """Robot processes that exited while the run still went on (a crash at import, a kill, ...),
    with the last line of their log (its start-up stamps aside: ``wire.startup``)."""
    early = []
    for p in sorted(sampler.by_role("robot"), key=lambda p: p.robot):
        if p.gone and (p.gone_progress is None or p.gone_progress < last_tick):
            log = Path(run_dir) / "logs" / f"robot-{p.robot}.log"
            lines = log.read_text(errors="replace").strip().splitlines() if log.exists() else []
            tail = [ln for ln in lines if not ln.startswith(STARTUP_PREFIX)][-1:]  # not its start-up stamps
            early.append({"robot": p.robot, "at_tick": p.gone_progress, "log_tail": tail[0] if tail else ""})
    return early

"""One size of ``shoal bench scale``: run N robot processes and watch them from the side.

``run_one`` runs ``scenario.scale_scenario(n)`` through the processes runtime while
``proc_stats.ChildSampler`` samples ``/proc`` of the router, simworld and every robot every
0.05-0.25 s (CPU = utime+stime, % of one core; peak RSS = VmHWM; the main thread's run-queue
wait from ``schedstat``), ``observer.RunObserver`` hears ticks and reports, and, at the profiled
size, ``profiler.Profiler`` records stacks. The row (``row`` for its fields) adds the context:
``machine`` (``/proc/stat`` busy / idle / steal % of both CPUs over the run, CPU pressure),
``other_cpu_pct`` (processes not ours), load averages, ``launch_to_first_tick_s``.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path
from typing import Optional

from coordinator.bench.harness import run_case
from coordinator.bench.scale import proc_stats
from coordinator.bench.scale import row as fields
from coordinator.bench.scale.breakdown import ThreadSnapshots, breakdown_fields
from coordinator.bench.scale.observer import RunObserver
from coordinator.bench.scale.profiler import Profiler
from coordinator.bench.scale.scenario import scale_scenario
from coordinator.bench.scale.scenario import warm_tick as steady_from
from coordinator.bench.scale.startup import startup_timeline
from coordinator.bench.scale.timeline import tick_timeline
from wire.ticklog import load_run


def run_one(n: int, run_dir: Path, clock: str, seconds: float, profile_dir: Optional[Path] = None,
            seed: int = 11, delivery: str = "cells", security: str = "usrpwd",
            launcher: str = "warm") -> tuple[dict, Optional[Profiler]]:
    """The row of N robots (``scale.json`` ``rows``) and, with ``profile_dir``, its profiler.
    ``delivery``: "cells" (a robot subscribes to the cells of its hearing disc) or "broadcast"
    (to every pose: ``SHOAL_DELIVERY`` for the robots); ``security``: the runtime's mode;
    ``launcher``: "warm" (forked by ``agent.launcher``) or "spawn" (``SHOAL_LAUNCHER``)."""
    scenario = scale_scenario(n, seconds, seed)
    warm_tick = steady_from(scenario.max_ticks)
    obs = RunObserver(timeline=profile_dir is not None)
    snaps = ThreadSnapshots()
    # profile early enough to catch a large run before it degrades (liveliness loss at N=100)
    profiler = (Profiler(profile_dir, at_tick=max(2, min(warm_tick + 2, 10)), robots=(0, n // 3, (2 * n) // 3))
                if profile_dir is not None else None)
    # sample often enough for short runs of few robots, rarely enough not to load the machine at 100
    sampler = proc_stats.ChildSampler(run_dir, period_s=min(max(n / 400, 0.05), 0.25), progress=lambda: obs.tick)
    sampler.on_discover.append(obs.attach)
    machine = MachineWatch()
    env = {"SHOAL_DELIVERY": delivery, "SHOAL_LAUNCHER": launcher}
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        with _Watch(sampler, obs, profiler) as watch:
            snaps.start(sampler, lambda: obs.tick, warm_tick)
            run_dir, metrics, error = run_case(scenario, run_dir, ["bench", "scale", str(n), clock],
                                               runtime="processes", clock=clock, security=security)
            snaps.stop()
    finally:
        for k, v in saved.items():
            os.environ.pop(k) if v is None else os.environ.__setitem__(k, v)
    machine.after(ours=set(sampler.procs) | {p.pid for p in (profiler.procs if profiler else [])})

    row: dict = {"robots": n, "clock": clock, "delivery": delivery, "security": security, "launcher": launcher,
                 "run_dir": str(run_dir), "error": error, "end_reason": metrics.get("end_reason"),
                 "warm_tick": warm_tick}
    try:
        _header, ticks, _end = load_run(run_dir)
    except (ValueError, FileNotFoundError) as exc:
        ticks = []
        row["error"] = row["error"] or f"no tick log: {exc}"
    recs = fields.live_ticks(ticks)
    last_tick = recs[-1]["t"] if recs else 0
    window = fields.cpu_window(sampler, warm_tick, last_tick)
    row.update(fields.pace_fields(recs, warm_tick))
    row.update(fields.liveliness_fields(ticks, n))
    row.update(fields.cpu_fields(sampler, window))
    row.update(fields.sched_fields(sampler, window))
    row.update(fields.memory_fields(sampler))
    row["dev_shm_zenoh_mb"] = max(watch.shm_mb) if watch.shm_mb else None
    row.update(machine.fields())
    # launch (router, simworld, N robots) until the first tick event: process startup + token wait
    firsts = [smp[0] for p in sampler.by_role("simworld") for smp in p.samples if smp[2] is not None][:1]
    row["launch_to_first_tick_s"] = round(firsts[0] - machine.t_start, 1) if firsts else None
    row["startup"] = startup_timeline(run_dir, machine.t_start, firsts[0] if firsts else None, sampler)
    steady = obs.steady_rates(warm_tick)
    row.update(fields.message_fields(metrics, steady))
    row["breakdown"] = breakdown_fields(snaps, steady, n)
    row["robots_exited_early"] = fields.early_exits(sampler, run_dir, last_tick)
    row["observer_error"] = obs.error
    if obs.timeline is not None:
        row["timeline"] = tick_timeline(obs.timeline.items, warm_tick)
    return row, profiler


class _Watch:
    """For the length of the run: the sampler, a thread starting the profiler at its tick, and one
    noting zenoh's shared-memory pools (``/dev/shm/*.zenoh``, MiB) in use; closes the observer."""

    def __init__(self, sampler: proc_stats.ChildSampler, obs: RunObserver, profiler: Optional[Profiler]) -> None:
        self.sampler, self.obs, self.profiler = sampler, obs, profiler
        self.shm_mb: list[float] = []
        self._stop = threading.Event()

    def __enter__(self) -> "_Watch":
        threading.Thread(target=self._shm, daemon=True).start()
        if self.profiler is not None:
            threading.Thread(target=self._profile, daemon=True).start()
        self.sampler.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self.sampler.stop()
        if self.profiler is not None:
            self.profiler.finish()
        self.obs.close()

    def _shm(self) -> None:
        while not self._stop.wait(2.0):
            self.shm_mb.append(proc_stats.dev_shm_zenoh_mb())

    def _profile(self) -> None:
        while not self._stop.is_set():
            self.profiler.maybe_start(self.sampler, self.obs.tick)
            self._stop.wait(0.1)


class MachineWatch:
    """The machine around a run: CPU of processes not ours, ``/proc/stat``, load averages, and
    the wall time from launch to the end of the watch."""

    def __init__(self) -> None:
        self.other_before = proc_stats.all_cpu()
        self.machine_before = proc_stats.machine_cpu()
        self.load_before = _loadavg()
        self.t_start = time.monotonic()

    def after(self, ours: set[int]) -> None:
        self.wall_s = time.monotonic() - self.t_start
        self.load_after = _loadavg()
        other_after = proc_stats.all_cpu()
        self.machine = proc_stats.machine_delta(self.machine_before, proc_stats.machine_cpu())
        self.other_cpu_s = sum(other_after[p] - self.other_before[p] for p in other_after
                               if p in self.other_before and p not in ours and p != os.getpid())

    def fields(self) -> dict:
        return {"other_cpu_pct": round(100.0 * self.other_cpu_s / self.wall_s, 1),  # over the whole run
                "loadavg_before": self.load_before, "loadavg_after": self.load_after,
                "machine": self.machine,  # whole run: busy / idle / steal % of both CPUs, CPU pressure
                "machine_steal_pct": self.machine.get("steal_pct"), "wall_s": round(self.wall_s, 1)}


def _loadavg() -> list[str]:
    return Path("/proc/loadavg").read_text().split()[:3]

"""``shoal bench soak``: do the processes of a long real-time run grow?

One processes run of ``--robots`` robots (default 50) in real time for ``--duration`` seconds
(default 1800, not run in CI) on a ``soak-N`` scenario: a 200 x 200 m world, communication radius
25 m (the scale bench's layout), and phase after phase of 4 seeded random targets, so the swarm
keeps regrouping and travelling until the time is up. Every ``--period`` seconds (default 10) it
samples every process of the run (from ``RUN_DIR/logs/pids.json``: router, simworld, robots,
extras; and the coordinator itself) from ``/proc``: RSS (``VmRSS``), open file descriptors
(entries of ``/proc/<pid>/fd``) and threads (``Threads``).

Warm-up: a robot's stores are bounded but fill slowly, the largest, its gossip ``History``
(``HISTORY_TICKS`` ticks, ~1.2 MB), only after 600 *simulated* seconds; growth while a bounded
store fills is no leak. So the warm-up lasts until the History is full, and no less than max(60 s,
10 % of the duration): ``warmup_sim_s`` simulated seconds (600 s for the 30-minute soak; a soak
under 20 minutes keeps max(60 s, 10 %)), turned into wall seconds by the run's own pace
(``warmup_wall_s``: a 50-robot run lags real time, 1800 simulated s took 2633 s wall, so its
History filled at ~880 s wall). ``warmup_s`` (wall seconds) overrides it. Why, from the soak of
issue #11 (50 robots, before the fixes of docs/zenoh.md section 13): robot-31's RSS climbed 45 ->
66 MB until ~910 s wall, when its History and its decode caches were full, and +2.6 MB in the
1700 s after. What is not a fill is not hidden by this: that run's router grew ~3.5 MB per 1000 s
to the end (a zenoh resource per pose key ever published, fixed since), and the zenoh state of
the cells robots subscribe to grows as they reach cells they never heard before (bounded by the
world's cells, not by time: zenoh.md section 13).

Growth, per process, after the warm-up: the mean over the last ``WINDOW`` fraction of the
samples against the mean over the first ``WINDOW`` fraction after the warm-up; a process is
**flagged** when its RSS, descriptors or threads grew by more than ``LIMIT`` (5 %). Also the RSS
slope (least squares, MB per hour).
Writes ``soak.json`` (every sample and the summary) and ``soak.png`` (RSS, descriptors and
threads over time: robots' median and range, simworld, router, coordinator). Sampling stops
when simworld exits (the mission is over); a robot whose samples stop earlier is counted in
``robots_exited_early`` (its growth covers its life only).
"""

from __future__ import annotations

import json
import os
import statistics
import threading
import time
from pathlib import Path
from typing import Optional

from coordinator.bench.harness import BenchOutput, progress, pyplot

LIMIT = 0.05
WINDOW = 0.1
COMM_RADIUS_M = 25.0
WORLD_M = 200
TARGETS_PER_PHASE = 4
PHASES = 255 // TARGETS_PER_PHASE  # a scenario holds at most 255 targets: ~60 phases outlast 30 minutes


def warmup_sim_s(duration_s: float, dt_s: float) -> float:
    """Simulated seconds of warm-up: until a robot's gossip History is full (``HISTORY_TICKS``
    ticks), and at least max(60 s, 10 % of the duration) (module docstring). A run too short to
    keep half its length after that (under 20 minutes at dt 0.1 s) gets max(60 s, 10 %): its
    History's fill then counts as growth."""
    from agent.core.gossip.history import HISTORY_TICKS

    floor = max(60.0, 0.1 * duration_s)
    full = max(floor, HISTORY_TICKS * dt_s)
    return full if full <= 0.5 * duration_s else floor


def warmup_wall_s(warmup_sim: float, series: dict, simulated_s: float) -> tuple[float, float]:
    """(warm-up in wall seconds, the run's pace in wall s per simulated s): ``warmup_sim`` scaled
    by the pace over the mission (simworld's last sample over the simulated time; start-up
    included, so a little longer), never faster than real time."""
    sim = series.get("simworld") or []
    pace = sim[-1][0] / simulated_s if sim and simulated_s > 0 else 1.0
    return round(warmup_sim * max(pace, 1.0), 1), pace


def soak_scenario(n: int, duration_s: float, seed: int = 3):
    import numpy as np

    from simworld.scenario import load_scenario_text

    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(0x50A4,)))
    lines = [f'name = "soak-{n}"', f"seed = {seed}", "[world]", f"size_m = [{WORLD_M}, {WORLD_M}]", "dt_s = 0.1",
             f"max_time_s = {float(duration_s)!r}", "[robots]", f"count = {n}",
             f"region = [20, 20, {WORLD_M - 20}, {WORLD_M - 20}]"]
    for phase in range(PHASES):
        for x, y in np.round(rng.uniform(5, WORLD_M - 5, (TARGETS_PER_PHASE, 2)), 1):
            lines += ["[[targets]]", f"position = [{float(x)!r}, {float(y)!r}]", f"phase = {phase}"]
    lines += ["[params]", f"comm_radius_m = {COMM_RADIUS_M!r}"]
    return load_scenario_text("\n".join(lines) + "\n", f"<bench soak n={n}>")


def read_proc(pid: int) -> Optional[tuple[int, int, int]]:
    """(RSS kB, open descriptors, threads) of ``pid``; None if it is gone or a zombie."""
    try:
        rss = threads = None
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("State:") and "Z" in line.split()[1]:
                    return None
                if line.startswith("VmRSS:"):
                    rss = int(line.split()[1])
                elif line.startswith("Threads:"):
                    threads = int(line.split()[1])
        fds = len(os.listdir(f"/proc/{pid}/fd"))
    except (OSError, ValueError, IndexError):
        return None
    if rss is None or threads is None:
        return None
    return rss, fds, threads


class Sampler:
    """Samples the run's processes every ``period_s`` once ``logs/pids.json`` exists."""

    def __init__(self, run_dir: Path, period_s: float):
        self.run_dir, self.period_s = Path(run_dir), period_s
        self.series: dict[str, list[list[float]]] = {}  # "robot-3" -> [[t, rss_kb, fds, threads], ...]
        self.t0 = time.monotonic()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="soak-sampler", daemon=True)

    def start(self) -> "Sampler":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)

    def _pids(self) -> dict[str, int]:
        try:
            p = json.loads((self.run_dir / "logs" / "pids.json").read_text())
        except (OSError, ValueError):
            return {}
        out = {"router": p["router"], "simworld": p["simworld"], "coordinator": os.getpid()}
        out.update({f"robot-{r}": pid for r, pid in p.get("robots", {}).items()})
        out.update({f"extra-{i}": pid for i, pid in enumerate(p.get("extra", []))})
        return out

    def _loop(self) -> None:
        while not self._stop.is_set():
            pids = self._pids()
            now = round(time.monotonic() - self.t0, 2)
            for name, pid in pids.items():
                v = read_proc(pid)
                if v is not None:
                    self.series.setdefault(name, []).append([now, *v])
                elif name == "simworld" and name in self.series:
                    return  # the mission is over: what follows (metrics, figures) is not the run's
            self._stop.wait(self.period_s)


def growth(samples: list[list[float]], warmup_s: float) -> dict:
    """Per metric: first/last window means after the warm-up and their relative growth."""
    post = [s for s in samples if s[0] >= warmup_s]
    out: dict = {"samples": len(post)}
    if len(post) < 4:
        return out
    k = max(int(len(post) * WINDOW), 1)
    for i, name in ((1, "rss_kb"), (2, "fds"), (3, "threads")):
        a = statistics.fmean(s[i] for s in post[:k])
        b = statistics.fmean(s[i] for s in post[-k:])
        out[name] = {"first": round(a, 1), "last": round(b, 1), "growth": round((b - a) / a, 4) if a else None,
                     "max": max(s[i] for s in post)}
    ts = [s[0] for s in post]
    rss = [s[1] / 1024 for s in post]
    tm = statistics.fmean(ts)
    den = sum((t - tm) ** 2 for t in ts)
    out["rss_slope_mb_per_h"] = round(sum((t - tm) * (r - statistics.fmean(rss)) for t, r in zip(ts, rss))
                                      / den * 3600, 3) if den else None
    out["flags"] = [n for n in ("rss_kb", "fds", "threads") if (out[n]["growth"] or 0) > LIMIT]
    return out


def summarise(series: dict, warmup_s: float, period_s: float) -> tuple[dict, dict]:
    """(per-process growth, summary) from the samples, up to the mission's end (simworld's last
    sample). A process whose samples stop more than two periods before it ``exited_early``."""
    sim = series.get("simworld") or []
    end = sim[-1][0] if sim else None
    if end is None:
        end = max((v[-1][0] for v in series.values() if v), default=0.0)
    per = {}
    for name, samples in sorted(series.items()):
        samples = [x for x in samples if x[0] <= end]
        g = growth(samples, warmup_s)
        g["sampled_s"] = [samples[0][0], samples[-1][0]] if samples else None
        g["exited_early"] = bool(samples) and samples[-1][0] < end - 2 * period_s
        per[name] = g
    robots = {n: g for n, g in per.items() if n.startswith("robot-")}
    rows = [g for g in robots.values() if "rss_kb" in g]

    def pick(key, sub, fn):
        vals = [g[key][sub] for g in rows if g.get(key) and g[key].get(sub) is not None]
        return fn(vals) if vals else None

    exits = sorted(g["sampled_s"][1] for g in robots.values() if g["exited_early"] and g["sampled_s"])
    summary = {
        "mission_end_s": end, "robots_exited_early": len(exits),
        "robot_exit_s_median": statistics.median(exits) if exits else None,
        "robot_rss_mb_first_median": round(pick("rss_kb", "first", statistics.median) / 1024, 1) if rows else None,
        "robot_rss_mb_last_median": round(pick("rss_kb", "last", statistics.median) / 1024, 1) if rows else None,
        "robot_rss_growth_median": pick("rss_kb", "growth", statistics.median),
        "robot_rss_growth_max": pick("rss_kb", "growth", max),
        "robot_fds_growth_max": pick("fds", "growth", max),
        "robot_threads_growth_max": pick("threads", "growth", max),
        "flagged": {n: g["flags"] for n, g in per.items() if g.get("flags")},
    }
    return per, summary


def plot_soak(series: dict, warmup_s: float, path: Path, title: str) -> None:
    import numpy as np

    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.4))
    sim = series.get("simworld") or []
    end = sim[-1][0] if sim else float("inf")  # the mission's end: later samples are the finish step
    robots = [[x for x in v if x[0] <= end] for k, v in series.items() if k.startswith("robot-")]
    times = sorted({x[0] for v in robots for x in v})
    for ax, (i, label, scale) in zip(axes, ((1, "RSS (MB)", 1 / 1024), (2, "open descriptors", 1), (3, "threads", 1))):
        if robots:
            at = {t: [] for t in times}
            for v in robots:
                for x in v:
                    at[x[0]].append(x[i] * scale)
            t = np.array(times) / 60
            ax.fill_between(t, [min(at[k]) for k in times], [max(at[k]) for k in times], alpha=0.25,
                            label=f"robots (range of those alive, of {len(robots)})")
            ax.plot(t, [float(np.median(at[k])) for k in times], label="robots (median)")
        for name in ("simworld", "router", "coordinator"):
            v = [x for x in series.get(name) or [] if x[0] <= end]
            if v:
                ax.plot([s[0] / 60 for s in v], [s[i] * scale for s in v], label=name)
        ax.axvspan(0, warmup_s / 60, color="grey", alpha=0.15, label="warm-up")
        ax.set_xlabel("minutes")
        ax.set_title(label, fontsize=9)
    axes[0].legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_soak(out_dir: Path, robots: int = 50, duration_s: float = 1800.0, period_s: float = 10.0,
             warmup_s: Optional[float] = None, seed: int = 3) -> dict:
    from coordinator.runtime.run import run_scenario

    out = BenchOutput(out_dir)
    out_dir = out.dir
    run_dir = out_dir / "run"
    scenario = soak_scenario(robots, duration_s, seed)
    warmup_sim = warmup_sim_s(duration_s, scenario.dt_s)
    progress(f"bench soak: {robots} robots, real time, {duration_s:g} s, sampling every {period_s:g} s, warm-up "
             + (f"{warmup_s:g} s" if warmup_s is not None else f"{warmup_sim:g} simulated s (History full)")
             + f" -> {out_dir}")
    sampler = Sampler(run_dir, period_s).start()
    t0 = time.monotonic()
    try:
        run_dir, metrics = run_scenario(scenario, runtime="processes", out=run_dir, clock="realtime", quiet=True,
                                        argv=["bench", "soak"])
    finally:
        sampler.stop()
    wall = time.monotonic() - t0
    warmup, pace = warmup_wall_s(warmup_sim, sampler.series, (metrics.get("ticks") or 0) * scenario.dt_s)
    warmup = warmup_s if warmup_s is not None else warmup
    per, found = summarise(sampler.series, warmup, period_s)
    summary = {
        "robots": robots, "duration_s": duration_s, "wall_s": round(wall, 1), "period_s": period_s,
        "warmup_s": warmup, "warmup_sim_s": None if warmup_s is not None else warmup_sim,
        "pace_wall_per_sim": round(pace, 3), "limit": LIMIT, "end_reason": metrics.get("end_reason"),
        "captures": len(metrics.get("captures", [])), "epochs": len(metrics.get("groups", [])),
        "collisions": metrics.get("obstacle_collisions", 0) + metrics.get("robot_collisions", 0),
        "late_commands": metrics.get("late_commands"), "ticks": metrics.get("ticks"), **found,
    }
    flagged = summary["flagged"]
    result = {"summary": summary, "processes": per, "series": sampler.series, "run_dir": str(run_dir)}
    out.write_json("soak.json", result)
    out.write_figure("soak.png", lambda path: plot_soak(
        sampler.series, warmup, path, f"shoal bench soak: {robots} robots, real time, {duration_s / 60:g} min"))
    if summary["robots_exited_early"]:
        print(f"  {summary['robots_exited_early']} robot(s) exited before the mission ended (median at "
              f"{summary['robot_exit_s_median']:.0f} s): their growth covers their life only")
    print(f"  ended {summary['end_reason']} after {wall:.0f} s wall ({pace:.2f} wall s per simulated s); warm-up "
          f"{warmup:g} s wall" + (f" ({warmup_sim:g} simulated s: the History is full)" if warmup_s is None else ""))
    print(f"  robots' RSS growth after warm-up: median "
          f"{summary['robot_rss_growth_median']}, max {summary['robot_rss_growth_max']}; descriptors max "
          f"{summary['robot_fds_growth_max']}, threads max {summary['robot_threads_growth_max']}")
    for name in ("simworld", "router", "coordinator"):
        g = per.get(name, {})
        if "rss_kb" in g:
            print(f"  {name}: RSS {g['rss_kb']['first'] / 1024:.1f} -> {g['rss_kb']['last'] / 1024:.1f} MB "
                  f"({g['rss_kb']['growth']:+.1%}), fds {g['fds']['first']:g} -> {g['fds']['last']:g}, "
                  f"threads {g['threads']['first']:g} -> {g['threads']['last']:g}")
    print(f"  flagged (> {LIMIT:.0%} growth): {flagged or 'none'}", flush=True)
    return result

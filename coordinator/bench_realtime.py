"""``shoal bench realtime``: is the real-time clock as safe and as consistent as lockstep?

For each scenario (the paper's three, and dense swarms of 25 and 50 robots this module
generates from a seed, ``dense_scenario``): one lockstep reference run (in-process: the same
trajectory as robot processes, bit for bit), then ``runs`` real-time runs with robot processes
(``shoal run SCENARIO --clock realtime``), optionally with a CPU hog (``hog=True``: one
busy-loop process started before each real-time run and killed after it, taking one core).

Per real-time run (``realtime.json`` ``scenarios.<name>.runs``):

- ``success``: every target foraged, no robot or obstacle collision, ``shoal check`` clean;
- ``robot_collisions`` / ``obstacle_collisions`` / ``min_separation_m``, ``violations``
  (``coordinator.check.check_run``, their count and the first few);
- ``late_tick_fraction`` (ticks at which at least one robot's command missed the tick) and
  ``late_command_fraction`` (missed robot ticks), from the tick log;
- ``mission_time_s`` and ``mission_ratio`` (over the lockstep reference's), ``epochs``,
  ``epochs_by_cause``;
- what the robots report (a passive zenoh observer on the run's router, the read-only
  observer identity of ``live.json``): ``beacon_age`` (how many ticks older than the decision
  the beacons a decision used were: a histogram over bins 0, 1, 2, 3-4, 5+ and a "newer" bin for
  beacons newer than the robot's own sensing), ``held_fraction`` (decisions whose command was
  expected to stay in force more than one tick: the robot's loop skipped ticks),
  ``capped_fraction`` (decisions whose speed the staleness limit capped), ``skipped_ticks``.

Per scenario, ``summary``: successes / runs, collision and violation totals, late ticks (mean
and max), mission time (mean, max) and its ratio to lockstep, the beacon-age histogram summed
over runs. Writes ``realtime.json``, ``realtime.md`` (the table) and ``realtime.png``; run dirs
are ``<out>/<scenario>/lockstep`` and ``<out>/<scenario>/rt-<i>``.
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
from pathlib import Path
from typing import Optional

import numpy as np

from simworld.scenario import Scenario, load_scenario, load_scenario_text

PAPER = ("paper-4.1", "paper-4.2", "paper-4.3")
DENSE = (("dense25-s1", 25, 1), ("dense25-s2", 25, 2), ("dense25-s3", 25, 3), ("dense50-s1", 50, 1))
DEFAULT_SCENARIOS = PAPER + tuple(name for name, _n, _s in DENSE)
AGE_KEYS = ("age_used_negative", "age_used_0", "age_used_1", "age_used_2", "age_used_3_4", "age_used_5_plus")
AGE_LABELS = ("newer", "0", "1", "2", "3-4", "5+")


def dense_scenario(n: int, seed: int, target_distance_m: float = 35.0, max_time_s: float = 150.0) -> Scenario:
    """``n`` robots close together (a seeded region of about 13 m^2 per robot, robots >= 1 m
    apart) in a 70 x 70 m world, one target about ``target_distance_m`` from the region's
    centre, no obstacle; every robot hears every other (the default comm radius)."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(0xD5, n)))
    side = math.sqrt(13.0 * n)
    w, h = round(side * 1.25), round(side * 0.8)
    x0, y0 = int(rng.integers(5, 70 - 5 - w)), int(rng.integers(5, 70 - 5 - h))
    cx, cy = x0 + w / 2, y0 + h / 2
    for _ in range(1000):
        a = rng.uniform(0, 2 * math.pi)
        tx, ty = cx + target_distance_m * math.cos(a), cy + target_distance_m * math.sin(a)
        if 3 <= tx <= 66 and 3 <= ty <= 66 and not (x0 - 3 <= tx <= x0 + w + 3 and y0 - 3 <= ty <= y0 + h + 3):
            break
    else:  # pragma: no cover - the world is large enough
        raise ValueError(f"no target position {target_distance_m} m from the region")
    text = f"""
name = "dense{n}-s{seed}"
seed = {seed}
[world]
size_m = [70, 70]
dt_s = 0.1
max_time_s = {float(max_time_s)!r}
[robots]
count = {n}
region = [{x0}, {y0}, {x0 + w}, {y0 + h}]
[[targets]]
position = [{round(tx, 1)!r}, {round(ty, 1)!r}]
"""
    return load_scenario_text(text, f"<bench realtime dense{n}-s{seed}>")


def scenario_by_name(name: str) -> Scenario:
    for dn, n, seed in DENSE:
        if name == dn:
            return dense_scenario(n, seed)
    if name.startswith("dense") and "-s" in name:  # denseN-sK
        n, seed = name[5:].split("-s", 1)
        return dense_scenario(int(n), int(seed))
    return load_scenario(name)


# ------------------------------------------------------------------------------------------------
# the run's reports, heard from the side


class ReportWatch:
    """Every robot's latest ``Report`` of one processes run: waits for the run's ``live.json``
    (written once its router is up) and subscribes to the reports as the read-only observer."""

    def __init__(self, run_dir: Path):
        self.run_dir = Path(run_dir)
        self.reports: dict[int, dict] = {}
        self.error: Optional[str] = None
        self._stop = threading.Event()
        self._bus = None
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        from wire import codec
        from wire.keys import Keys
        from wire.messages import Report
        from wire.zenoh_bus import ZenohBus

        live = self.run_dir / "live.json"
        while not live.exists():
            if self._stop.wait(0.2):
                return
        try:
            info = json.loads(live.read_text())
            guard = codec.RejectCounter("bench-realtime")

            def on_report(key: str, payload: bytes) -> None:
                msg = guard.decode(payload, key, expect=Report)
                if msg is not None:
                    with self._lock:
                        self.reports[msg.sender] = dict(msg.counts)

            config = info.get("zenoh_config")
            self._bus = ZenohBus(info["endpoint"], name="bench-realtime",
                                 config_path=config if config and Path(config).exists() else None)
            self._sub = self._bus.subscribe(Keys(info["run_id"]).report_all(), on_report)
        except Exception as exc:  # the bench goes on without the robots' counters
            self.error = f"{type(exc).__name__}: {exc}"

    def close(self) -> dict[int, dict]:
        self._stop.set()
        self._thread.join(timeout=5)
        if self._bus is not None:
            try:
                self._bus.close()
            except Exception:
                pass
        with self._lock:
            return dict(self.reports)


class Hog:
    """A busy loop in its own process (one core), killed on ``stop``."""

    def __init__(self) -> None:
        self.proc = subprocess.Popen([sys.executable, "-c", "while True: pass"], start_new_session=True)

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=10)


# ------------------------------------------------------------------------------------------------
# one run


def _check(run_dir: Path) -> list[str]:
    try:
        from coordinator.check import check_run
    except Exception as exc:  # being moved into a package: say so in the result rather than fail
        return [f"coordinator.check not importable: {exc}"]
    try:
        return [str(v) for v in check_run(run_dir)]
    except Exception as exc:  # a crash of the checker is worth seeing, not fatal to the bench
        return [f"check_run raised {type(exc).__name__}: {exc}"]


def _late(run_dir: Path) -> tuple[float, float]:
    from coordinator.metrics import load_run

    header, ticks, _end = load_run(run_dir)
    done = [r for r in ticks if r["cmds"]]
    if not done:
        return 0.0, 0.0
    robot_ticks = sum(len(r["poses"]) for r in done)
    return (sum(1 for r in done if r["late"]) / len(done),
            sum(len(r["late"]) for r in done) / max(robot_ticks, 1))


def robot_counters(reports: dict[int, dict]) -> dict:
    """The real-time counters of ``agent.node`` summed over the robots."""
    def total(k: str) -> int:
        return sum(int(r.get(k, 0)) for r in reports.values())

    decisions = total("ticks")
    return {"robots_reporting": len(reports), "decisions": decisions,
            "beacon_age": {label: total(k) for label, k in zip(AGE_LABELS, AGE_KEYS)},
            "held_fraction": total("decisions_held") / decisions if decisions else None,
            "capped_fraction": total("decisions_capped") / decisions if decisions else None,
            "skipped_ticks": total("ticks_skipped"),
            "beacon_timeouts": total("beacon_timeouts")}


def run_one(scenario: Scenario, run_dir: Path, clock: str, runtime: str, hog: bool = False) -> dict:
    from coordinator.runtime.run import run_scenario

    if run_dir.exists():
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True)
    watch = ReportWatch(run_dir) if runtime == "processes" else None
    hogger = Hog() if hog else None
    started = time.monotonic()
    try:
        _dir, m = run_scenario(scenario, runtime, "shoal", run_dir, [], clock, quiet=True)
    finally:
        if hogger is not None:
            hogger.stop()
        reports = watch.close() if watch is not None else {}
    violations = _check(run_dir)
    late_ticks, late_cmds = _late(run_dir)
    row = {"run_dir": str(run_dir), "clock": clock, "hog": hog, "wall_s": round(time.monotonic() - started, 1),
           "end_reason": m["end_reason"], "all_foraged": m["all_foraged"], "mission_time_s": m["mission_time_s"],
           "robot_collisions": m["robot_collisions"], "obstacle_collisions": m["obstacle_collisions"],
           "min_separation_m": m["min_robot_separation_m"], "epochs": len(m["groups"]),
           "epochs_by_cause": m.get("messages", {}).get("gossip_epochs_started_by_cause"),
           "violation_count": len(violations), "violations": violations[:5],
           "late_tick_fraction": late_ticks, "late_command_fraction": late_cmds}
    row["success"] = bool(row["all_foraged"] and row["robot_collisions"] == 0 and row["obstacle_collisions"] == 0
                          and row["violation_count"] == 0)
    if watch is not None:
        row.update(robot_counters(reports))
        row["observer_error"] = watch.error
    return row


# ------------------------------------------------------------------------------------------------
# the bench


def _mean(xs: list) -> Optional[float]:
    xs = [x for x in xs if x is not None]
    return sum(xs) / len(xs) if xs else None


def summarise(lockstep: dict, runs: list[dict]) -> dict:
    ref = lockstep.get("mission_time_s")
    for r in runs:
        mt = r["mission_time_s"]
        r["mission_ratio"] = mt / ref if (mt is not None and ref) else None
    ages: dict[str, int] = {label: 0 for label in AGE_LABELS}
    for r in runs:
        for label, v in (r.get("beacon_age") or {}).items():
            ages[label] = ages.get(label, 0) + v
    n_age = sum(ages.values())
    return {
        "runs": len(runs), "successes": sum(r["success"] for r in runs),
        "foraged": sum(bool(r["all_foraged"]) for r in runs),
        "robot_collisions": sum(r["robot_collisions"] for r in runs),
        "obstacle_collisions": sum(r["obstacle_collisions"] for r in runs),
        "min_separation_m": min((r["min_separation_m"] for r in runs if r["min_separation_m"] is not None), default=None),
        "violations": sum(r["violation_count"] for r in runs),
        "late_tick_fraction_mean": _mean([r["late_tick_fraction"] for r in runs]),
        "late_tick_fraction_max": max((r["late_tick_fraction"] for r in runs), default=None),
        "late_command_fraction_mean": _mean([r["late_command_fraction"] for r in runs]),
        "mission_time_s_mean": _mean([r["mission_time_s"] for r in runs]),
        "mission_time_s_max": max((r["mission_time_s"] for r in runs if r["mission_time_s"] is not None), default=None),
        "lockstep_mission_time_s": ref,
        "mission_ratio_mean": _mean([r.get("mission_ratio") for r in runs]),
        "mission_ratio_max": max((r["mission_ratio"] for r in runs if r.get("mission_ratio") is not None), default=None),
        "beacon_age": ages,
        "beacon_age_fraction": {k: v / n_age for k, v in ages.items()} if n_age else None,
        "held_fraction_mean": _mean([r.get("held_fraction") for r in runs]),
        "capped_fraction_mean": _mean([r.get("capped_fraction") for r in runs]),
    }


def _pct(x: Optional[float], digits: int = 1) -> str:
    return "-" if x is None else f"{100 * x:.{digits}f} %"


def _num(x: Optional[float], fmt: str = "{:.1f}") -> str:
    return "-" if x is None else fmt.format(x)


def format_table(result: dict) -> str:
    hog = " (with a CPU hog)" if result["config"]["hog"] else ""
    lines = [f"Real-time runs{hog}: {result['config']['runs']} per scenario; mission time against lockstep's.",
             "",
             "| scenario | robots | success | collisions (robot / obstacle) | min sep | check violations | "
             "late ticks (mean / max) | mission time (mean / max) | lockstep | ratio (mean / max) | "
             "beacon age at use: 0 / 1 / 2 / 3-4 / 5+ / newer | held / capped decisions |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, sc in result["scenarios"].items():
        s = sc["summary"]
        if not s:
            continue
        a = s["beacon_age_fraction"]
        ages = " / ".join(_pct(a[k], 0) for k in ("0", "1", "2", "3-4", "5+", "newer")) if a else "-"
        lines.append(
            f"| {name} | {sc['robots']} | {s['successes']}/{s['runs']} | {s['robot_collisions']} / "
            f"{s['obstacle_collisions']} | {_num(s['min_separation_m'], '{:.2f} m')} | {s['violations']} | "
            f"{_pct(s['late_tick_fraction_mean'])} / {_pct(s['late_tick_fraction_max'])} | "
            f"{_num(s['mission_time_s_mean'], '{:.1f} s')} / {_num(s['mission_time_s_max'], '{:.1f} s')} | "
            f"{_num(s['lockstep_mission_time_s'], '{:.1f} s')} | {_num(s['mission_ratio_mean'], '{:.2f}')} / "
            f"{_num(s['mission_ratio_max'], '{:.2f}')} | {ages} | {_pct(s['held_fraction_mean'])} / "
            f"{_pct(s['capped_fraction_mean'])} |")
    return "\n".join(lines) + "\n"


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n, sc in result["scenarios"].items() if sc["summary"]]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    ax = axes[0]
    for i, name in enumerate(names):
        sc = result["scenarios"][name]
        ratios = [r["mission_ratio"] for r in sc["runs"] if r.get("mission_ratio") is not None]
        ax.scatter([i] * len(ratios), ratios, s=16, alpha=0.7, color="tab:blue")
        fails = [r for r in sc["runs"] if not r["success"]]
        if fails:
            ax.scatter([i] * len(fails), [r.get("mission_ratio") or 1.0 for r in fails], marker="x", color="tab:red")
    ax.axhline(1.0, color="k", lw=0.8)
    ax.axhline(1.1, color="gray", lw=0.8, ls="--")
    ax.set_xticks(range(len(names)), names, rotation=30, ha="right")
    ax.set_ylabel("mission time / lockstep's")
    ax.set_title("mission time (x: a run that failed)")
    ax = axes[1]
    bottom = np.zeros(len(names))
    for label in ("0", "1", "2", "3-4", "5+", "newer"):
        vals = np.array([(result["scenarios"][n]["summary"]["beacon_age_fraction"] or {}).get(label, 0.0)
                         for n in names])
        ax.bar(range(len(names)), vals, bottom=bottom, label=f"age {label}")
        bottom += vals
    ax.set_xticks(range(len(names)), names, rotation=30, ha="right")
    ax.set_ylabel("fraction of beacons used")
    ax.set_title("beacon age at use (ticks)")
    ax.legend(fontsize=7, loc="lower right")
    ax = axes[2]
    late = [100 * (result["scenarios"][n]["summary"]["late_tick_fraction_mean"] or 0.0) for n in names]
    held = [100 * (result["scenarios"][n]["summary"]["held_fraction_mean"] or 0.0) for n in names]
    capped = [100 * (result["scenarios"][n]["summary"]["capped_fraction_mean"] or 0.0) for n in names]
    x = np.arange(len(names))
    ax.bar(x - 0.25, late, 0.25, label="late ticks")
    ax.bar(x, held, 0.25, label="held decisions")
    ax.bar(x + 0.25, capped, 0.25, label="speed-capped decisions")
    for i, n in enumerate(names):
        s = result["scenarios"][n]["summary"]
        bad = s["robot_collisions"] + s["obstacle_collisions"] + s["violations"]
        ax.annotate(f"{bad}", (i, max(late[i], held[i], capped[i]) + 1), ha="center", fontsize=8,
                    color="tab:red" if bad else "tab:green")
    ax.set_xticks(x, names, rotation=30, ha="right")
    ax.set_ylabel("%")
    ax.set_title("late ticks, degraded decisions\n(number: collisions + violations)")
    ax.legend(fontsize=7)
    hog = ", with a CPU hog" if result["config"]["hog"] else ""
    fig.suptitle(f"shoal bench realtime: {result['config']['runs']} real-time runs per scenario{hog}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def render(out_dir: Path) -> str:
    """``realtime.md`` and ``realtime.png`` again from ``realtime.json`` (a bench cut short)."""
    out_dir = Path(out_dir)
    result = json.loads((out_dir / "realtime.json").read_text())
    table = format_table(result)
    (out_dir / "realtime.md").write_text(table)
    plot(result, out_dir / "realtime.png")
    return table


def run_realtime_bench(out_dir: Path, runs: int = 3, scenarios: Optional[list[str]] = None, hog: bool = False,
                       progress=print) -> dict:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    names = list(scenarios or DEFAULT_SCENARIOS)
    result = {"config": {"runs": runs, "hog": hog, "scenarios": names, "cpus": os.cpu_count(),
                         "loadavg_start": list(os.getloadavg())}, "scenarios": {}}

    def write() -> None:
        result["config"]["loadavg_end"] = list(os.getloadavg())
        (out_dir / "realtime.json").write_text(json.dumps(result, indent=2) + "\n")

    scenarios_by_name = {name: scenario_by_name(name) for name in names}
    for name, scenario in scenarios_by_name.items():  # the lockstep references first
        lock = run_one(scenario, out_dir / name / "lockstep", "lockstep", "inproc")
        progress(f"{name}: lockstep {_num(lock['mission_time_s'])} s, check {lock['violation_count']} violation(s)")
        result["scenarios"][name] = {"robots": len(scenario.robots), "lockstep": lock, "runs": [], "summary": {}}
        write()
    for i in range(runs):  # round robin: every scenario's first run, then every second one, ...
        for name, scenario in scenarios_by_name.items():
            entry = result["scenarios"][name]
            row = run_one(scenario, out_dir / name / f"rt-{i}", "realtime", "processes", hog)
            entry["runs"].append(row)
            entry["summary"] = summarise(entry["lockstep"], entry["runs"])
            write()
            progress(f"{name} rt-{i}: {'ok' if row['success'] else 'FAIL'} mission {_num(row['mission_time_s'])} s, "
                     f"collisions {row['robot_collisions']}/{row['obstacle_collisions']}, "
                     f"violations {row['violation_count']}, late ticks {_pct(row['late_tick_fraction'])}, "
                     f"wall {row['wall_s']} s, load {os.getloadavg()[0]:.1f}")
    write()
    (out_dir / "realtime.md").write_text(format_table(result))
    plot(result, out_dir / "realtime.png")
    progress(format_table(result))
    progress(str(out_dir / "realtime.json"))
    return result

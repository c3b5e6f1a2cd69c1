"""``shoal run``: a run directory from a scenario, in either runtime.

A run directory holds ``scenario.toml`` (the scenario as run), ``ticks.log`` (the tick log),
``metrics.json``, ``trajectories.png`` and ``run.json`` (how the run ended, the command line).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Optional

from agent.core.epoch import format_epoch
from coordinator.report.metrics import compute_metrics
from coordinator.runtime.faults import FaultPlan
from simworld.scenario import Scenario
from wire.ticklog import load_run


def make_run_dir(out: Optional[Path], scenario: Scenario, base: Path = Path("runs")) -> Path:
    if out is None:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        out = base / f"{stamp}-{scenario.name}"
        n = 1
        while out.exists():
            n += 1
            out = base / f"{stamp}-{scenario.name}-{n}"
    out.mkdir(parents=True, exist_ok=True)
    if (out / "ticks.log").exists():
        (out / "ticks.log").unlink()
    return out


def print_progress(status: dict) -> None:
    line = (f"\r  tick {status['tick']:5d}  t={status['time_s']:7.1f}s  alive {status['alive']:3d}  "
            f"groups {status['groups']}  epoch {format_epoch(status['epoch'])}  "
            f"captures {status['captures']}/{status['targets']}")
    if "ticks_per_s" in status:
        line += f"  {status['ticks_per_s']:.0f} ticks/s"
    sys.stderr.write(line)
    sys.stderr.flush()


def finish_run(run_dir: Path, extra_metrics: Optional[dict] = None, quiet: bool = False) -> dict:
    """Metrics and figures from the tick log; writes metrics.json and trajectories.png."""
    from coordinator.report.fault_metrics import fault_outcomes
    from coordinator.report.figures import plot_trajectories
    from coordinator.runtime.netfaults import attach_measurements

    header, ticks, end = load_run(run_dir)
    metrics = compute_metrics(header, ticks, end)
    metrics["faults"] = fault_outcomes(header, ticks)
    attach_measurements(run_dir, metrics["faults"])  # network faults: what the network layer measured
    if extra_metrics:
        metrics.update(extra_metrics)
    (run_dir / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    plot_trajectories(header, ticks, run_dir / "trajectories.png")
    return metrics


def summary_line(metrics: dict) -> str:
    mt = metrics["mission_time_s"]
    return (f"{metrics['scenario']} [{metrics['method']}/{metrics['runtime']}]: "
            f"{'all foraged' if metrics['all_foraged'] else 'NOT all foraged'}"
            f"{f' in {mt:.1f} s' if mt is not None else ''}, mean travel {metrics['mean_travel_m']:.1f} m, "
            f"collisions obstacle {metrics['obstacle_collisions']} robot {metrics['robot_collisions']}, "
            f"min separation {metrics['min_robot_separation_m'] or 0:.2f} m, "
            f"epochs {len(metrics['groups'])}, end: {metrics['end_reason']}")


def run_scenario(scenario: Scenario, runtime: str = "inproc", method: str = "shoal",
                 out: Optional[Path] = None, faults: Optional[list[str]] = None, clock: str = "lockstep",
                 quiet: bool = False, argv: Optional[list[str]] = None,
                 security: str = "usrpwd", view_port: Optional[int] = None) -> tuple[Path, dict]:
    """Run ``scenario`` into a run directory; returns it and the metrics. ``security``: the
    processes runtime's mode (``coordinator.runtime.trust``); the in-process runtime has no
    network to secure. ``view_port``: serve a live view of a processes run on that port (0: any
    free one) while it runs (``coordinator.view``)."""
    plan = FaultPlan.parse(faults or [], robot_ids=range(len(scenario.robots)))
    plan.check_runtime(runtime)  # before anything exists: network faults need the processes runtime,
    if plan.network:             # root, namespaces, iptables and tc
        from coordinator.runtime.netns import preflight

        preflight(len(scenario.robots))
    run_dir = make_run_dir(out, scenario)
    (run_dir / "scenario.toml").write_text(scenario.to_toml())
    progress = None if quiet else print_progress
    started = time.time()
    extra: dict = {}
    run_info = {"runtime": runtime, "clock": clock, "method": method, "faults": faults or [],
                "argv": argv or sys.argv}

    def on_start(network: dict) -> None:
        """The run's network is up: record where it is (live viewers read this)."""
        run_info.update(network)
        (run_dir / "run.json").write_text(json.dumps({"ended": None, **run_info}, indent=2) + "\n")
        if view_port is not None:
            from coordinator.view.server import start_live_view

            url, stop = start_live_view(None, None, run_dir, view_port)
            stops.append(stop)
            print(f"shoal view: {url}", file=sys.stderr, flush=True)

    stops: list = []

    if runtime == "inproc":
        from coordinator.runtime.inproc import run_inproc

        ended = run_inproc(scenario, run_dir, method, plan, progress)
    elif runtime == "processes":
        from coordinator.runtime.processes import run_processes

        try:
            ended, extra = run_processes(scenario, run_dir, method, plan, clock, progress, security, on_start)
        finally:
            for stop in stops:
                stop()
    else:
        raise ValueError(f"unknown runtime {runtime!r}")
    if progress:
        sys.stderr.write("\n")
    wall = time.time() - started
    (run_dir / "run.json").write_text(json.dumps({"ended": ended, "wall_s": round(wall, 3), **run_info},
                                                 indent=2) + "\n")
    metrics = finish_run(run_dir, extra, quiet)
    return run_dir, metrics

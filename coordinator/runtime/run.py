"""``shoal run``: a run directory from a scenario, in either runtime.

A run directory holds ``scenario.toml`` (the scenario as run), ``ticks.log`` (the tick log),
``metrics.json``, ``trajectories.png`` and ``run.json`` (how the run ended, the command line).
It is always a fresh directory (``coordinator.runtime.rundir``); ``report_run`` rebuilds
``metrics.json`` and the figures from ``ticks.log`` alone (``shoal report``).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Optional

from agent.core.epoch import format_epoch
from coordinator.report.metrics import compute_metrics
from coordinator.runtime.faults import FaultPlan, FaultUnsupported
from coordinator.runtime.rundir import RunDir
from simworld.scenario import Scenario
from wire.ticklog import load_run


class RunFailed(RuntimeError):
    """A run that could not start: it leaves no directory behind."""


def _failure_hint(run_dir: Path, lines: int = 4) -> str:
    """The last error lines of the run's process logs (they go with its directory)."""
    found = []
    for log in sorted((run_dir / "logs").glob("*.log")):
        for line in log.read_text(errors="replace").splitlines():
            if "error" in line.lower():
                found.append(f"{log.name}: {line.strip()[:200]}")
    return ("; " + " | ".join(found[-lines:])) if found else ""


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
    header, ticks, end = load_run(run_dir)
    return write_report(run_dir, header, ticks, end, extra_metrics)


# metrics.json sections a run measures live (the robots' reports, the processes it ran), which its
# tick log does not hold: ``shoal report`` keeps them from the metrics.json it replaces
LIVE_SECTIONS = ("messages", "processes")


def write_report(run_dir: Path, header: dict, ticks: list[dict], end: Optional[dict],
                 extra_metrics: Optional[dict] = None) -> dict:
    """metrics.json and trajectories.png of ``run_dir`` from tick records (and ``extra_metrics``,
    the run's live sections); returns the metrics."""
    from coordinator.report.fault_metrics import fault_outcomes
    from coordinator.report.figures import plot_trajectories
    from coordinator.runtime.netfaults import attach_measurements

    metrics = compute_metrics(header, ticks, end)
    metrics["faults"] = fault_outcomes(header, ticks, end)
    attach_measurements(run_dir, metrics["faults"])  # network faults: what the network layer measured
    if extra_metrics:
        metrics.update(extra_metrics)
    (run_dir / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    plot_trajectories(header, ticks, run_dir / "trajectories.png")
    return metrics


def report_run(run_dir: Path):
    """``shoal report``: metrics.json and the figures rebuilt from ``RUN_DIR/ticks.log`` alone
    (the live sections ``LIVE_SECTIONS`` kept from the metrics.json it replaces). Returns (the
    metrics or None when the log has no usable header, the ``wire.logcheck.LogScan``); a damaged
    log is reported up to its damage, with ``log_damage`` in the metrics."""
    from wire.logcheck import scan_ticklog

    scan = scan_ticklog(run_dir / "ticks.log")
    if scan.header is None:
        return None, scan
    extra: dict = {}
    try:
        old = json.loads((run_dir / "metrics.json").read_text())
        extra = {k: old[k] for k in LIVE_SECTIONS if isinstance(old, dict) and k in old}
    except (OSError, ValueError):
        pass
    if scan.damage is not None:
        extra["log_damage"] = str(scan.damage)
    return write_report(run_dir, scan.header, scan.ticks, scan.end, extra), scan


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
                 security: str = "usrpwd", view_port: Optional[int] = None,
                 force: bool = True, hosts: Optional[dict] = None, preset: str = "paper") -> tuple[Path, dict]:
    """Run ``scenario`` into a fresh run directory (``coordinator.runtime.rundir``: ``out`` or
    ``runs/<time>-<name>``); returns it and the metrics. ``force``: an existing non-empty ``out``
    is replaced once the new run has started (``shoal run`` passes ``--force``, default off;
    False: ``RunDirError``). A run that fails before its first tick leaves no directory; one
    interrupted (Ctrl-C) after it writes its metrics and figures with end reason
    ``interrupted``. ``security``: the processes runtime's mode (``coordinator.runtime.trust``);
    the in-process runtime has no network to secure. ``view_port``: serve a live view of a
    processes run on that port (0: any free one) while it runs (``coordinator.view``).
    ``hosts``: robots on other hosts, ``{"listen": "tcp/ADDR:PORT", "remote": [ids],
    "join_timeout_s": s}`` (``coordinator.runtime.join``; checked by ``check_hosts``). ``preset``:
    the brain-parameter preset (``agent.core.params.PRESETS``) under the scenario's own
    ``[params]`` (``coordinator.runtime.configs.with_preset``); its values are in the run's
    ``scenario.toml`` and reach every robot in its ``RobotConfig``, and ``run.json`` names it."""
    if runtime not in ("inproc", "processes"):
        raise ValueError(f"unknown runtime {runtime!r}")
    if runtime == "inproc" and clock != "lockstep":
        raise ValueError(f"the in-process runtime runs lockstep only, not --clock {clock}")
    from coordinator.runtime.configs import with_preset

    scenario = with_preset(scenario, preset)
    plan = FaultPlan.parse(faults or [], robot_ids=range(len(scenario.robots)))
    plan.check_runtime(runtime)  # before anything exists: network faults need the processes runtime,
    if hosts:
        check_hosts(hosts, runtime, len(scenario.robots), plan)
    if plan.network:             # root, namespaces, iptables and tc
        from coordinator.runtime.netns import preflight

        preflight(len(scenario.robots))
    rundir = RunDir.create(out, scenario.name, force)
    try:
        return _run_in(rundir, scenario, runtime, method, plan, faults or [], clock, quiet, argv,
                       security, view_port, hosts or {}, preset)
    finally:
        rundir.finish()


def check_hosts(hosts: dict, runtime: str, robots: int, plan: FaultPlan) -> None:
    """Raise ``ValueError`` naming the option when ``hosts`` (``run_scenario``) cannot run."""
    from coordinator.runtime.join import check_endpoint

    remote, listen = list(hosts.get("remote") or ()), hosts.get("listen")
    if runtime != "processes":
        raise ValueError("--listen and --remote-robots need --runtime processes (robots on other hosts are "
                         "processes)")
    if listen is not None:
        check_endpoint(listen)
    if not remote:
        return
    if listen is None:
        raise ValueError("--remote-robots needs --listen tcp/ADDR:PORT: the address of this host the other "
                         "hosts' routers dial")
    outside = [r for r in remote if not 0 <= r < robots]
    if outside:
        raise ValueError(f"--remote-robots: the scenario has robots 0..{robots - 1}, not {outside}")
    if plan.network:
        raise FaultUnsupported(f"--fault {', '.join(f.spec for f in plan.faults if f.network)}: network faults "
                               "act on this host's robot links (its namespaces); with --remote-robots, cut a "
                               "host's link on that host instead (README \"Several hosts\")")


def _run_in(rundir: RunDir, scenario: Scenario, runtime: str, method: str, plan: FaultPlan, faults: list[str],
            clock: str, quiet: bool, argv: Optional[list[str]], security: str,
            view_port: Optional[int], hosts: dict, preset: str = "paper") -> tuple[Path, dict]:
    run_dir = rundir.path
    (run_dir / "scenario.toml").write_text(scenario.to_toml())
    shown = None if quiet else print_progress

    def progress(status: dict) -> None:
        rundir.started()  # ticks are in the log: the directory this run replaces may go
        if shown is not None:
            shown(status)

    started = time.time()
    extra: dict = {}
    run_info = {"runtime": runtime, "clock": clock, "method": method, "preset": preset, "faults": faults,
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

        try:
            ended = run_inproc(scenario, run_dir, method, plan, progress)
        except KeyboardInterrupt:  # run_inproc closed the log with end reason "interrupted"
            ended = "interrupted"
            if not rundir.has_ticks():
                raise
    else:
        from coordinator.runtime.processes import run_processes

        try:
            ended, extra = run_processes(scenario, run_dir, method, plan, clock, progress, security, on_start,
                                         hosts.get("remote", ()), hosts.get("listen"),
                                         hosts.get("join_timeout_s", 120.0))
        finally:
            for stop in stops:
                stop()
    if shown is not None:
        sys.stderr.write("\n")
    if not rundir.has_ticks():
        if ended == "interrupted":  # Ctrl-C before the first tick: nothing to report, nothing kept
            raise KeyboardInterrupt
        raise RunFailed(f"the run ended ({ended}) before its first tick" + _failure_hint(run_dir))
    rundir.started()
    wall = time.time() - started
    (run_dir / "run.json").write_text(json.dumps({"ended": ended, "wall_s": round(wall, 3), **run_info},
                                                 indent=2) + "\n")
    metrics = finish_run(run_dir, extra, quiet)
    return run_dir, metrics

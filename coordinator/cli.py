"""The ``shoal`` command line (also ``python -m coordinator``).

Exit codes: 0 success; 1 a run or a check found a problem (a run that ended abnormally, a
damaged tick log, a violated invariant); 2 a usage or input error (a one-line ``shoal: error:``
message, never a traceback); 130 interrupted (Ctrl-C); 70 a bug in shoal (its traceback and a
line asking to report it).
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from coordinator import cli_parser

EXIT_OK, EXIT_PROBLEM, EXIT_USAGE, EXIT_BUG, EXIT_INTERRUPTED = 0, 1, 2, 70, 130


class UsageError(ValueError):
    """A bad argument or input: exit 2 with its message."""


def _note(message: str) -> None:
    print(f"shoal: note: {message}", file=sys.stderr, flush=True)


def run_dir_arg(text: str) -> Path:
    """A run directory given on the command line: it exists, is a directory, holds ticks.log."""
    path = Path(text)
    if not path.exists():
        raise UsageError(f"{path}: no such run directory")
    if not path.is_dir():
        raise UsageError(f"{path}: not a run directory (it is a file; give the directory that holds ticks.log)")
    if not (path / "ticks.log").is_file():
        raise UsageError(f"{path}: no ticks.log here (not a run directory?)")
    return path


def _scenario(args):
    from coordinator.runtime.configs import load_run_scenario

    scenario = load_run_scenario(args.scenario, runtime=getattr(args, "runtime", None),
                                 allow_large=getattr(args, "allow_large", False), on_clash=_note)
    if getattr(args, "seed", None) is not None:
        scenario = dataclasses.replace(scenario, seed=args.seed)
    return scenario


def _check_run_options(args) -> None:
    """Options that do not fit the runtime fail here, before anything is loaded or created."""
    if args.runtime == "inproc":
        if args.clock == "realtime":
            raise UsageError("--clock realtime needs --runtime processes: the in-process runtime runs "
                             "lockstep only (it has no wall clock to keep)")
        if args.view is not None:
            raise UsageError("--view needs --runtime processes (watch an in-process run afterwards: "
                             "shoal view RUN_DIR)")
        if args.security is not None:
            raise UsageError(f"--{'tls' if args.security == 'tls' else 'insecure'} needs --runtime processes "
                             "(the in-process runtime has no network)")
        if args.listen is not None or args.remote_robots:
            raise UsageError("--listen and --remote-robots need --runtime processes (robots on other hosts are "
                             "processes)")
    if args.remote_robots and args.listen is None:
        raise UsageError("--remote-robots needs --listen tcp/ADDR:PORT: the address of this host that the other "
                         "hosts' routers dial")
    if args.listen is not None:
        from coordinator.runtime.join import check_endpoint

        check_endpoint(args.listen)


def cmd_run(args) -> int:
    from coordinator.runtime.run import run_scenario, summary_line

    _check_run_options(args)
    scenario = _scenario(args)
    hosts = ({"listen": args.listen, "remote": args.remote_robots or [], "join_timeout_s": args.join_timeout}
             if args.listen is not None else None)
    run_dir, metrics = run_scenario(scenario, args.runtime, args.method, args.out, args.fault,
                                    args.clock, args.quiet, sys.argv, args.security or "usrpwd", args.view,
                                    force=args.force, hosts=hosts, preset=args.preset)
    print(run_dir)
    print(summary_line(metrics))
    for f in metrics.get("faults", []):
        if f.get("applied") is False:
            _note(f"--fault {f.get('kind')}:{f.get('target')}@{f.get('at_s', 0):g} did nothing: "
                  f"{f.get('not_applied')}")
    reason = metrics["end_reason"]
    if reason == "interrupted":
        return EXIT_INTERRUPTED
    return EXIT_OK if reason in ("foraged", "max_time") else EXIT_PROBLEM


def cmd_agents(args) -> int:
    from coordinator.runtime.agents import run_agents

    return run_agents(args.join, args.robots, args.logs)


def cmd_report(args) -> int:
    from coordinator.runtime.run import report_run, summary_line

    run_dir = run_dir_arg(args.run_dir)
    metrics, scan = report_run(run_dir)
    if scan.damage is not None:
        print(f"[log] {scan.damage}", file=sys.stderr)
    if metrics is None:
        print("nothing written: the log has no usable header", file=sys.stderr)
        return EXIT_PROBLEM
    print(run_dir / "metrics.json")
    print(run_dir / "trajectories.png")
    print(summary_line(metrics))
    if scan.damage is not None:
        last = scan.ticks[-1]["t"] if scan.ticks else None
        print("reported from the ticks before the damage only: "
              + (f"ticks 0..{last}" if last is not None else "no tick"), file=sys.stderr)
        return EXIT_PROBLEM
    return EXIT_OK


def cmd_scenarios(args) -> int:
    from simworld.scenario import builtin_names, load_scenario

    for name in builtin_names():
        s = load_scenario(name)
        print(f"{name:12s} robots {len(s.robots):3d}  targets {len(s.targets)}  phases {s.phases}  "
              f"world {s.width_m}x{s.height_m} m")
    return 0


def cmd_check(args) -> int:
    from coordinator.check.invariants import check_run
    from wire.logcheck import scan_ticklog

    run_dir = run_dir_arg(args.run_dir)
    violations = check_run(run_dir)
    for v in violations:
        print(v)
    if violations and violations[0].startswith("[log] "):
        scan = scan_ticklog(run_dir / "ticks.log")
        if scan.header is None:
            print("invariants not checked: no intact header")
        else:
            last = scan.ticks[-1]["t"] if scan.ticks else None
            print("invariants checked only up to the damage: "
                  + (f"ticks 0..{last}" if last is not None else "no tick"))
    print(f"{len(violations)} violation(s)" if violations else "all invariants hold")
    return EXIT_PROBLEM if violations else EXIT_OK


def cmd_router(args) -> int:
    from wire.zenoh_bus import run_router

    return run_router(args.listen)  # 0 once stopped; 2 when it cannot listen (port taken, bad endpoint)


def cmd_plot_field(args) -> int:
    from coordinator.report.field_plot import plot_run_field

    run_dir = run_dir_arg(args.run)
    out = args.out
    if out is not None and out.exists() and not out.is_dir() and out.suffix.lower() != ".png":
        raise UsageError(f"--out {out}: exists and is not a directory (give a directory or a FILE.png)")
    if out is not None and out.suffix.lower() == ".png" and out.is_dir():
        raise UsageError(f"--out {out}: is a directory, not a .png file")
    print(plot_run_field(run_dir, args.robot, args.tick, out))
    return EXIT_OK


def cmd_view(args) -> int:
    from coordinator.view.server import view_forever

    return view_forever(args.run_dir, live=args.live, run_id=args.run_id, port=args.port,
                        open_browser=args.open, zenoh_config=args.zenoh_config)


def cmd_plot_anim(args) -> int:
    from coordinator.view.anim import write_animation

    print(write_animation(Path(args.run), args.out, every=args.every, fps=args.fps, dpi=args.dpi))
    return 0


def cmd_export(args) -> int:
    from coordinator.view.export import export_rosbag2

    print(export_rosbag2(Path(args.run_dir), args.out))
    return 0


def cmd_bench(args) -> int:
    out = Path(args.out) if args.out else None
    if args.bench == "brain":
        from coordinator.bench.brain import run_brain_bench

        result = run_brain_bench(out or Path("runs/bench-brain"))
    elif args.bench == "compare":
        from coordinator.bench.compare import run_compare

        result = run_compare(out or Path("runs/bench-compare"), cases=args.cases, seed=args.seed,
                             robots=args.robots, targets=args.targets, presets=args.presets or ("paper",))
    elif args.bench == "params":
        from coordinator.bench.params import run_params_bench

        result = run_params_bench(out or Path("runs/bench-params"))
    elif args.bench == "scale" and args.hosts > 1:
        from coordinator.bench.hosts import run_scale_hosts

        result = run_scale_hosts(out or Path("runs/bench-scale-hosts"), [int(n) for n in args.robots_list.split(",")],
                                 args.hosts, clock=args.clock, seconds=args.seconds)
    elif args.bench == "scale":
        from coordinator.bench.scale.bench import run_scale

        clocks = ["lockstep", "realtime"] if args.clock == "both" else [args.clock]
        result = run_scale(out or Path("runs/bench-scale"), [int(n) for n in args.robots_list.split(",")],
                           clocks=clocks, seconds=args.seconds,
                           profile=args.profile if args.profile is not None else "lockstep" in clocks,
                           deliveries=args.delivery.split(","), securities=args.security.split(","),
                           launcher=args.launcher)
    elif args.bench == "floor":
        from coordinator.bench.floor.bench import run_floor
        from coordinator.bench.floor.plan import BEACON_BYTES

        result = run_floor(out or Path("runs/bench-floor"), [int(n) for n in args.robots_list.split(",")],
                           seconds=args.seconds, divisions=[int(d) for d in args.cell_divisions.split(",")],
                           variants=["shoal", "bare"] if args.bare else ["shoal"], security=args.security,
                           warmup_s=args.warmup, beacon_bytes=args.beacon_bytes or BEACON_BYTES)
    elif args.bench == "gossip":
        from coordinator.bench.gossip import run_gossip_bench

        result = run_gossip_bench(out or Path("runs/bench-gossip"), cases=args.cases, seed=args.seed)
    elif args.bench == "reelect":
        from coordinator.bench.reelect import run_reelect

        result = run_reelect(out or Path("runs/bench-reelect"), trials=args.trials, runtime=args.runtime)
    elif args.bench == "chaos":
        from coordinator.bench.chaos import DEFAULT_DELAY, DEFAULT_LOSS, DEFAULT_SCENARIOS, run_chaos

        result = run_chaos(out or Path("runs/bench-chaos"), loss=cli_parser.floats(args.loss) or DEFAULT_LOSS,
                           delay=cli_parser.floats(args.delay) or DEFAULT_DELAY, seeds=args.seeds,
                           scenarios=tuple(args.scenarios.split(",")) if args.scenarios else DEFAULT_SCENARIOS,
                           kill_at=args.kill_at, max_time_s=args.max_time, quick=args.quick)
    elif args.bench == "realtime":
        from coordinator.bench.realtime import run_realtime_bench

        result = run_realtime_bench(out or Path("runs/bench-realtime" + ("-hog" if args.hog else "")),
                                    runs=args.runs, hog=args.hog,
                                    scenarios=args.scenarios.split(",") if args.scenarios else None)
    elif args.bench == "soak":
        from coordinator.bench.soak import run_soak

        result = run_soak(out or Path("runs/bench-soak"), robots=args.robots if args.robots_arg else 50,
                          duration_s=args.duration, period_s=args.period)
    else:  # pragma: no cover - argparse restricts choices
        raise SystemExit(f"unknown bench {args.bench}")
    return 0 if result is not None else 1


def build_parser():
    """The ``shoal`` parser (``coordinator.cli_parser``) wired to the commands of this module."""
    return cli_parser.build_parser({
        "run": cmd_run, "agents": cmd_agents, "report": cmd_report, "check": cmd_check, "router": cmd_router, "view": cmd_view,
        "export": cmd_export, "bench": cmd_bench, "scenarios": cmd_scenarios, "plot field": cmd_plot_field,
        "plot anim": cmd_plot_anim})


def _user_error(exc: BaseException) -> str | None:
    """The one-line message of a user or input error; None for anything else (a bug)."""
    from coordinator.runtime.faults import FaultSpecError
    from simworld.scenario import ScenarioError
    from wire.bus import BusError

    if isinstance(exc, OSError):
        name = exc.filename if exc.filename is not None else ""
        return f"{name}: {exc.strerror}" if name and exc.strerror else (str(exc) or type(exc).__name__)
    if isinstance(exc, (UsageError, ScenarioError, FaultSpecError, BusError, ValueError)):
        return str(exc) or type(exc).__name__
    return None


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)  # a usage error exits 2 with argparse's message
    if args.command == "bench":
        cli_parser.bench_args(parser, args)
    try:
        return args.fn(args)
    except KeyboardInterrupt:
        print("\ninterrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:
        from coordinator.runtime.run import RunFailed

        if isinstance(exc, RunFailed):
            print(f"shoal: run failed: {exc}", file=sys.stderr)
            return EXIT_PROBLEM
        message = _user_error(exc)
        if message is not None:
            print(f"shoal: error: {message}", file=sys.stderr)
            return EXIT_USAGE
        import traceback

        traceback.print_exc()
        print(f"shoal: internal error ({type(exc).__name__}): this is a bug in shoal, not in your input; "
              "please report it with the command line and the traceback above", file=sys.stderr)
        return EXIT_BUG


if __name__ == "__main__":
    sys.exit(main())

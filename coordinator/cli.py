"""The ``shoal`` command line (also ``python -m coordinator``)."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path


def _scenario(args):
    from coordinator.runtime.configs import load_run_scenario

    scenario = load_run_scenario(args.scenario)
    if getattr(args, "seed", None) is not None:
        scenario = dataclasses.replace(scenario, seed=args.seed)
    return scenario


def cmd_run(args) -> int:
    from coordinator.runtime.run import run_scenario, summary_line

    scenario = _scenario(args)
    run_dir, metrics = run_scenario(scenario, args.runtime, args.method, args.out, args.fault,
                                    args.clock, args.quiet, sys.argv, args.security, args.view)
    print(run_dir)
    print(summary_line(metrics))
    return 130 if metrics["end_reason"] == "interrupted" else 0


def cmd_scenarios(args) -> int:
    from simworld.scenario import builtin_names, load_scenario

    for name in builtin_names():
        s = load_scenario(name)
        print(f"{name:12s} robots {len(s.robots):3d}  targets {len(s.targets)}  phases {s.phases}  "
              f"world {s.width_m}x{s.height_m} m")
    return 0


def cmd_check(args) -> int:
    from coordinator.check import check_run

    violations = check_run(Path(args.run_dir))
    for v in violations:
        print(v)
    print(f"{len(violations)} violation(s)" if violations else "all invariants hold")
    return 1 if violations else 0


def cmd_router(args) -> int:
    from wire.zenoh_bus import run_router

    run_router(args.listen)
    return 0


def cmd_plot_field(args) -> int:
    from coordinator.field_plot import plot_run_field

    out = plot_run_field(Path(args.run), args.robot, args.tick, args.out)
    print(out)
    return 0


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
        from coordinator.bench_brain import run_brain_bench

        result = run_brain_bench(out or Path("runs/bench-brain"))
    elif args.bench == "compare":
        from coordinator.bench_compare import run_compare

        result = run_compare(out or Path("runs/bench-compare"), cases=args.cases, seed=args.seed,
                             robots=args.robots, targets=args.targets)
    elif args.bench == "params":
        from coordinator.bench_params import run_params_bench

        result = run_params_bench(out or Path("runs/bench-params"))
    elif args.bench == "scale":
        from coordinator.bench_scale import run_scale

        result = run_scale(out or Path("runs/bench-scale"), [int(n) for n in args.robots_list.split(",")],
                           clock=args.clock, seconds=args.seconds,
                           profile=args.profile if args.profile is not None else args.clock == "lockstep")
    elif args.bench == "gossip":
        from coordinator.bench_gossip import run_gossip_bench

        result = run_gossip_bench(out or Path("runs/bench-gossip"), cases=args.cases, seed=args.seed)
    elif args.bench == "reelect":
        from coordinator.bench_reelect import run_reelect

        result = run_reelect(out or Path("runs/bench-reelect"), trials=args.trials, runtime=args.runtime)
    elif args.bench == "realtime":
        from coordinator.bench_realtime import run_realtime_bench

        result = run_realtime_bench(out or Path("runs/bench-realtime" + ("-hog" if args.hog else "")),
                                    runs=args.runs, hog=args.hog,
                                    scenarios=args.scenarios.split(",") if args.scenarios else None)
    else:  # pragma: no cover - argparse restricts choices
        raise SystemExit(f"unknown bench {args.bench}")
    return 0 if result is not None else 1


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="shoal", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="run a scenario and write its run directory")
    r.add_argument("scenario", help="built-in name (see `shoal scenarios`) or a .toml path")
    r.add_argument("--runtime", choices=["processes", "inproc"], default="processes")
    r.add_argument("--clock", choices=["lockstep", "realtime"], default="lockstep")
    r.add_argument("--method", choices=["shoal", "fira"], default="shoal")
    r.add_argument("--seed", type=int, default=None)
    r.add_argument("--out", type=Path, default=None)
    r.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="kill:r3@5, pause:r3@5+3, garbage:all@0+60, kill:pilot@4, partition:x<35@3+6")
    r.add_argument("--quiet", action="store_true", help="no progress line")
    r.add_argument("--view", nargs="?", type=int, const=0, default=None, metavar="PORT",
                   help="processes runtime: watch the run live in the browser (printed URL; PORT default: free)")
    sec = r.add_mutually_exclusive_group()
    sec.add_argument("--tls", dest="security", action="store_const", const="tls", default="usrpwd",
                     help="processes runtime: TLS with mutual authentication (per-run CA) on top of "
                          "the default per-identity credentials and ACL")
    sec.add_argument("--insecure", dest="security", action="store_const", const="insecure",
                     help="processes runtime: a plain router, no credentials, no ACL")
    r.set_defaults(fn=cmd_run)

    s = sub.add_parser("scenarios", help="list the built-in scenarios")
    s.set_defaults(fn=cmd_scenarios)

    c = sub.add_parser("check", help="check a run's invariants from its tick log")
    c.add_argument("run_dir")
    c.set_defaults(fn=cmd_check)

    ro = sub.add_parser("router", help="run a zenoh router (loopback by default)")
    ro.add_argument("--listen", default="tcp/127.0.0.1:7447")
    ro.set_defaults(fn=cmd_router)

    pl = sub.add_parser("plot", help="figures from a run")
    plsub = pl.add_subparsers(dest="what", required=True)
    pf = plsub.add_parser("field", help="a robot's neural activity landscape (paper fig. 3b)")
    pf.add_argument("run")
    pf.add_argument("--robot", type=int, required=True)
    pf.add_argument("--tick", type=int, required=True)
    pf.add_argument("--out", type=Path, default=None)
    pf.set_defaults(fn=cmd_plot_field)

    pa = plsub.add_parser("anim", help="an animation of the run (GIF, or MP4 with ffmpeg)")
    pa.add_argument("run")
    pa.add_argument("-o", "--out", type=Path, default=None, help="FILE.gif or FILE.mp4 (default RUN/anim.gif)")
    pa.add_argument("--every", type=int, default=None, help="one frame every K ticks (default: about 200 frames)")
    pa.add_argument("--fps", type=float, default=20.0)
    pa.add_argument("--dpi", type=int, default=80)
    pa.set_defaults(fn=cmd_plot_anim)

    v = sub.add_parser("view", help="watch a run in the browser: its replay, or live")
    v.add_argument("run_dir", nargs="?", help="the run directory (live: read for what the stream missed)")
    v.add_argument("--live", nargs="?", const="", default=None, metavar="ENDPOINT",
                   help="live from the router at ENDPOINT (alone: from RUN_DIR/live.json)")
    v.add_argument("--run-id", default="*", help="live: the run to show ('*': the first one heard)")
    v.add_argument("--port", type=int, default=0, help="default: a free port")
    v.add_argument("--open", action="store_true", help="open the system browser")
    v.add_argument("--zenoh-config", default=None, help="live: a zenoh client config (json5)")
    v.set_defaults(fn=cmd_view)

    ex = sub.add_parser("export", help="export a run for other tools")
    ex.add_argument("run_dir")
    ex.add_argument("--format", choices=["rosbag2"], required=True)
    ex.add_argument("-o", "--out", type=Path, default=None, help="bag directory (default RUN_DIR/rosbag2)")
    ex.set_defaults(fn=cmd_export)

    b = sub.add_parser("bench", help="benchmarks: print numbers and write files")
    b.add_argument("bench", choices=["compare", "brain", "params", "scale", "gossip", "reelect", "realtime"])
    b.add_argument("--out", default=None)
    b.add_argument("--cases", type=int, default=None)
    b.add_argument("--seed", type=int, default=1)
    b.add_argument("--robots", dest="robots_arg", default=None,
                   help="compare: robots per case (9); scale: a list like 10,25,50,100")
    b.add_argument("--targets", type=int, default=2)
    b.add_argument("--clock", choices=["lockstep", "realtime"], default="lockstep")
    b.add_argument("--seconds", type=float, default=10.0, help="scale: seconds per size")
    b.add_argument("--profile", action=argparse.BooleanOptionalAction, default=None,
                   help="scale: py-spy profile of the largest size (default: lockstep only; py-spy's "
                        "sampling and write-out load the machine and would count as late real-time ticks)")
    b.add_argument("--trials", type=int, default=20)
    b.add_argument("--runs", type=int, default=3, help="realtime: real-time runs per scenario")
    b.add_argument("--hog", action="store_true", help="realtime: a busy-loop process takes one core during each run")
    b.add_argument("--scenarios", default=None,
                   help="realtime: a list like paper-4.2,dense25-s1 (default: the paper's three, dense25-s1..s3, dense50-s1)")
    b.add_argument("--runtime", choices=["processes", "inproc"], default="processes")
    b.set_defaults(fn=cmd_bench)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "bench":
        default_cases = {"compare": 20, "gossip": 200}
        args.cases = args.cases if args.cases is not None else default_cases.get(args.bench, 20)
        if args.bench == "scale":
            args.robots_list = args.robots_arg or "10,25,50,100"
        else:
            args.robots = int(args.robots_arg) if args.robots_arg else 9
    try:
        return args.fn(args)
    except KeyboardInterrupt:
        print("\ninterrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # clear one-line errors for user mistakes
        from coordinator.runtime.faults import FaultSpecError
        from simworld.scenario import ScenarioError

        if isinstance(exc, (ScenarioError, FaultSpecError, ValueError, FileNotFoundError)):
            print(f"shoal: error: {exc}", file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":
    sys.exit(main())

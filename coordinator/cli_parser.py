"""The ``shoal`` command line's parser: every command, every option with its help, and the
argument types that refuse a bad value with argparse's usage error (exit 2) before anything runs.
``coordinator.cli`` holds the commands and ``main``."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Callable, Mapping

DESCRIPTION = """\
Shoal: distributed swarm middleware for fish-inspired foraging with sub-groups (Li & Yang,
Biomimetics 2024). Every robot is its own OS process on Eclipse Zenoh; simworld plays the
world; the coordinator runs experiments, injects faults and records every tick in a run
directory (scenario.toml, ticks.log, metrics.json, trajectories.png, run.json)."""

EPILOG = """\
examples:
  shoal run paper-4.2                      run a built-in scenario (robot processes, lockstep)
  shoal run ./my.toml --seed 3 --out runs/mine
  shoal check runs/mine                    verify the tick log, then the invariants
  shoal report runs/mine                   rebuild metrics.json and the figures from ticks.log

exit status: 0 success, 1 a run or check found a problem, 2 a usage or input error,
130 interrupted, 70 a bug in shoal (please report it)."""


SEED_MAX = 2**62  # the scenario loader's range for ``seed``


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("shoal")
    except Exception:  # not installed (a source tree on PYTHONPATH)
        return "0.1.0"


def _seed(text: str) -> int:
    """argparse type of ``--seed``: an integer in [0, 2^62]."""
    try:
        value = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer in [0, 2^62], got {text!r}") from None
    if not 0 <= value <= SEED_MAX:
        raise argparse.ArgumentTypeError(f"expected an integer in [0, 2^62], got {text}")
    return value


def _port(text: str) -> int:
    try:
        value = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a TCP port in [0, 65535], got {text!r}") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"expected a TCP port in [0, 65535], got {text}")
    return value


def _positive_int(text: str) -> int:
    try:
        value = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text}")
    return value


def _nonneg_int(text: str) -> int:
    try:
        value = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text}")
    return value


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text}")
    return value


def _robot_ids(text: str) -> list[int]:
    """argparse type of a robot list: ``4-8``, ``4,6-7``."""
    from coordinator.runtime.join import JoinError, parse_robot_ids

    try:
        return parse_robot_ids(text)
    except JoinError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None

def _presets(text: str) -> tuple[str, ...]:
    """argparse type of ``bench --preset``: distinct known preset names, comma separated."""
    from agent.core.params import PRESETS

    names = tuple(t.strip() for t in text.split(","))
    bad = [n for n in names if n not in PRESETS]
    if bad or len(set(names)) != len(names) or not names:
        raise argparse.ArgumentTypeError(f"expected distinct names of {', '.join(PRESETS)}, comma separated, "
                                         f"got {text!r}")
    return names


def floats(text):
    return tuple(float(v) for v in text.split(",")) if text else None


def _preset_names() -> list[str]:
    from agent.core.params import PRESETS

    return list(PRESETS)


class _Formatter(argparse.RawDescriptionHelpFormatter):
    """Plain-text descriptions as written (paragraphs, examples), options with their defaults."""


def build_parser(handlers: Mapping[str, Callable]) -> argparse.ArgumentParser:
    """The ``shoal`` parser; ``handlers``: command name (``run``, ``plot field``, ...) -> its function."""
    p = argparse.ArgumentParser(prog="shoal", description=DESCRIPTION, epilog=EPILOG, formatter_class=_Formatter)
    p.add_argument("--version", action="version", version=f"shoal {_version()}", help="print the version and exit")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    r = sub.add_parser("run", help="run a scenario and write its run directory", formatter_class=_Formatter,
                       description="Run a scenario into a fresh run directory and print it with a one-line summary.")
    r.add_argument("scenario", help="a built-in name (see `shoal scenarios`), or a scenario file: a path with a "
                                    "'/' or ending in .toml (./NAME for a file named like a built-in)")
    r.add_argument("--runtime", choices=["processes", "inproc"], default="processes",
                   help="processes: one OS process per robot over a zenoh router (default); inproc: every "
                        "robot in this process on an in-memory bus, same semantics, lockstep only")
    r.add_argument("--clock", choices=["lockstep", "realtime"], default="lockstep",
                   help="lockstep: a tick waits for every robot, reproducible (default); realtime: a fixed "
                        "wall rate of dt_s on each robot's latest command (processes runtime only)")
    r.add_argument("--method", choices=["shoal", "fira"], default="shoal",
                   help="the robots' brain: shoal (the paper's, default) or the FIRA baseline")
    r.add_argument("--preset", choices=_preset_names(), default="paper",
                   help="the shoal brain's parameter preset: paper (the paper's reading, default) or tuned "
                        "(named deviations, docs/algorithms.md §9), under the scenario's own [params]")
    r.add_argument("--seed", type=_seed, default=None, metavar="N",
                   help="the run's seed, an integer in [0, 2^62] (default: the scenario's)")
    r.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="the run directory: absent or empty (default: runs/<time>-<scenario>)")
    r.add_argument("--force", action="store_true",
                   help="replace an existing non-empty --out DIR, once the new run has started")
    r.add_argument("--allow-large", action="store_true",
                   help="processes runtime: allow more robots than the cap (100: one OS process each)")
    r.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault (repeatable): kill:r3@5, pause:r3@5+3, garbage:all@0+60, kill:pilot@4, "
                        "pause:pilot:all@4+3, partition:x<35@3+6 (times in seconds); processes runtime: "
                        "kill:router@10+2, kill:simworld@10+2 (restarted after D wall seconds); network "
                        "(processes runtime, root): loss:all@0+60=10%%, delay:r3@5+10=50,25, cut:pilot@5+3, "
                        "bandwidth:all@0+60=200kbit")
    r.add_argument("--quiet", action="store_true", help="no progress line")
    r.add_argument("--view", nargs="?", type=_port, const=0, default=None, metavar="PORT",
                   help="processes runtime: watch the run live in the browser (printed URL; PORT default: free)")
    sec = r.add_mutually_exclusive_group()
    sec.add_argument("--tls", dest="security", action="store_const", const="tls", default=None,
                     help="processes runtime: TLS with mutual authentication (per-run CA) on top of "
                          "the default per-identity credentials and ACL")
    sec.add_argument("--insecure", dest="security", action="store_const", const="insecure",
                     help="processes runtime: a plain router, no credentials, no ACL")
    hosts = r.add_argument_group("several hosts (README \"Several hosts\")")
    hosts.add_argument("--listen", default=None, metavar="tcp/ADDR:PORT",
                       help="the router also listens on this address of this host (TLS there with --tls), "
                            "for the routers of joined hosts")
    hosts.add_argument("--remote-robots", type=_robot_ids, default=None, metavar="IDS",
                       help="these robots (e.g. 4-8) run on other hosts: writes RUN_DIR/join.json5 and prints "
                            "the `shoal agents` command to run there")
    hosts.add_argument("--join-timeout", type=_positive_float, default=120.0, metavar="S",
                       help="fail, naming the missing robots, if the remote robots have not joined after S "
                            "seconds (default %(default)s)")
    r.set_defaults(fn=handlers["run"])

    ag = sub.add_parser("agents", help="run robots of another host's run on this host (a join file)",
                        formatter_class=_Formatter,
                        description="Start this host's zenoh router, meshed to the run's router, and the robot "
                                    "processes as its clients; carry out the run's kill/pause faults for them; "
                                    "end when the run ends. Exit 2 for a missing, wrong or refused join file.")
    ag.add_argument("--join", type=Path, required=True, metavar="FILE",
                    help="the run's join file (RUN_DIR/join.json5 of `shoal run --remote-robots`)")
    ag.add_argument("--robots", type=_robot_ids, default=None, metavar="IDS",
                    help="which of the join file's robots run here, e.g. 4-6 (default: all of them)")
    ag.add_argument("--logs", type=Path, default=None, metavar="DIR",
                    help="write this host's router and robot logs here (default: robots to standard error)")
    ag.set_defaults(fn=handlers["agents"])

    s = sub.add_parser("scenarios", help="list the built-in scenarios")
    s.set_defaults(fn=handlers["scenarios"])

    c = sub.add_parser("check", help="verify a run's tick log, then check its invariants",
                       description="Verify RUN_DIR/ticks.log (framing, records, order, CRCs) and name its first "
                                   "damage, then check the swarm's invariants on the intact ticks. Exit 1 on "
                                   "damage or a violation.")
    c.add_argument("run_dir", metavar="RUN_DIR", help="a run directory (it holds ticks.log)")
    c.set_defaults(fn=handlers["check"])

    rp = sub.add_parser("report", help="rebuild a run's metrics.json and figures from its tick log",
                        description="Rebuild RUN_DIR/metrics.json and trajectories.png from ticks.log alone (as the "
                                    "run wrote them; the live sections 'messages' and 'processes' are kept). "
                                    "A damaged log is reported up to its damage, exit 1.")
    rp.add_argument("run_dir", metavar="RUN_DIR", help="a run directory (it holds ticks.log)")
    rp.set_defaults(fn=handlers["report"])

    ro = sub.add_parser("router", help="run a zenoh router (loopback by default)")
    ro.add_argument("--listen", default="tcp/127.0.0.1:7447", metavar="ENDPOINT",
                    help="the endpoint to listen on (default %(default)s); exit 2 when it cannot")
    ro.set_defaults(fn=handlers["router"])

    pl = sub.add_parser("plot", help="figures from a run")
    plsub = pl.add_subparsers(dest="what", required=True, metavar="FIGURE")
    pf = plsub.add_parser("field", help="a robot's neural activity landscape (paper fig. 3b)")
    pf.add_argument("run", metavar="RUN_DIR", help="a run directory")
    pf.add_argument("--robot", type=_nonneg_int, required=True, metavar="ID", help="the robot's id")
    pf.add_argument("--tick", type=_nonneg_int, required=True, metavar="T", help="the tick")
    pf.add_argument("--out", type=Path, default=None, metavar="PATH",
                    help="a directory, or FILE.png (default: RUN_DIR/field-r<ID>-t<T>-<field>.png)")
    pf.set_defaults(fn=handlers["plot field"])

    pa = plsub.add_parser("anim", help="an animation of the run (GIF, or MP4 with ffmpeg)")
    pa.add_argument("run", metavar="RUN_DIR", help="a run directory")
    pa.add_argument("-o", "--out", type=Path, default=None, help="FILE.gif or FILE.mp4 (default RUN/anim.gif)")
    pa.add_argument("--every", type=_positive_int, default=None,
                    help="one frame every K ticks (default: about 200 frames)")
    pa.add_argument("--fps", type=_positive_float, default=20.0, help="frames per second (default %(default)s)")
    pa.add_argument("--dpi", type=_positive_int, default=80, help="resolution (default %(default)s)")
    pa.set_defaults(fn=handlers["plot anim"])

    v = sub.add_parser("view", help="watch a run in the browser: its replay, or live")
    v.add_argument("run_dir", nargs="?", help="the run directory (live: read for what the stream missed)")
    v.add_argument("--live", nargs="?", const="", default=None, metavar="ENDPOINT",
                   help="live from the router at ENDPOINT (alone: from RUN_DIR/live.json)")
    v.add_argument("--run-id", default="*", help="live: the run to show ('*': the first one heard)")
    v.add_argument("--port", type=_port, default=0, help="the HTTP port (default: a free port)")
    v.add_argument("--open", action="store_true", help="open the system browser")
    v.add_argument("--zenoh-config", default=None, help="live: a zenoh client config (json5)")
    v.set_defaults(fn=handlers["view"])

    ex = sub.add_parser("export", help="export a run for other tools")
    ex.add_argument("run_dir", metavar="RUN_DIR", help="a run directory")
    ex.add_argument("--format", choices=["rosbag2"], required=True, help="the output format")
    ex.add_argument("-o", "--out", type=Path, default=None, help="bag directory (default RUN_DIR/rosbag2)")
    ex.set_defaults(fn=handlers["export"])

    b = sub.add_parser("bench", help="benchmarks: print numbers and write files")
    b.add_argument("bench", choices=["compare", "brain", "params", "scale", "floor", "gossip", "reelect", "chaos",
                                    "soak", "realtime"],
                   help="which benchmark")
    b.add_argument("--out", default=None, metavar="DIR", help="output directory (default runs/bench-<name>)")
    b.add_argument("--cases", type=_positive_int, default=None,
                   help="compare: cases (default 20); gossip: cases (default 200)")
    b.add_argument("--seed", type=_seed, default=1, help="compare, gossip: the seed of the cases (default 1)")
    b.add_argument("--robots", dest="robots_arg", default=None,
                   help="compare: robots per case (9); scale, floor: a list like 10,25,50,100")
    b.add_argument("--targets", type=_positive_int, default=2, help="compare: targets per case (default 2)")
    b.add_argument("--preset", dest="presets", type=_presets, default=None, metavar="LIST",
                   help="compare: the shoal arms' parameter presets, comma separated, e.g. paper,tuned "
                        "(default paper)")
    b.add_argument("--clock", choices=["lockstep", "realtime", "both"], default="lockstep",
                   help="scale: the clock (both: lockstep, then real time up to the N where it breaks)")
    b.add_argument("--delivery", default="cells",
                   help="scale: pose delivery, 'cells' (neighbour-only cell subscriptions), 'broadcast' (every "
                        "robot subscribes to every pose) or both, comma-separated")
    b.add_argument("--security", default="usrpwd",
                   help="scale: insecure, usrpwd (identities + ACL, the default) or tls, comma-separated for a column; "
                        "floor: insecure or usrpwd")
    b.add_argument("--launcher", choices=["warm", "spawn"], default="warm",
                   help="scale: robots forked by the warm launcher (default) or each spawned")
    b.add_argument("--seconds", type=_positive_float, default=10.0, help="scale: seconds per size; floor: "
                   "wall seconds measured per size")
    fl = b.add_argument_group("floor")
    fl.add_argument("--cell-divisions", default="5",
                    help="floor: cells of R/d for each d of a list like 2,3,5 (5 is Shoal's; default 5)")
    fl.add_argument("--bare", action="store_true",
                    help="floor: also run the robots on plain zenoh-python (a list and an Event) beside Shoal's adapter")
    fl.add_argument("--warmup", type=_positive_float, default=2.0, help="floor: wall seconds of warm-up per size")
    fl.add_argument("--beacon-bytes", type=_positive_int, default=None,
                    help="floor: the beacon's size (default: a real run's, coordinator.bench.floor.plan)")
    b.add_argument("--hosts", type=_positive_int, default=1,
                   help="scale: spread the robots over K network-namespace hosts, one router each (root)")
    b.add_argument("--profile", action=argparse.BooleanOptionalAction, default=None,
                   help="scale: py-spy profile of the largest size (default: lockstep only; py-spy's "
                        "sampling and write-out load the machine and would count as late real-time ticks)")
    b.add_argument("--trials", type=_positive_int, default=20, help="reelect: trials (default 20)")
    b.add_argument("--runtime", choices=["processes", "inproc"], default="processes", help="reelect: the runtime")
    rt = b.add_argument_group("realtime")
    rt.add_argument("--runs", type=_positive_int, default=3, help="realtime: real-time runs per scenario")
    rt.add_argument("--hog", action="store_true", help="realtime: a busy-loop process takes one core during each run")
    ch = b.add_argument_group("chaos (needs root: network faults) and soak")
    ch.add_argument("--loss", default=None, help="chaos: loss percentages, e.g. 0,5,10,20,30 (the default)")
    ch.add_argument("--delay", default=None, help="chaos: one-way delays in ms (jitter half), e.g. 0,20,50,100")
    ch.add_argument("--seeds", type=_positive_int, default=2, help="chaos: seeds per cell")
    ch.add_argument("--scenarios", default=None,
                    help="chaos: e.g. paper-4.2,chaos-25 (the default); realtime: e.g. paper-4.2,dense25-s1 "
                         "(default: the paper's three, dense25-s1..s3, dense50-s1)")
    ch.add_argument("--kill-at", type=float, default=4.0, help="chaos: kill:pilot at this time (negative: none)")
    ch.add_argument("--max-time", type=_positive_float, default=None,
                    help="chaos: seconds per run (default per scenario)")
    ch.add_argument("--quick", action="store_true", help="chaos: loss 0,20 x delay 0,50, one seed, paper-4.2, 12 s")
    ch.add_argument("--duration", type=_positive_float, default=1800.0, help="soak: seconds (default 30 minutes)")
    ch.add_argument("--period", type=_positive_float, default=10.0, help="soak: seconds between samples")
    b.set_defaults(fn=handlers["bench"])
    return p


def bench_args(parser: argparse.ArgumentParser, args) -> None:
    for name in ("loss", "delay"):
        try:
            floats(getattr(args, name))
        except ValueError:
            parser.error(f"argument --{name}: expected numbers separated by commas, got {getattr(args, name)!r}")
    default_cases = {"compare": 20, "gossip": 200}
    args.cases = args.cases if args.cases is not None else default_cases.get(args.bench, 20)
    if args.bench == "floor":
        args.robots_list = args.robots_arg or "25,50,100,200"
        for name, text in (("robots", args.robots_list), ("cell-divisions", args.cell_divisions)):
            try:
                values = [int(v) for v in text.split(",")]
            except ValueError:
                values = []
            if not values or min(values) < 1:
                parser.error(f"argument --{name}: expected positive integers separated by commas, got {text!r}")
        if args.security not in ("insecure", "usrpwd"):
            parser.error(f"argument --security: floor runs insecure or usrpwd, got {args.security!r}")
    elif args.bench == "scale":
        args.robots_list = args.robots_arg or "10,25,50,100"
        try:
            sizes = [int(n) for n in args.robots_list.split(",")]
        except ValueError:
            sizes = []
        if not sizes or min(sizes) < 1:
            parser.error(f"argument --robots: expected a list of robot counts like 10,25,50, got {args.robots_list!r}")
        for name, allowed in (("delivery", ("cells", "broadcast")), ("security", ("insecure", "usrpwd", "tls"))):
            values = getattr(args, name).split(",")
            if not values or any(v not in allowed for v in values):
                parser.error(f"argument --{name}: expected some of {', '.join(allowed)} (comma-separated), "
                             f"got {getattr(args, name)!r}")
    else:
        try:
            args.robots = int(args.robots_arg) if args.robots_arg else 9
        except ValueError:
            parser.error(f"argument --robots: expected a robot count, got {args.robots_arg!r}")
        if args.robots < 1:
            parser.error(f"argument --robots: expected a robot count >= 1, got {args.robots}")

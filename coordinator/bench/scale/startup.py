"""Where a scale run's start-up goes: launch to tick 0, from the stamps every process wrote to its
log (``wire.startup``), in ``scale.json`` row ``startup`` and one line per size.

``startup_timeline(run_dir, launch_s, first_tick_s)``, all on ``CLOCK_MONOTONIC``:

- ``at_s``: when, after launch, the robots passed each phase (``main``: forked and running,
  ``session``: zenoh session open, ``config``: ``RobotConfig`` in hand, ``declared``:
  subscriptions and token declared, ``token_seen``: simworld first saw its token, ``tick0``: its
  first command published), each as ``[p50, max]`` over the robots, then simworld's
  ``world_robots_up`` (every token seen) and ``world_tick0`` (tick 0 advanced), and the bench's
  ``first_tick`` (the first tick event heard, by the ``/proc`` sampler's clock: up to a sampling
  period late, and more when the sampler is starved; ``row["launch_to_first_tick_s"]``);
- ``phase_s``: the same per robot as durations, ``[p50, max]``: ``open`` (main to session),
  ``config`` (session to config), ``declare`` (config to declared), ``seen`` (declared to
  simworld seeing the token), ``tick0`` (declared to its first command published);
- ``phase_cpu_s``: a robot's CPU (all its threads) in those phases, ``[p50, max]``, and
  ``to_tick0``, all of it from its start (the fork) to its first command;
- ``robots``: how many robots wrote stamps;
- ``cpu_s`` (with a ``proc_stats.ChildSampler``): CPU seconds each process had used by the
  first tick (its last ``/proc`` sample before it): ``robot`` ``[p50, max]``, ``robots`` (their
  sum), ``router``, ``simworld``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

from coordinator.bench.scale.proc_stats import ChildSampler
from coordinator.bench.scale.timeline import quantile
from wire.startup import read_stamps

ROBOT_PHASES = ("main", "session", "config", "declared", "tick0")
DURATIONS = (("open", "main", "session"), ("config", "session", "config"), ("declare", "config", "declared"),
             ("seen", "declared", "token_seen"), ("tick0", "declared", "tick0"))


def startup_timeline(run_dir: Path, launch_s: float, first_tick_s: Optional[float],
                     sampler: Optional[ChildSampler] = None) -> Optional[dict]:
    """The start-up timeline of a run (module doc); None if no robot wrote stamps."""
    logs = Path(run_dir) / "logs"
    world = read_stamps(logs / "simworld.log") or {}
    tokens = {int(r): t for r, t in (world.get("tokens") or {}).items()}
    robots: dict[int, dict] = {}
    for path in logs.glob("robot-*.log"):
        stamps = read_stamps(path)
        if stamps is None:
            continue
        rid = int(path.stem.split("-", 1)[1])
        if rid in tokens:
            stamps["token_seen"] = tokens[rid]
        robots[rid] = stamps
    if not robots:
        return None

    def spread(xs: list[float]) -> Optional[list[float]]:
        return [round(quantile(xs, 0.5), 3), round(max(xs), 3)] if xs else None

    at = {p: spread([s[p] - launch_s for s in robots.values() if p in s]) for p in (*ROBOT_PHASES[:4], "token_seen", "tick0")}
    for mark in ("robots_up", "tick0"):
        at["world_" + mark] = round(world[mark] - launch_s, 3) if mark in world else None
    at["first_tick"] = round(first_tick_s - launch_s, 3) if first_tick_s is not None else None
    phase = {name: spread([s[b] - s[a] for s in robots.values() if a in s and b in s])
             for name, a, b in DURATIONS}
    cpus = [s.get("cpu_s") or {} for s in robots.values()]
    phase_cpu = {name: spread([c[b] - c[a] for c in cpus if a in c and b in c])
                 for name, a, b in DURATIONS if b != "token_seen"}
    phase_cpu["to_tick0"] = spread([c["tick0"] for c in cpus if "tick0" in c])
    out = {"robots": len(robots), "at_s": at, "phase_s": phase, "phase_cpu_s": phase_cpu}
    if sampler is not None and first_tick_s is not None:
        out["cpu_s"] = _cpu_to(sampler, first_tick_s, spread)
    return out


def _cpu_to(sampler: ChildSampler, until_s: float, spread) -> dict:
    """CPU seconds of each role's processes at their last sample before ``until_s``."""
    def cpu(role: str) -> list[float]:
        return [max((smp[1] for smp in p.samples if smp[0] <= until_s), default=0.0) for p in sampler.by_role(role)]

    robots = cpu("robot")
    return {"robot": spread(robots), "robots": round(sum(robots), 2), "router": round(sum(cpu("router")), 2),
            "simworld": round(sum(cpu("simworld")), 2)}


def format_startup(row: dict) -> str:
    """One line: when the robots passed each phase (p50/max s after launch)."""
    tl = row.get("startup")
    if not tl:
        return "  start-up: no stamps"
    at = tl["at_s"]
    parts = [f"{p} {v[0]:.2f}/{v[1]:.2f}" for p, v in at.items() if isinstance(v, list)]
    parts += [f"{p} {at[p]:.2f}" for p in ("world_robots_up", "world_tick0", "first_tick") if at.get(p) is not None]
    dur = [f"{p} {v[0]:.3f}/{v[1]:.3f}" for p, v in tl["phase_s"].items() if v]
    pcpu = [f"{p} {1e3 * v[0]:.1f}/{1e3 * v[1]:.1f}" for p, v in (tl.get("phase_cpu_s") or {}).items() if v]
    cpu = tl.get("cpu_s")
    return (f"  start-up (s after launch, p50/max over {tl['robots']} robots): " + ", ".join(parts)
            + "\n  start-up phases (s, p50/max): " + ", ".join(dur)
            + "\n  robot CPU in them (ms, p50/max): " + ", ".join(pcpu)
            + (f"\n  CPU s by tick 0: robot {cpu['robot']} (p50/max), robots {cpu['robots']}, router {cpu['router']}, "
               f"simworld {cpu['simworld']}" if cpu else ""))

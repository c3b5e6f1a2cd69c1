"""``profile.txt`` of ``shoal bench scale``: the profiled run's CPU, scheduling and tick timeline,
then per process its threads and its py-spy stacks (self lines and inclusive functions)."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Optional

from coordinator.bench.scale.profiler import RATE_HZ, Profiler


def _frame_label(frame: str, line: bool = True) -> str:
    """py-spy raw frame 'func (path/to/file.py:123)' -> 'func (file.py:123)' (or 'func (file.py)')."""
    if " (" in frame and frame.endswith(")"):
        func, loc = frame.rsplit(" (", 1)
        loc = loc[:-1].rsplit("/", 1)[-1]
        if not line:
            loc = loc.rsplit(":", 1)[0]
        return f"{func} ({loc})"
    return frame


def read_pyspy(path: Path, main_thread_only: bool = False) -> list[tuple[list[str], int]]:
    """Stacks (outermost first, the thread frame removed) and sample counts of a raw file."""
    out = []
    if not path.exists():
        return out
    for line in path.read_text().splitlines():
        stack, _, n = line.rpartition(" ")
        if not stack or not n.isdigit():
            continue
        frames = stack.split(";")
        if frames and frames[0].startswith("thread ("):
            if main_thread_only and not frames[0].endswith("MainThread"):
                continue
            frames = frames[1:]
        if frames:
            out.append((frames, int(n)))
    return out


def summarise_stacks(stacks: list[tuple[list[str], int]], top: int = 12) -> list[str]:
    """Top self frames (by line) and inclusive functions of py-spy stacks, in % of samples."""
    total = sum(n for _f, n in stacks)
    if total == 0:
        return ["    (no samples)"]
    self_c: Counter = Counter()
    incl_c: Counter = Counter()
    for frames, n in stacks:
        self_c[_frame_label(frames[-1])] += n
        for f in {_frame_label(f, line=False) for f in frames}:
            incl_c[f] += n
    skip = {"<module> (__main__.py)", "_run_module_as_main (<frozen runpy>)", "_run_code (<frozen runpy>)",
            "Thread._bootstrap (threading.py)", "Thread._bootstrap_inner (threading.py)", "Thread.run (threading.py)"}
    out = [f"    {total} samples; self (leaf line):"]
    out += [f"      {100 * c / total:5.1f} %  {f}" for f, c in self_c.most_common(top)]
    out.append("    inclusive (function on the stack):")
    inclusive = [(f, c) for f, c in incl_c.most_common(top + len(skip)) if f not in skip][:top + 6]
    out += [f"      {100 * c / total:5.1f} %  {f}" for f, c in inclusive]
    return out


def _thread_lines(profiler: Profiler, name: str) -> list[str]:
    th = profiler.threads.get(name)
    if not th:
        return ["  (no per-thread counters: the process was gone)"]
    total = sum(v["cpu_pct"] for v in th.values())
    out = [f"  threads over {profiler.window_s:.1f} s wall ({profiler.ticks_in_window} ticks): CPU % of one core "
           f"(total {total:.1f} %), run-queue wait % of wall (runnable but not running), times scheduled in per s:"]
    for k, v in sorted(th.items(), key=lambda kv: -kv[1]["cpu_pct"]):
        if v["cpu_pct"] > 0.05 or v["runq_wait_pct"] > 0.05:
            out.append(f"    {k:16s} cpu {v['cpu_pct']:5.1f} %  runq-wait {v['runq_wait_pct']:5.1f} %  "
                       f"{v['switches_per_s']:7.1f} /s")
    return out


def write_profile(path: Path, profiler: Optional[Profiler], row: Optional[dict], clock: str) -> None:
    """``profile.txt`` for the profiled size's ``row`` (None: that size never ran)."""
    n = row["robots"] if row else "?"
    lines = [f"Profile of the scale bench ({clock}), N = {n} robots (run {row['run_dir'] if row else '?'})."]
    if row:
        lines += _run_lines(row) + _timeline_lines(row.get("timeline"))
    if profiler is None or not profiler.started:
        lines.append("(no profile: the run never reached the profiling tick)")
        path.write_text("\n".join(lines) + "\n")
        return
    lines.append(f"Profiles from tick {profiler.at_tick}, ~{profiler.duration_s:.0f} s, py-spy {RATE_HZ} Hz non-blocking, niced.")
    lines += profiler.notes
    if "simworld" in profiler.targets:
        lines += _simworld_lines(profiler)
    robots = [k for k in profiler.targets if k.startswith("robot-")]
    if robots:
        lines += _robot_lines(profiler, robots)
    path.write_text("\n".join(lines) + "\n")


def _run_lines(row: dict) -> list[str]:
    return [
        f"Run: {row['ticks']} ticks at {row['ticks_per_s']} ticks/s; CPU in the steady window "
        f"(% of one core; the machine has 200 %): robots {row.get('robot_cpu_pct_total')} in total "
        f"({row.get('robot_cpu_pct_mean')} each), router {row.get('router_cpu_pct')}, simworld "
        f"{row.get('simworld_cpu_pct')}; other processes on the machine {row.get('other_cpu_pct')} "
        f"(whole run); load average {row.get('loadavg_before')} -> {row.get('loadavg_after')}; machine over the run "
        f"(/proc/stat, % of both CPUs): {row.get('machine')}.",
        f"Scheduling: a robot's main thread waited {row.get('robot_runqueue_wait_ms_per_tick')} ms per tick "
        f"on a run queue and was scheduled in {row.get('robot_wakeups_per_tick')} times per tick; simworld's "
        f"{row.get('simworld_runqueue_wait_ms_per_tick')} ms and {row.get('simworld_wakeups_per_tick')} times."]


_PHASES = (("period", "tick period (first Sense(t) -> first Sense(t+1))"),
           ("sense_span", "simworld publishing the N Sense(t)"),
           ("sense_to_beacon", "a robot's Sense(t) -> its beacon published"),
           ("beacon_to_cmd", "its beacon -> its Cmd(t) (waiting for neighbours, decide)"),
           ("sense_to_cmd", "a robot's Sense(t) -> its Cmd(t)"),
           ("last_cmd", "first Sense(t) -> the last robot's Cmd(t)"),
           ("turnaround", "last Cmd(t) -> first Sense(t+1) (simworld integrates, logs, senses)"))


def _timeline_lines(tl: Optional[dict]) -> list[str]:
    if not tl:
        return []
    lines = [f"Tick timeline over {tl['ticks']} steady ticks (an extra zenoh subscriber heard every "
             "sense, beacon and command; ms, p50 / p90):"]
    if tl.get("observer_lagged"):
        lines.append("  (UNRELIABLE: the observer's own arrival stamps lagged the robots' beacon stamps "
                     "-- it was starved too; read only 'period' and 'last_cmd')")
    for k, what in _PHASES:
        lines.append(f"  {tl.get(k + '_p50_ms')!s:>8} / {tl.get(k + '_p90_ms')!s:>8}  {what}")
    return lines


def _simworld_lines(profiler: Profiler) -> list[str]:
    lines = ["", f"== simworld (pid {profiler.targets['simworld']})"]
    lines += _thread_lines(profiler, "simworld")
    lines.append("  CPU profile (py-spy --gil: the thread holding the GIL, i.e. running Python):")
    lines += summarise_stacks(read_pyspy(profiler.out_dir / "pyspy-simworld-cpu.txt"))
    lines.append("  wall-clock profile of the main thread (py-spy --idle: waiting included):")
    lines += summarise_stacks(read_pyspy(profiler.out_dir / "pyspy-simworld-wall.txt", main_thread_only=True))
    return lines


def _robot_lines(profiler: Profiler, robots: list[str]) -> list[str]:
    lines = ["", f"== robots {', '.join(robots)}"]
    for r in robots:
        lines.append(f" {r} (pid {profiler.targets[r]}):")
        lines += _thread_lines(profiler, r)
    stacks = [st for r in robots for st in read_pyspy(profiler.out_dir / f"pyspy-{r}-cpu.txt")]
    lines.append(f"  CPU profile, {len(robots)} robots together (py-spy --gil):")
    lines += summarise_stacks(stacks, top=20)
    lines.append(f"  wall-clock profile of {robots[0]}'s main thread (py-spy --idle):")
    lines += summarise_stacks(read_pyspy(profiler.out_dir / f"pyspy-{robots[0]}-wall.txt", main_thread_only=True))
    return lines

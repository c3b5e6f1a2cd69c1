"""Profiling one scale run from the side, at its largest N: ``py-spy record`` on simworld and a
few robots, and per-thread CPU and run-queue wait from ``/proc`` (``profile_text`` writes them
up in ``profile.txt``)."""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Optional

from coordinator.bench.scale import proc_stats


RATE_HZ = 50


class Profiler:
    """From ``at_tick`` for ``duration_s``: ``py-spy record`` on simworld and on a few robots
    (``--gil``: where Python CPU goes; ``--idle --threads``, simworld and the first robot only:
    where the main thread's wall time goes), and per-thread CPU / run-queue wait from /proc."""

    def __init__(self, out_dir: Path, at_tick: int, duration_s: float = 8.0, robots: tuple = (0,)):
        self.out_dir = out_dir
        self.at_tick = at_tick
        self.duration_s = duration_s
        self.robots = robots
        self.started = False
        self.procs: list[subprocess.Popen] = []
        self.threads: dict[str, dict] = {}
        self.targets: dict[str, int] = {}
        self.notes: list[str] = []
        self._t0: dict[str, tuple[float, dict]] = {}
        self.window_s = 0.0
        self.ticks_in_window: Optional[int] = None

    @staticmethod
    def pyspy() -> Optional[str]:
        local = Path(sys.executable).parent / "py-spy"
        return str(local) if local.exists() else shutil.which("py-spy")

    def maybe_start(self, sampler: proc_stats.ChildSampler, tick: Optional[int]) -> None:
        if self.started or tick is None or tick < self.at_tick:
            return
        self.started = True
        robots = {p.robot: p.pid for p in sampler.by_role("robot")}
        sim = sampler.by_role("simworld")
        if sim:
            self.targets["simworld"] = sim[0].pid
        for r in self.robots:
            if r in robots:
                self.targets[f"robot-{r}"] = robots[r]
        pyspy = self.pyspy()
        first_robot = next((n for n in self.targets if n.startswith("robot-")), None)
        for name, pid in self.targets.items():
            self._t0[name] = (time.monotonic(), proc_stats.thread_sched(pid))
            if pyspy is None:
                continue
            modes = [("cpu", ["--gil"])]
            if name in ("simworld", first_robot):
                modes.append(("wall", ["--idle", "--threads"]))
            for mode, flags in modes:
                out = self.out_dir / f"pyspy-{name}-{mode}.txt"
                err = open(self.out_dir / f"pyspy-{name}-{mode}.log", "wb")
                # niced and at 50 Hz: the robots' own phase timers are the always-on measurement;
                # py-spy must not starve them (at 100 Hz on 4 processes it cost ~30 % of ticks/s)
                self.procs.append(subprocess.Popen(
                    ["nice", "-n", "10", pyspy, "record", "--pid", str(pid), "--duration", str(int(self.duration_s)),
                     "--rate", str(RATE_HZ),
                     "--format", "raw", "--nonblocking", *flags, "--output", str(out)],
                    stdout=err, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL))
                err.close()
        if pyspy is None:
            self.notes.append("py-spy not found: no stacks, per-thread CPU only")
        self._tick0 = tick
        self._sampler = sampler
        threading.Thread(target=self._snapshots, daemon=True).start()

    def _snapshots(self) -> None:
        """Per-thread counters every 0.5 s until the window ends or the processes are gone."""
        end = time.monotonic() + self.duration_s
        while True:
            time.sleep(0.5)
            if not self._snapshot() or time.monotonic() >= end:
                return

    def _snapshot(self) -> bool:
        tick1 = self._sampler.progress()
        got = False
        for name, pid in self.targets.items():
            t0, before = self._t0[name]
            after = proc_stats.thread_sched(pid)
            dt = time.monotonic() - t0
            if not after:
                continue
            got = True
            rows = {}
            for k in sorted(set(after) | set(before)):
                c0, w0, n0 = before.get(k, (0.0, 0.0, 0))
                c1, w1, n1 = after.get(k, (0.0, 0.0, 0))
                rows[k] = {"cpu_pct": round(100.0 * (c1 - c0) / dt, 2),
                           "runq_wait_pct": round(100.0 * (w1 - w0) / dt, 2),
                           "switches_per_s": round((n1 - n0) / dt, 1)}
            self.threads[name] = rows
            self.window_s = dt
            self.ticks_in_window = (tick1 - self._tick0) if isinstance(tick1, int) else None
        return got

    def finish(self, timeout_s: float = 20.0) -> None:
        end = time.monotonic() + timeout_s
        for p in self.procs:
            try:
                p.wait(timeout=max(end - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(timeout=3)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()

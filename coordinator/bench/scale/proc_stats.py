"""CPU and memory of the processes of a run, sampled from ``/proc`` (Linux only).

CPU is ``utime + stime`` of ``/proc/<pid>/stat`` (all threads of the process; the kernel scales
these to the scheduler's exact runtime, ``docs/zenoh.md`` section "How things were
measured"). Percentages are of **one core** (a 2-core machine has 200 %). Peak RSS is ``VmHWM``
of ``/proc/<pid>/status``. Per-thread CPU (``/proc/<pid>/task/<tid>/stat``, named by ``comm``:
``python`` is the main thread, ``rx-0``/``net-0``/``tx-0``/``app-*`` are zenoh's) tells Python
work from zenoh's own.

``ChildSampler`` runs a thread that finds the children of this process that belong to one run
directory (by their command line), classifies them (``router``, ``simworld``, ``robot``), and
samples them every ``period_s``. A caller-supplied ``progress()`` (e.g. the latest tick) is
stored with every sample, so a steady-state window can be cut by tick afterwards
(``window_samples``). Nothing here decides anything about the run; it only watches.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Optional

CLK_TCK = os.sysconf("SC_CLK_TCK")


def read_stat(pid: int, task: Optional[int] = None) -> Optional[tuple[int, str, float]]:
    """(ppid, state, cpu seconds) of a process (or one of its threads), None if it is gone."""
    path = f"/proc/{pid}/stat" if task is None else f"/proc/{pid}/task/{task}/stat"
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError:
        return None
    rest = data[data.rindex(b")") + 2:].split()
    return int(rest[1]), rest[0].decode(), (int(rest[11]) + int(rest[12])) / CLK_TCK


def read_schedstat(pid: int, task: Optional[int] = None) -> Optional[tuple[float, float, int]]:
    """(seconds on CPU, seconds runnable but waiting for a CPU, times scheduled in) of a process's
    main thread (or of thread ``task``), from ``/proc/<pid>/schedstat``; None if unavailable.
    The wait is scheduling latency: time a woken thread spent on a run queue."""
    path = f"/proc/{pid}/schedstat" if task is None else f"/proc/{pid}/task/{task}/schedstat"
    try:
        with open(path, "rb") as f:
            a, b, c = f.read().split()[:3]
    except (OSError, ValueError):
        return None
    return int(a) / 1e9, int(b) / 1e9, int(c)


def read_comm(pid: int, task: Optional[int] = None) -> str:
    path = f"/proc/{pid}/comm" if task is None else f"/proc/{pid}/task/{task}/comm"
    try:
        with open(path) as f:
            return f.read().strip()
    except OSError:
        return "?"


def read_hwm_kb(pid: int) -> Optional[int]:
    """Peak resident set size (VmHWM) in kB, None if gone."""
    try:
        with open(f"/proc/{pid}/status", "rb") as f:
            for line in f:
                if line.startswith(b"VmHWM:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def read_smaps_rollup_kb(pid: int) -> dict[str, int]:
    """``Pss``, ``Anonymous``, ``Shared_Clean``, ... (kB) of ``/proc/<pid>/smaps_rollup``; {} if gone.
    RSS counts shared pages in full in every process that maps them (zenoh's shared-memory
    pools of other processes, for one): PSS and Anonymous say what a process really costs."""
    out = {}
    try:
        with open(f"/proc/{pid}/smaps_rollup", "rb") as f:
            for line in f:
                parts = line.split()
                if len(parts) >= 2 and parts[0].endswith(b":") and parts[1].isdigit():
                    out[parts[0][:-1].decode()] = int(parts[1])
    except OSError:
        return {}
    return out


def read_cmdline(pid: int) -> list[str]:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return [a.decode(errors="replace") for a in f.read().split(b"\0") if a]
    except OSError:
        return []


def thread_cpu(pid: int) -> dict[str, float]:
    """CPU seconds per thread name (threads of one name summed) of a live process."""
    return {k: v[0] for k, v in thread_sched(pid).items()}


MAIN_THREAD = "python"  # the name ``thread_sched`` gives a process's main thread


def thread_sched(pid: int) -> dict[str, tuple[float, float, int]]:
    """Per thread name (threads of one name summed): (CPU s, run-queue wait s, times scheduled
    in) of a live process; CPU from ``schedstat`` (exact), else from ``stat``. The main thread
    (tid = pid) is ``MAIN_THREAD`` whatever the interpreter is called (its comm is the
    executable's name: ``python``, ``python3``, ``python3.11`` as a console script's shebang has it)."""
    out: dict[str, tuple[float, float, int]] = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for t in tids:
        st = read_stat(pid, int(t))
        if st is None:
            continue
        ss = read_schedstat(pid, int(t))
        cpu = ss[0] if ss else st[2]  # schedstat's run time is exact (ns); stat's is in clock ticks
        ss = ss or (0.0, 0.0, 0)
        name = MAIN_THREAD if int(t) == pid else read_comm(pid, int(t))
        c, w, n = out.get(name, (0.0, 0.0, 0))
        out[name] = (c + cpu, w + ss[1], n + ss[2])
    return out


def all_cpu() -> dict[int, float]:
    """CPU seconds of every process on the machine now (pid -> seconds)."""
    out = {}
    for name in os.listdir("/proc"):
        if name.isdigit():
            st = read_stat(int(name))
            if st is not None:
                out[int(name)] = st[2]
    return out


def dev_shm_zenoh_mb() -> float:
    """MiB in zenoh's shared-memory segment files (``/dev/shm/*.zenoh``) right now."""
    total = 0
    try:
        with os.scandir("/dev/shm") as it:
            for e in it:
                if e.name.endswith(".zenoh"):
                    try:
                        total += e.stat().st_size
                    except OSError:
                        pass
    except OSError:
        return 0.0
    return round(total / 2**20, 1)


def machine_cpu() -> dict:
    """Cumulative machine counters: ``/proc/stat`` cpu line (USER_HZ ticks) and the CPU pressure
    total (``/proc/pressure/cpu`` 'some', microseconds), for ``machine_delta``."""
    out: dict = {}
    try:
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:]]
        names = ["user", "nice", "system", "idle", "iowait", "irq", "softirq", "steal"]
        out.update({k: v[i] for i, k in enumerate(names) if i < len(v)})
    except OSError:
        pass
    try:
        with open("/proc/pressure/cpu") as f:
            for line in f:
                if line.startswith("some"):
                    out["psi_some_us"] = int(line.split("total=")[1])
    except (OSError, IndexError, ValueError):
        pass
    out["mono"] = time.monotonic()
    return out


def machine_delta(a: dict, b: dict) -> dict:
    """Shares of the machine's CPU time between two ``machine_cpu`` readings, in % of all CPUs:
    ``busy`` (user+nice+system+irq+softirq), ``idle``, ``steal`` (taken by the hypervisor), and
    ``cpu_pressure`` (% of wall time some runnable task waited for a CPU). ``/proc/stat`` is
    tick-sampled: coarse for bursty loads (zenoh.md), but steal and idle are still telling."""
    keys = ["user", "nice", "system", "idle", "iowait", "irq", "softirq", "steal"]
    d = {k: b.get(k, 0) - a.get(k, 0) for k in keys}
    tot = sum(d.values()) or 1
    out = {"busy_pct": round(100.0 * (d["user"] + d["nice"] + d["system"] + d["irq"] + d["softirq"]) / tot, 1),
           "idle_pct": round(100.0 * (d["idle"] + d["iowait"]) / tot, 1),
           "steal_pct": round(100.0 * d["steal"] / tot, 1)}
    if "psi_some_us" in a and "psi_some_us" in b and b["mono"] > a["mono"]:
        out["cpu_pressure_pct"] = round((b["psi_some_us"] - a["psi_some_us"]) / 1e4 / (b["mono"] - a["mono"]), 1)
    return out


def classify(argv: list[str]) -> tuple[str, Optional[int]]:
    """``("router"|"simworld"|"robot"|"other", robot id or None)`` from a child's argv."""
    if "-m" in argv:
        mod = argv[argv.index("-m") + 1] if argv.index("-m") + 1 < len(argv) else ""
        if mod == "wire.router":
            return "router", None
        if mod == "simworld":
            return "simworld", None
        if mod == "agent" and "--robot" in argv:
            try:
                return "robot", int(argv[argv.index("--robot") + 1])
            except (IndexError, ValueError):
                pass
    return "other", None


def arg_of(argv: list[str], flag: str) -> Optional[str]:
    if flag in argv and argv.index(flag) + 1 < len(argv):
        return argv[argv.index(flag) + 1]
    return None


@dataclass
class Proc:
    pid: int
    role: str
    robot: Optional[int]
    argv: list[str]
    # (mono, cpu_s, progress, main thread's run-queue wait s, main thread's times scheduled in)
    samples: list[tuple[float, float, object, float, int]] = field(default_factory=list)
    hwm_kb: int = 0
    gone: bool = False
    gone_progress: object = None  # progress() when the process was first seen gone or a zombie
    gone_mono: Optional[float] = None
    pss_kb: int = 0  # max seen (smaps_rollup, sampled less often: it walks the page tables)
    anon_kb: int = 0
    shared_kb: int = 0


class ChildSampler:
    """Sample the children of this process that belong to ``run_dir`` (see module doc).

    The router is not started with ``--run-dir``; it is attributed to the run whose other
    children share its ``--listen`` endpoint (``--connect`` of the robots).
    """

    def __init__(self, run_dir, period_s: float = 0.5, progress: Optional[Callable[[], object]] = None):
        self.run_dir = str(run_dir)
        self.period_s = period_s
        self.progress = progress or (lambda: None)
        self.procs: dict[int, Proc] = {}
        self.endpoint: Optional[str] = None
        self.run_id: Optional[str] = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="proc-sampler", daemon=True)
        self._lock = threading.Lock()
        self.on_discover: list[Callable[["ChildSampler"], None]] = []
        self._notified = False

    def start(self) -> "ChildSampler":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)

    def _discover(self) -> None:
        me = os.getpid()
        routers = []
        for name in os.listdir("/proc"):
            if not name.isdigit() or int(name) in self.procs:
                continue
            pid = int(name)
            st = read_stat(pid)
            if st is None or st[0] != me:
                continue
            argv = read_cmdline(pid)
            role, rid = classify(argv)
            if role == "router":
                routers.append((pid, argv))
                continue
            # simworld names the run directory; robots (which read no file) name the run id
            mine = arg_of(argv, "--run-dir") == self.run_dir or (
                self.run_id is not None and role == "robot" and arg_of(argv, "--run-id") == self.run_id)
            if not mine:
                continue
            with self._lock:
                self.procs[pid] = Proc(pid, role, rid, argv)
            if self.endpoint is None:
                self.endpoint = arg_of(argv, "--connect")
                self.run_id = arg_of(argv, "--run-id")
        for pid, argv in routers:
            if self.endpoint is not None and arg_of(argv, "--listen") == self.endpoint:
                with self._lock:
                    self.procs[pid] = Proc(pid, "router", None, argv)

    def sample_once(self, smaps: bool = False) -> None:
        now = time.monotonic()
        prog = self.progress()
        with self._lock:
            procs = [p for p in self.procs.values() if not p.gone]
        for p in procs:
            st = read_stat(p.pid)
            if st is None or st[1] == "Z":  # a zombie's counters are final, but stop sampling it
                p.gone, p.gone_progress, p.gone_mono = True, prog, now
                continue
            ss = read_schedstat(p.pid) or (0.0, 0.0, 0)
            p.samples.append((now, st[2], prog, ss[1], ss[2]))
            hwm = read_hwm_kb(p.pid)
            if hwm:
                p.hwm_kb = max(p.hwm_kb, hwm)
            if smaps:
                sm = read_smaps_rollup_kb(p.pid)
                p.pss_kb = max(p.pss_kb, sm.get("Pss", 0))
                p.anon_kb = max(p.anon_kb, sm.get("Anonymous", 0))
                p.shared_kb = max(p.shared_kb, sm.get("Shared_Clean", 0) + sm.get("Shared_Dirty", 0))

    def _loop(self) -> None:
        last_discover = last_smaps = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now - last_discover > 0.2:  # a short run's children live about a second
                last_discover = now
                try:
                    self._discover()
                except OSError:
                    pass
                if not self._notified and self.endpoint and self.run_id and any(
                        p.role == "router" for p in self.procs.values()):
                    self._notified = True
                    for fn in self.on_discover:
                        try:
                            fn(self)
                        except Exception:  # an observer must never break sampling
                            pass
            smaps = now - last_smaps > 2.0
            if smaps:
                last_smaps = now
            self.sample_once(smaps)
            self._stop.wait(self.period_s)

    def by_role(self, role: str) -> list[Proc]:
        with self._lock:
            return [p for p in self.procs.values() if p.role == role]


def window_cpu_pct(p: Proc, start: Callable[[object], bool], end: Callable[[object], bool]) -> Optional[float]:
    """CPU % of one core between the first sample whose progress satisfies ``start`` and the
    last sample whose progress does not yet satisfy ``end``; None without two such samples."""
    w = window_samples(p, start, end)
    return None if w is None else 100.0 * (w[1][1] - w[0][1]) / (w[1][0] - w[0][0])


def lifetime_cpu_pct(p: Proc) -> Optional[float]:
    """CPU % of one core between the process's first and last sample, whatever its progress
    (startup included): the fallback for a run too short to hold two samples in a window."""
    if len(p.samples) < 2 or p.samples[-1][0] <= p.samples[0][0]:
        return None
    return 100.0 * (p.samples[-1][1] - p.samples[0][1]) / (p.samples[-1][0] - p.samples[0][0])


def window_samples(p: Proc, start, end) -> Optional[tuple[tuple, tuple]]:
    """(first, last) sample inside the window (see ``window_cpu_pct``), None without two."""
    inside = [s for s in p.samples if s[2] is not None and start(s[2]) and not end(s[2])]
    if len(inside) < 2 or inside[-1][0] <= inside[0][0]:
        return None
    return inside[0], inside[-1]


def window_bounds(p: Proc, start, end) -> Optional[tuple[float, float]]:
    w = window_samples(p, start, end)
    return None if w is None else (w[0][0], w[1][0])

"""Where a robot tick's CPU goes, per N: ``shoal bench scale``'s breakdown table.

Two kinds of evidence over the steady window, neither of which loads the run:

- every thread of every robot, the router and simworld, read from ``/proc`` when the window
  starts and again every ``SNAPSHOT_S`` x N / 200 until the run ends (``ThreadSnapshots``): CPU, run-queue
  wait and times scheduled in, by thread kind: the robot's main thread (``python``), zenoh's
  runtime (``rx-*``, ``tx-*``, ``net-*``, ``app-*``, ``acc-*``) and other Python threads (the
  liveliness callback thread, the parent watch);
- the robots' own counters (``agent.process``: ``time.thread_time`` of the main thread around
  each phase of a tick, in every report): ``sense`` (taking the Sense, control and liveliness),
  ``begin`` (the beacon: ``agent.beacon``, gossip out, encoding, subscription moves, publishing),
  ``intake`` (validating and keeping the neighbours' beacons), ``decide`` (gossip in, the brain),
  ``publish`` (the command out); the main thread's rest (``main_other``) is waking, waiting and
  the GIL.

All in ms of CPU per robot tick; router and simworld are divided by N (their cost per robot).
"""

from __future__ import annotations

import threading
import time
from typing import Callable, Optional

from coordinator.bench.harness import Column, format_table
from coordinator.bench.scale import proc_stats
from coordinator.bench.scale.observer import PHASES

SNAPSHOT_S = 2.0  # between snapshots at N = 200 (proportionally less for fewer processes)
ZENOH_THREADS = ("rx-", "tx-", "net-", "app-", "acc-")


def thread_kind(name: str) -> str:
    if name == proc_stats.MAIN_THREAD:
        return "main"
    return "zenoh" if name.startswith(ZENOH_THREADS) else "py_threads"


class ThreadSnapshots:
    """Per-thread counters of a run's processes at the steady window's start and at its latest
    point (module doc). ``start(sampler, tick, warm_tick)`` runs a thread until ``stop``."""

    def __init__(self) -> None:
        self.first: Optional[dict] = None
        self.last: Optional[dict] = None
        self._stop = threading.Event()

    def start(self, sampler: proc_stats.ChildSampler, tick: Callable[[], Optional[int]], warm_tick: int) -> None:
        threading.Thread(target=self._loop, args=(sampler, tick, warm_tick), daemon=True).start()

    def stop(self) -> None:
        self._stop.set()

    def _loop(self, sampler, tick, warm_tick) -> None:
        while not self._stop.wait(0.1):
            t = tick()
            if t is None or t < warm_tick:
                continue
            snap = _snapshot(sampler, t)
            if self.first is None:
                self.first = snap
            elif len(snap["procs"]) >= 0.9 * len(self.first["procs"]):  # not while the run ends
                self.last = snap
            # often enough for a short run (a few at N = 8 even when 40 ticks take half a second),
            # rarely enough to cost little at N = 200
            if self._stop.wait(max(SNAPSHOT_S * len(snap["procs"]) / 200, 0.1)):
                return


def _snapshot(sampler: proc_stats.ChildSampler, tick: int) -> dict:
    return snapshot({p.pid: role for role in ("robot", "router", "simworld") for p in sampler.by_role(role)
                     if not p.gone}, tick)


def snapshot(roles: dict[int, str], tick: int) -> dict:
    """Every thread of the live processes of ``roles`` (pid -> "robot", "router" or "simworld")
    at ``tick``: {"tick", "mono", "procs": {pid: (role, ``proc_stats.thread_sched``)}}, what
    ``ThreadSnapshots`` holds and ``breakdown_fields`` reads."""
    procs = {}
    for pid, role in roles.items():
        th = proc_stats.thread_sched(pid)
        if th:
            procs[pid] = (role, th)
    return {"tick": tick, "mono": time.monotonic(), "procs": procs}


def breakdown_fields(snaps: ThreadSnapshots, steady: Optional[dict], n: int) -> dict:
    """``breakdown`` of a row: {"ticks", "robots", "ms": {part: ms per robot tick}, "main_wakeups",
    "main_runq_ms", ...}; {} without two snapshots."""
    a, b = snaps.first, snaps.last
    if a is None or b is None or b["tick"] <= a["tick"]:
        return {}
    ticks = b["tick"] - a["tick"]
    sums: dict[str, float] = {}
    robots = 0
    for pid, (role, after) in b["procs"].items():
        if pid not in a["procs"]:
            continue
        before = a["procs"][pid][1]
        robots += role == "robot"
        for name, (c1, w1, n1) in after.items():
            c0, w0, n0 = before.get(name, (0.0, 0.0, 0))
            part = thread_kind(name) if role == "robot" else role
            for k, v in ((part, c1 - c0), (f"{part}|wait", w1 - w0), (f"{part}|switches", n1 - n0)):
                sums[k] = sums.get(k, 0.0) + v
            if role == "robot":  # by thread name too (rx-0, tx-0, ...): which of zenoh's threads
                for k, v in ((f"thread:{name}", c1 - c0), (f"thread:{name}|switches", n1 - n0)):
                    sums[k] = sums.get(k, 0.0) + v
    if robots == 0:
        return {}
    rt = robots * ticks  # robot ticks in the window

    def ms(k: str) -> float:
        return round(1e3 * sums.get(k, 0.0) / rt, 3)

    out = {"ticks": ticks, "robots": robots, "wall_s": round(b["mono"] - a["mono"], 2)}
    parts = {k: ms(k) for k in ("main", "zenoh", "py_threads", "router", "simworld")}
    if steady:
        phases = {p: round(steady.get(f"cpu_ms_{p}", 0.0), 3) for p in PHASES}
        parts.update({f"main_{p}": v for p, v in phases.items()})
        parts["main_other"] = round(parts["main"] - sum(phases.values()), 3)
        out["driver_wakeups_per_tick"] = round(steady.get("driver_wakeups", 0.0), 2)
    parts["total"] = round(sum(parts[k] for k in ("main", "zenoh", "py_threads", "router", "simworld")), 3)
    out["ms"] = parts
    out["robot_threads"] = {k[len("thread:"):]: {"ms": ms(k), "switches": round(sums.get(k + "|switches", 0.0) / rt, 2)}
                            for k in sorted(sums) if k.startswith("thread:") and "|" not in k}
    out["main_switches_per_tick"] = round(sums.get("main|switches", 0.0) / rt, 2)
    out["robot_switches_per_tick"] = round(sum(sums.get(f"{k}|switches", 0.0) for k in
                                               ("main", "zenoh", "py_threads")) / rt, 2)
    out["main_runq_ms_per_tick"] = ms("main|wait")
    out["robot_runq_ms_per_tick"] = round(sum(ms(f"{k}|wait") for k in ("main", "zenoh", "py_threads")), 3)
    return out


_COLUMNS = [Column("label", "N", "<12"), Column("total", "total", ">6.2f"), Column("main", "main", ">5.2f"),
            *(Column(f"main_{p}", p[:6], ">6.2f") for p in PHASES),
            Column("main_other", "m.rest", ">6.2f"), Column("zenoh", "zenoh", ">5.2f"),
            Column("py_threads", "pyth", ">5.2f"), Column("router", "router", ">6.2f"),
            Column("simworld", "simw", ">5.2f"), Column("wk", "wk/t", ">5.1f"), Column("sw", "sw/t", ">5.1f"),
            Column("rq", "rq ms", ">6.2f")]

LEGEND = """ms of CPU per robot tick over the steady window: total = robot process (main thread + zenoh's threads +
other Python threads) + router/N + simworld/N; main split by the robot's own phase timers (sense, begin = my
beacon out, intake = neighbours' beacons in, decide = gossip + brain, publish = command out; m.rest = waking,
waiting, the GIL); wk/t = driver wake-ups per tick; sw/t = main-thread times scheduled in per tick;
rq ms = main-thread run-queue wait per tick (runnable, no CPU free)."""


def format_breakdown(rows: list[dict]) -> str:
    """The breakdown table of ``rows`` (one line per row that has a breakdown)."""
    lines = []
    for r in rows:
        b = r.get("breakdown") or {}
        if not b.get("ms"):
            continue
        label = f"{r['robots']}" + "".join(f" {r[k]}" for k in ("delivery", "security") if r.get(k) not in
                                            (None, "cells", "usrpwd"))
        lines.append({"label": label, **{k: b["ms"].get(k, float("nan")) for k in
                                         ["total", "main", *(f"main_{p}" for p in PHASES), "main_other", "zenoh",
                                          "py_threads", "router", "simworld"]},
                      "wk": b.get("driver_wakeups_per_tick", float("nan")), "sw": b["main_switches_per_tick"],
                      "rq": b["main_runq_ms_per_tick"]})
    return format_table(_COLUMNS, lines) if lines else "(no breakdown: no run reached two snapshots)"


def format_robot_threads(row: dict) -> str:
    """One line: a robot's CPU per robot tick (ms) and times scheduled in per tick, by thread name
    (``python`` the main thread, ``rx-0`` ... zenoh's), largest first."""
    threads = (row.get("breakdown") or {}).get("robot_threads") or {}
    if not threads:
        return "  robot threads: -"
    parts = [f"{name} {v['ms']:.3f} ms / {v['switches']:.1f} sw"
             for name, v in sorted(threads.items(), key=lambda kv: -kv[1]["ms"])]
    return "  robot threads (per robot tick): " + ", ".join(parts)

"""``shoal bench scale --hosts K``: the scale bench's world with its robots spread over K hosts.

The hosts are network namespaces on one bridge (``coordinator.runtime.hostlab``; root). For each
N: ``scale.scenario.scale_scenario(N)`` is run on host 0 by ``shoal run FILE --listen
tcp/<host 0>:7447 --remote-robots ...`` (its router, simworld, the coordinator and the first
block of robots) and the other K-1 blocks of ids join from hosts 1..K-1 with ``shoal agents
--join`` (a router each, meshed to host 0's). Ids are split in K contiguous blocks; the robots are
placed at random, so a block is spread over the whole world and most neighbours of a robot are on
another host: the mesh carries nearly every beacon (the worst case, not a spatial partition).

Measured every 0.5 s from the side: each router's CPU (utime + stime from ``/proc``, % of one
core) and the byte counters of each host's link in the switch namespace. Only the routers use the
links (robots talk to their own host's router on loopback), so a link's bytes are the bytes
between that host's router and the others. The steady window is the last 70 % of the run from
its first tick; ``ticks_per_s`` and ``late_tick_fraction`` come from the tick log's wall stamps
over the ticks of that window. Writes ``hosts.json`` (``hosts, clock, seconds, rows``) and prints
the table. Numbers from a shared machine are noisy: every host here shares its 2 cores.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Optional

from coordinator.bench.harness import BenchOutput, Column, format_table, progress
from coordinator.bench.scale.proc_stats import read_stat
from coordinator.bench.scale.scenario import scale_scenario
from coordinator.runtime.hostlab import HostLab
from coordinator.runtime.join import format_robot_ids
from wire.ticklog import load_run

PORT = 7447
PERIOD_S = 0.5
STEADY_FROM = 0.3  # the steady window starts this far into the run (after its first tick)


def robot_blocks(n: int, hosts: int) -> list[list[int]]:
    """Robot ids 0..n-1 in ``hosts`` contiguous blocks of sizes differing by at most one."""
    return [list(range(k * n // hosts, (k + 1) * n // hosts)) for k in range(hosts)]


class _Sampler(threading.Thread):
    """Every ``PERIOD_S``: (monotonic s, {host: router CPU s}, {host: (bytes from, bytes to)})."""

    def __init__(self, lab: HostLab, run_dir: Path, agents: dict[int, subprocess.Popen]):
        super().__init__(daemon=True)
        self.lab, self.run_dir, self.agents = lab, run_dir, agents
        self.routers: dict[int, int] = {}
        self.samples: list[tuple[float, dict, dict]] = []
        self.first_tick_s: Optional[float] = None
        self._header_size: Optional[int] = None
        self.stop = threading.Event()

    def _find_routers(self) -> None:
        if 0 not in self.routers:
            try:
                self.routers[0] = json.loads((self.run_dir / "logs" / "pids.json").read_text())["router"]
            except (OSError, ValueError, KeyError):
                pass
        for k, agent in self.agents.items():
            if k not in self.routers:
                pid = _child_router(agent.pid)
                if pid is not None:
                    self.routers[k] = pid

    def _links(self) -> dict[int, tuple[int, int]]:
        out = subprocess.run(["ip", "-n", self.lab.switch, "-s", "-j", "link", "show"], capture_output=True,
                             text=True, timeout=10).stdout
        links = {}
        for link in json.loads(out or "[]"):
            name = link.get("ifname", "")
            prefix = f"shv-{self.lab.tag}-"
            if name.startswith(prefix):
                st = link.get("stats64", {})  # in the switch: rx = what the host sent, tx = what it got
                links[int(name[len(prefix):])] = (st.get("rx", {}).get("bytes", 0), st.get("tx", {}).get("bytes", 0))
        return links

    def run(self) -> None:
        while not self.stop.wait(PERIOD_S):
            self._find_routers()
            if self.first_tick_s is None:  # the log holds its header from simworld's start: wait for more
                size = (self.run_dir / "ticks.log").stat().st_size if (self.run_dir / "ticks.log").exists() else 0
                if self._header_size is None and size:
                    self._header_size = size
                elif self._header_size is not None and size > self._header_size:
                    self.first_tick_s = time.monotonic()
            cpu = {k: st[2] for k, pid in self.routers.items() if (st := read_stat(pid)) is not None}
            self.samples.append((time.monotonic(), cpu, self._links()))


def _child_router(parent: int) -> Optional[int]:
    """The ``wire.router`` process started by ``parent`` (``ip netns exec`` execs: same pid)."""
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        st = read_stat(int(entry))
        if st is None or st[0] != parent:
            continue
        try:
            cmdline = Path(f"/proc/{entry}/cmdline").read_bytes()
        except OSError:
            continue
        if b"wire.router" in cmdline:
            return int(entry)
    return None


def _rates(samples: list, start_s: float) -> dict:
    """Router CPU % and link bytes/s per host over the samples from ``start_s`` to the last one in
    which every router still ran."""
    window = [s for s in samples if s[0] >= start_s]
    hosts = set(window[0][1]) if window else set()
    window = [s for s in window if set(s[1]) >= hosts]
    if len(window) < 2:
        return {}
    (t0, cpu0, link0), (t1, cpu1, link1) = window[0], window[-1]
    dt = t1 - t0
    out = {"window_s": round(dt, 1)}
    for k in sorted(hosts):
        out[f"router{k}_cpu_pct"] = round(100 * (cpu1[k] - cpu0[k]) / dt, 1)
    for k in sorted(set(link0) & set(link1)):
        out[f"host{k}_out_kB_s"] = round((link1[k][0] - link0[k][0]) / dt / 1e3, 1)
        out[f"host{k}_in_kB_s"] = round((link1[k][1] - link0[k][1]) / dt / 1e3, 1)
    return out


def _pace(run_dir: Path, from_s: float) -> dict:
    """ticks/s and late fraction over the ticks whose wall stamp is past ``from_s`` of the run."""
    _h, ticks, end = load_run(run_dir)
    stamped = [r for r in ticks if r.get("wall_s") is not None]
    if len(stamped) < 2:
        return {"ticks": len(ticks), "end_reason": (end or {}).get("reason")}
    w0, w1 = stamped[0]["wall_s"], stamped[-1]["wall_s"]
    steady = [r for r in stamped if r["wall_s"] >= w0 + from_s * (w1 - w0)]
    span = steady[-1]["wall_s"] - steady[0]["wall_s"] if len(steady) > 1 else 0.0
    return {"ticks": len(ticks), "end_reason": (end or {}).get("reason"),
            "ticks_per_s": round((len(steady) - 1) / span, 1) if span > 0 else None,
            "late_tick_fraction": round(sum(1 for r in steady if r.get("late")) / len(steady), 3)}


def run_one_on_hosts(lab: HostLab, n: int, out_dir: Path, clock: str, seconds: float) -> dict:
    """One size over the lab's hosts: the row (module doc)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    scenario_file = out_dir / f"scale-{n}.toml"
    scenario_file.write_text(scale_scenario(n, seconds).to_toml())
    blocks = robot_blocks(n, lab.hosts)
    remote = [r for block in blocks[1:] for r in block]
    run_dir = out_dir / "run"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(Path(__file__).resolve().parents[2]),
                                                                      os.environ.get("PYTHONPATH")])))
    cmd = [sys.executable, "-m", "coordinator"]
    a = subprocess.Popen([*lab.exec_prefix(0), *cmd, "run", str(scenario_file), "--out", str(run_dir), "--quiet",
                          "--clock", clock, "--listen", f"tcp/{lab.address(0)}:{PORT}", "--remote-robots",
                          format_robot_ids(remote), "--allow-large"],
                         env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    agents: dict[int, subprocess.Popen] = {}
    row: dict = {"robots": n, "hosts": lab.hosts, "robots_per_host": [len(b) for b in blocks], "error": None}
    sampler = _Sampler(lab, run_dir, agents)
    try:
        deadline = time.monotonic() + 120
        while not (run_dir / "join.json5").exists():
            if a.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"host 0 did not start: {a.communicate()[0][-500:]}")
            time.sleep(0.1)
        time.sleep(0.2)
        for k, block in enumerate(blocks[1:], start=1):
            agents[k] = subprocess.Popen([*lab.exec_prefix(k), *cmd, "agents", "--join", str(run_dir / "join.json5"),
                                          "--robots", format_robot_ids(block), "--logs", str(out_dir / f"host{k}")],
                                         env=env, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
        sampler.start()
        output = a.communicate(timeout=seconds * 20 + 300)[0]
        if a.returncode != 0:
            row["error"] = f"host 0 exited {a.returncode}: {output.strip()[-300:]}"
        for p in agents.values():
            p.wait(timeout=60)
    except (RuntimeError, subprocess.TimeoutExpired) as exc:
        row["error"] = str(exc)
    finally:
        sampler.stop.set()
        for p in (a, *agents.values()):
            if p.poll() is None:
                p.kill()
                p.wait()
    first = sampler.first_tick_s
    alive = [t for t, cpu, _links in sampler.samples if 0 in cpu]  # the run's router: until the run ends
    last = alive[-1] if alive else None
    if first is not None and last is not None:
        row.update(_rates(sampler.samples, first + STEADY_FROM * (last - first)))
    if (run_dir / "ticks.log").exists():
        row.update(_pace(run_dir, STEADY_FROM))
    return row


def _columns(hosts: int) -> list[Column]:
    cols = [Column("robots", "robots", ">6d"), Column("ticks_per_s", "ticks/s", ">7.1f"),
            Column("late_tick_fraction", "late", ">5.3f")]
    cols += [Column(f"router{k}_cpu_pct", f"router {k} CPU %", ">14.1f") for k in range(hosts)]
    cols += [Column(f"host{k}_{d}_kB_s", f"host {k} {d} kB/s", ">15.1f") for k in range(hosts) for d in ("out", "in")]
    return cols


def run_scale_hosts(out_dir: Path, robots_list: list[int], hosts: int, clock: str = "lockstep",
                    seconds: float = 10.0) -> dict:
    """Every size over ``hosts`` namespace hosts; prints and writes the results (module doc)."""
    import shutil

    if not hasattr(os, "geteuid") or os.geteuid() != 0 or shutil.which("ip") is None:
        raise ValueError("bench scale --hosts needs root and ip: its hosts are network namespaces")
    out = BenchOutput(out_dir)
    rows = []
    progress(f"bench scale --hosts {hosts}: clock {clock}, {seconds:g} s simulated per size, sizes {robots_list}")
    with HostLab.create(hosts) as lab:
        for n in robots_list:
            row = run_one_on_hosts(lab, n, out.path(f"n{n}"), clock, seconds)
            rows.append(row)
            progress(f"  N={n}: {row.get('ticks')} ticks, {row.get('ticks_per_s')} ticks/s, end "
                     f"{row.get('end_reason')}" + (f", ERROR {row['error']}" if row["error"] else ""))
    table = format_table(_columns(hosts), rows)
    print(table)
    result = {"hosts": hosts, "clock": clock, "seconds": seconds, "rows": rows, "table": table}
    out.write_json("hosts.json", result)
    return result

"""Network faults on the robot processes' links: iptables for loss and cuts, tbf for bandwidth,
the delay relay for delay; and the record of what each one did (``RUN_DIR/network.json``).

``NetworkLayer`` is the processes runtime's network for a run whose plan holds a network fault:
it builds the ``NetLab`` (``coordinator.runtime.netns``), starts the relay
(``coordinator.runtime.delay_relay``) that every robot dials, and carries out ``impair`` /
``restore`` for ``SignalActuator`` (``coordinator.runtime.processes``). Per fault kind, on each
robot k of ``fault.robots``:

- ``loss`` (P): a ``statistic --mode random --probability P`` DROP rule on the *receiving* side of
  each direction: INPUT of k's namespace (router -> k) and the run's root chain for k's source
  address (k -> router). Dropping where a packet arrives, not where it leaves, keeps both
  senders' TCP unaware (a local OUTPUT drop would be reported to the sender's stack). A
  counting rule before each DROP counts the packets that reached it.
- ``cut``: the same rules without ``statistic``: every packet is dropped, nothing answers (no
  RST, no FIN reaches anyone), so zenoh's leases expire on both sides; when the rules go, the
  robot's zenoh reconnects by itself (its SYNs were dropped too: TCP's SYN back-off decides how
  soon after the cut it is back).
- ``bandwidth`` (R): a ``tbf`` qdisc of rate R on both ends of k's veth (egress of ``eth0`` in
  k's namespace: k -> router; egress of the host end: router -> k), burst ``max(3028 B, R/50)``
  (20 ms at R), queue limit ``max(2 burst, R * 0.2 s)``; a later bandwidth fault on k replaces
  the qdisc, either's end removes it.
- ``delay`` (mean, jitter): the relay delays k's chunks both ways (its docstring).

Measurements, taken when a fault ends (at its duration, or when the run ends while it is still
active: ``ended_by`` "run_end"), are written to ``RUN_DIR/network.json`` (``faults``: one record
per fault in start order with ``spec``, ``kind``, ``robots``, ``ended_by``, ``window_s`` and
``measured``). ``finish_run`` copies each record's ``measured`` into the matching row of
``metrics.json`` ``faults`` as ``network`` (``attach_measurements``). This file, not the tick
log's ``fault_end`` note, carries them because a fault active until the end of a run is measured
after simworld has closed the log. ``measured`` per kind:

- loss, cut: ``packets_seen`` / ``packets_dropped`` / ``bytes_dropped`` and ``drop_fraction``,
  in total, ``to_robot``, ``from_robot`` and ``per_robot``;
- bandwidth: ``rate_bit_s``, per direction ``bytes``, ``packets``, ``drops``, ``overlimits`` (times
  tbf held a packet back) and ``throughput_bit_s`` (bytes over the window, summed over robots),
  and ``max_robot_throughput_bit_s``;
- delay: the relay's ``stats`` (chunks, bytes delayed, drawn and realised delays).

The file also holds the lab's names and addresses (``lab``), the relay's address, its byte and
connection counts per robot (``relay_totals``) and its CPU seconds over its life (``relay_cpu``).

Every command runs as root (``netns.preflight`` has checked). A failing command is recorded in
the fault's ``errors`` and printed; the run goes on.
"""

from __future__ import annotations

import json
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from coordinator.runtime.delay_relay import RelayClient
from coordinator.runtime.faults import Fault
from coordinator.runtime.netns import FIRST_HOST, NetLab, run_parallel

NETWORK_FILE = "network.json"
_SAVE_LINE = re.compile(r'^\[(\d+):(\d+)\] -A (\S+) .*--comment "?([^" ]+)"?')


@dataclass
class _Active:
    fid: str
    fault: Fault
    started: float
    rules: dict = field(default_factory=dict)  # "root" / robot -> the -A lines added
    errors: list = field(default_factory=list)


class NetworkLayer:
    """The network of one run (module doc). ``close`` ends every fault and removes everything."""

    def __init__(self, run_dir: Path, robot_ids, seed: int):
        self.run_dir = Path(run_dir)
        self.lab = NetLab.create(robot_ids)
        self.seed = seed
        self.relay: Optional[RelayClient] = None
        self.active: dict[int, _Active] = {}  # id(fault) -> its state
        self.records: list[dict] = []
        self._serial = 0
        self.closed = False

    # -- set-up --------------------------------------------------------------------------------
    def start_relay(self, upstream: str, log_path: Path) -> str:
        """Start the relay (robots dial it) in front of ``upstream`` (IP:PORT); returns IP:PORT."""
        prefix = self.lab.bridge_ip.rsplit(".", 1)[0] + "."
        self.relay = RelayClient(self.lab.bridge_ip, upstream, prefix, FIRST_HOST, self.seed, log_path)
        self._started = time.monotonic()
        self._write()
        return self.relay.address

    def exec_prefix(self, rid: int) -> list[str]:
        return self.lab.exec_prefix(rid)

    # -- faults --------------------------------------------------------------------------------
    def impair(self, fault: Fault) -> None:
        self._serial += 1
        st = _Active(f"{self.lab.tag}-f{self._serial}", fault, time.monotonic())
        self.active[id(fault)] = st
        robots = list(fault.robots)
        if not robots:
            return
        if fault.kind in ("loss", "cut"):
            prob = fault.loss_fraction if fault.kind == "loss" else 1.0
            jobs = []
            root_lines = []
            for rid in robots:
                lines = self._drop_rules("INPUT", "-i eth0", st.fid, prob)
                st.rules[rid] = lines
                jobs.append((self.lab.ns_exec(rid, ["iptables-restore", "-w", "--noflush"]), _restore(lines)))
                root_lines += self._drop_rules(self.lab.chain, f"-s {self.lab.robot_ip(rid)}", st.fid, prob)
            st.rules["root"] = root_lines
            jobs.append((["iptables-restore", "-w", "--noflush"], _restore(root_lines)))
            self._jobs(st, jobs)
        elif fault.kind == "bandwidth":
            rate = fault.rate_bit_s
            burst = max(3028, rate // 8 // 50)
            limit = max(2 * burst, rate // 8 // 5)
            args = f"root tbf rate {rate}bit burst {burst} limit {limit}"
            jobs = [(["tc", "-n", self.lab.namespace(rid), "qdisc", "replace", "dev", "eth0", *args.split()], None)
                    for rid in robots]
            jobs.append((["tc", "-batch", "-"], "".join(f"qdisc replace dev {self.lab.host_veth(rid)} {args}\n"
                                                          for rid in robots)))
            self._jobs(st, jobs)
        elif fault.kind == "delay":
            mean, jitter = fault.delay_ms
            reply = self.relay.request({"op": "delay", "id": st.fid, "robots": robots, "mean_ms": mean,
                                        "jitter_ms": jitter}) if self.relay else {"ok": False, "error": "no relay"}
            if not reply.get("ok"):
                self._error(st, f"relay: {reply.get('error')}")

    def restore(self, fault: Fault, ended_by: str = "duration") -> None:
        st = self.active.pop(id(fault), None)
        if st is None:
            return
        window = time.monotonic() - st.started
        measured: dict = {}
        robots = list(fault.robots)
        if robots and fault.kind in ("loss", "cut"):
            measured = self._drop_counters(st, robots)
            jobs = [(self.lab.ns_exec(rid, ["iptables-restore", "-w", "--noflush"]),
                     _restore([ln.replace("-A ", "-D ", 1) for ln in st.rules.get(rid, [])])) for rid in robots]
            jobs.append((["iptables-restore", "-w", "--noflush"],
                         _restore([ln.replace("-A ", "-D ", 1) for ln in st.rules.get("root", [])])))
            self._jobs(st, jobs)
        elif robots and fault.kind == "bandwidth":
            measured = self._tbf_counters(st, robots, window, fault.rate_bit_s)
            jobs = [(["tc", "-n", self.lab.namespace(rid), "qdisc", "del", "dev", "eth0", "root"], None)
                    for rid in robots]
            jobs.append((["tc", "-force", "-batch", "-"], "".join(f"qdisc del dev {self.lab.host_veth(rid)} root\n"
                                                                  for rid in robots)))
            self._jobs(st, jobs, check=False)
        elif robots and fault.kind == "delay":
            reply = self.relay.request({"op": "clear", "id": st.fid}) if self.relay else {}
            if reply.get("ok"):
                measured = reply.get("stats", {})
            else:
                self._error(st, f"relay: {reply.get('error')}")
        self.records.append({"spec": fault.spec, "kind": fault.kind, "robots": robots, "fault_id": st.fid,
                             "ended_by": ended_by, "window_s": round(window, 3), "measured": measured,
                             **({"errors": st.errors} if st.errors else {})})
        self._write()

    def end_all(self) -> None:
        """End every fault still active (``ended_by`` "run_end") and write the record."""
        for st in list(self.active.values()):
            self.restore(st.fault, ended_by="run_end")
        self._write()

    def finish(self) -> None:
        """End the faults and record the relay's totals (while the relay still runs)."""
        if self.closed:
            return
        self.end_all()
        if self.relay is not None and self.relay.proc.poll() is None:
            reply = self.relay.request({"op": "stats"}, timeout_s=2.0)
            if reply.get("ok"):
                self._relay_totals = reply.get("totals")
            from coordinator.bench.scale.proc_stats import read_stat

            st = read_stat(self.relay.proc.pid)
            if st is not None:  # what the relay cost: CPU seconds over its life
                self._relay_cpu = {"cpu_s": round(st[2], 2), "wall_s": round(time.monotonic() - self._started, 2)}
            self._write()

    def close(self) -> None:
        """``finish``, stop the relay, remove the lab (idempotent, never raises; call it after
        the processes in the namespaces are reaped)."""
        if self.closed:
            return
        try:
            self.finish()
        except Exception as exc:  # the lab must go whatever happened
            print(f"network layer: {exc}", file=sys.stderr, flush=True)
        finally:
            self.closed = True
            if self.relay is not None:
                self.relay.stop()
            self.lab.close()

    # -- internals -----------------------------------------------------------------------------
    @staticmethod
    def _drop_rules(chain: str, match: str, fid: str, prob: float) -> list[str]:
        lines = [f"-A {chain} {match} -m comment --comment {fid}:seen"]
        if prob > 0:
            stat = f"-m statistic --mode random --probability {prob:.6f} " if prob < 1 else ""
            lines.append(f"-A {chain} {match} {stat}-m comment --comment {fid} -j DROP")
        return lines

    def _jobs(self, st: _Active, jobs, check: bool = True) -> list[str]:
        try:
            return run_parallel(jobs, check=check)
        except (RuntimeError, OSError) as exc:
            self._error(st, str(exc))
            return []

    def _error(self, st: _Active, msg: str) -> None:
        st.errors.append(msg)
        print(f"network fault {st.fault.spec}: {msg}", file=sys.stderr, flush=True)

    def _drop_counters(self, st: _Active, robots: list[int]) -> dict:
        outs = self._jobs(st, [(self.lab.ns_exec(rid, ["iptables-save", "-c", "-t", "filter"]), None)
                               for rid in robots] + [(["iptables-save", "-c", "-t", "filter"], None)])
        if len(outs) != len(robots) + 1:
            return {}
        root = _counters(outs[-1], st.fid, self.lab.chain, by_source=True)
        per_robot = {}
        tot = {"to_robot": [0, 0, 0], "from_robot": [0, 0, 0]}  # seen, dropped, bytes dropped
        for rid, out in zip(robots, outs[:-1]):
            inbound = _counters(out, st.fid, "INPUT").get(None, [0, 0, 0])
            outbound = root.get(self.lab.robot_ip(rid), [0, 0, 0])
            per_robot[str(rid)] = {"to_robot": {"seen": inbound[0], "dropped": inbound[1]},
                                   "from_robot": {"seen": outbound[0], "dropped": outbound[1]}}
            for k, v in (("to_robot", inbound), ("from_robot", outbound)):
                for i in range(3):
                    tot[k][i] += v[i]
        seen = tot["to_robot"][0] + tot["from_robot"][0]
        dropped = tot["to_robot"][1] + tot["from_robot"][1]
        return {"probability": st.fault.loss_fraction if st.fault.kind == "loss" else 1.0,
                "packets_seen": seen, "packets_dropped": dropped,
                "bytes_dropped": tot["to_robot"][2] + tot["from_robot"][2],
                "drop_fraction": round(dropped / seen, 4) if seen else None,
                **{k: {"seen": v[0], "dropped": v[1], "bytes_dropped": v[2]} for k, v in tot.items()},
                "per_robot": per_robot}

    def _tbf_counters(self, st: _Active, robots: list[int], window_s: float, rate: int) -> dict:
        jobs = [(["tc", "-n", self.lab.namespace(rid), "-s", "-j", "qdisc", "show", "dev", "eth0"], None)
                for rid in robots]
        jobs += [(["tc", "-s", "-j", "qdisc", "show", "dev", self.lab.host_veth(rid)], None) for rid in robots]
        outs = self._jobs(st, jobs)
        if len(outs) != 2 * len(robots):
            return {}
        window_s = time.monotonic() - st.started  # up to the reading (the qdiscs ran meanwhile)
        out = {"rate_bit_s": rate, "window_s": round(window_s, 3)}
        best = 0.0
        for direction, chunk in (("from_robot", outs[:len(robots)]), ("to_robot", outs[len(robots):])):
            sums = {"bytes": 0, "packets": 0, "drops": 0, "overlimits": 0}
            for text in chunk:
                q = next((q for q in _json(text) if q.get("kind") == "tbf"), {})
                for k in sums:
                    sums[k] += int(q.get(k, 0))
                best = max(best, int(q.get("bytes", 0)) * 8 / max(window_s, 1e-6))
            sums["throughput_bit_s"] = round(sums["bytes"] * 8 / max(window_s, 1e-6), 1)
            out[direction] = sums
        out["max_robot_throughput_bit_s"] = round(best, 1)
        return out

    def _write(self) -> None:
        data = {"lab": self.lab.describe(), "relay": self.relay.address if self.relay else None,
                "faults": self.records}
        totals = getattr(self, "_relay_totals", None)
        if totals is not None:
            data["relay_totals"] = totals
        if getattr(self, "_relay_cpu", None) is not None:
            data["relay_cpu"] = self._relay_cpu
        (self.run_dir / NETWORK_FILE).write_text(json.dumps(data, indent=1) + "\n")


def _restore(lines: list[str]) -> str:
    return "*filter\n" + "".join(ln + "\n" for ln in lines) + "COMMIT\n"


def _json(text: str) -> list:
    try:
        v = json.loads(text or "[]")
    except ValueError:
        return []
    return v if isinstance(v, list) else []


def _counters(save: str, fid: str, chain: str, by_source: bool = False) -> dict:
    """From ``iptables-save -c``: {source IP (or None): [seen, dropped, bytes dropped]} of fault
    ``fid``'s rules in ``chain``."""
    out: dict = {}
    for line in save.splitlines():
        m = _SAVE_LINE.match(line)
        if not m or m.group(3) != chain or not m.group(4).startswith(fid):
            continue
        tag = m.group(4)
        if tag not in (fid, f"{fid}:seen"):
            continue
        src = None
        if by_source:
            s = re.search(r"-s (\d+\.\d+\.\d+\.\d+)", line)
            src = s.group(1) if s else None
        c = out.setdefault(src, [0, 0, 0])
        if tag.endswith(":seen"):
            c[0] += int(m.group(1))
        else:
            c[1] += int(m.group(1))
            c[2] += int(m.group(2))
    return out


def attach_measurements(run_dir: Path, fault_rows: list[dict]) -> None:
    """Copy ``RUN_DIR/network.json``'s measurements into ``metrics.json``-style fault rows (as
    ``network``, matched by spec in start order); no file, nothing to do."""
    path = Path(run_dir) / NETWORK_FILE
    if not path.exists():
        return
    try:
        records = json.loads(path.read_text()).get("faults", [])
    except (OSError, ValueError):
        return
    by_spec: dict[str, list[dict]] = {}
    for rec in records:
        by_spec.setdefault(rec["spec"], []).append(rec)
    for row in fault_rows:
        spec = row.get("spec")
        if spec is None:
            continue
        queue = by_spec.get(spec)
        if queue:
            rec = queue.pop(0)
            row["network"] = {"ended_by": rec.get("ended_by"), "window_s": rec.get("window_s"),
                              **rec.get("measured", {}), **({"errors": rec["errors"]} if rec.get("errors") else {})}

"""The network of a run with network faults: one Linux network namespace per robot process.

Only runs whose fault plan holds a network fault (``loss``, ``delay``, ``cut``, ``bandwidth``;
``coordinator.runtime.faults``) build this; every other run keeps the loopback path and needs no
privilege. Layout (``NetLab``), for a run tag ``T`` (5 hex digits) and a free subnet
``10.231.S.0/24``::

    root namespace                                      namespace shoal-T-r<k> (robot k)
    router   tcp/127.0.0.1:P  (simworld, coordinator)
    relay    tcp/10.231.S.1:Q  (coordinator.runtime.delay_relay) <- eth0 10.231.S.<10+k>
    bridge   shbT 10.231.S.1/24  --  veth shTh<k>  <=====>  (the robot process, ``ip netns exec``)
    iptables chain SHOAL-T, jumped to from INPUT for the subnet

Contract:

- ``preflight(robots)`` checks, creating nothing that outlives it, that this machine can build the
  lab (root, ``ip``/``iptables``/``tc`` present, a throw-away namespace with a ``statistic``
  rule and a ``tbf`` qdisc works); it raises ``FaultUnsupported`` with the reason otherwise. Call
  it before the run creates anything.
- ``NetLab.create`` builds the bridge, one namespace per robot with its veth (``eth0`` inside,
  ``lo`` up) and the empty root chain; on any failure it removes what it made and raises.
- ``NetLab.close`` (idempotent, never raises) deletes the namespaces (their veth pairs, the
  qdiscs on them and the namespaces' own iptables rules go with them), the bridge and the root
  chain. Call it after the processes in the namespaces are reaped.
- Every lab registers itself in ``/run/shoal-net/T.json`` (owner pid, names) while it exists;
  ``NetLab.create`` first removes the labs of owners that died without closing theirs (a
  SIGKILLed coordinator), so nothing of a crashed run lingers past the next network run.
- Names never collide with anything else on the host: interfaces ``shbT``/``shTh<k>``, namespaces
  ``shoal-T-r<k>``, chain ``SHOAL-T``, a /24 that no interface holds, picked under a lock.

Nothing in ``agent/``, ``simworld/`` or ``wire/`` knows about any of this: a robot is told only
the endpoint it dials (the relay on the bridge address).
"""

from __future__ import annotations

import fcntl
import json
import os
import secrets
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Optional

from coordinator.runtime.faults import FaultUnsupported
from wire.lifecycle import process_running

REGISTRY = Path("/run/shoal-net")
SUBNET_PREFIX = "10.231"
FIRST_HOST = 10  # robot k is 10.231.S.(10 + k)
MAX_ROBOTS = 254 - FIRST_HOST
TOOLS = ("ip", "iptables", "iptables-save", "iptables-restore", "tc")


def _run(argv: list[str], stdin: Optional[str] = None, check: bool = True, timeout: float = 20.0) -> str:
    r = subprocess.run(argv, input=stdin, capture_output=True, text=True, timeout=timeout)
    if check and r.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)}: exit {r.returncode}: {r.stderr.strip() or r.stdout.strip()}")
    return r.stdout


def run_parallel(jobs: list[tuple[list[str], Optional[str]]], check: bool = True, timeout: float = 20.0) -> list[str]:
    """Run ``(argv, stdin)`` jobs at once (one process each); their outputs in order. With
    ``check`` the first failure raises after every job has finished."""
    procs = []
    for argv, stdin in jobs:
        p = subprocess.Popen(argv, stdin=subprocess.PIPE if stdin is not None else subprocess.DEVNULL,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs.append((argv, stdin, p))
    outs, errors = [], []
    for argv, stdin, p in procs:
        try:
            out, err = p.communicate(stdin, timeout=timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            out, err = p.communicate()
            err = f"timed out after {timeout} s; {err}"
        outs.append(out)
        if p.returncode != 0:
            errors.append(f"{' '.join(argv)}: exit {p.returncode}: {err.strip()}")
    if check and errors:
        raise RuntimeError("; ".join(errors[:3]) + (f" (and {len(errors) - 3} more)" if len(errors) > 3 else ""))
    return outs


def preflight(robots: int) -> None:
    """Raise ``FaultUnsupported`` naming why network faults cannot run here (module doc)."""
    advice = "; drop the loss/delay/cut/bandwidth faults to run without them"
    if not hasattr(os, "geteuid") or os.geteuid() != 0:
        raise FaultUnsupported("network faults need root: they create network namespaces, veth pairs, "
                               "iptables rules and qdiscs" + advice)
    missing = [t for t in TOOLS if shutil.which(t) is None]
    if missing:
        raise FaultUnsupported(f"network faults need {', '.join(missing)} (Debian: apt-get install iproute2 "
                               f"iptables)" + advice)
    if robots > MAX_ROBOTS:
        raise FaultUnsupported(f"network faults support at most {MAX_ROBOTS} robots (one /24), not {robots}")
    probe = f"shoal-probe-{os.getpid()}-{secrets.token_hex(2)}"
    try:
        _run(["ip", "netns", "add", probe])
    except (RuntimeError, OSError, subprocess.TimeoutExpired) as exc:
        raise FaultUnsupported(f"network faults need network namespaces: {exc}" + advice) from None
    try:
        _run(["ip", "netns", "exec", probe, "iptables", "-w", "-A", "INPUT", "-m", "statistic", "--mode",
              "random", "--probability", "0.5", "-j", "DROP"])
        _run(["ip", "-n", probe, "link", "set", "lo", "up"])
        _run(["tc", "-n", probe, "qdisc", "add", "dev", "lo", "root", "tbf", "rate", "1mbit", "burst", "16kb",
              "latency", "50ms"])
    except (RuntimeError, OSError, subprocess.TimeoutExpired) as exc:
        raise FaultUnsupported(f"network faults need iptables' statistic match and the tbf qdisc: {exc}"
                               + advice) from None
    finally:
        _run(["ip", "netns", "del", probe], check=False)


@dataclass
class NetLab:
    """One run's bridge, robot namespaces and root chain (module doc)."""

    tag: str
    subnet_octet: int
    robot_ids: list[int]
    namespaces: dict[int, str] = field(default_factory=dict)
    closed: bool = False

    # -- names ---------------------------------------------------------------------------------
    @property
    def bridge(self) -> str:
        return f"shb{self.tag}"

    @property
    def chain(self) -> str:
        return f"SHOAL-{self.tag}"

    @property
    def subnet(self) -> str:
        return f"{SUBNET_PREFIX}.{self.subnet_octet}.0/24"

    @property
    def bridge_ip(self) -> str:
        return f"{SUBNET_PREFIX}.{self.subnet_octet}.1"

    def robot_ip(self, rid: int) -> str:
        return f"{SUBNET_PREFIX}.{self.subnet_octet}.{FIRST_HOST + rid}"

    def robot_of_ip(self, ip: str) -> Optional[int]:
        prefix = f"{SUBNET_PREFIX}.{self.subnet_octet}."
        if not ip.startswith(prefix):
            return None
        rid = int(ip[len(prefix):]) - FIRST_HOST
        return rid if rid in self.namespaces else None

    def namespace(self, rid: int) -> str:
        return f"shoal-{self.tag}-r{rid}"

    def host_veth(self, rid: int) -> str:
        return f"sh{self.tag}h{rid}"

    def exec_prefix(self, rid: int) -> list[str]:
        """argv prefix that runs a command inside robot ``rid``'s namespace (it execs: same pid)."""
        return ["ip", "netns", "exec", self.namespace(rid)]

    def ns_exec(self, rid: int, argv: list[str]) -> list[str]:
        return [*self.exec_prefix(rid), *argv]

    def describe(self) -> dict:
        return {"tag": self.tag, "subnet": self.subnet, "bridge": self.bridge, "bridge_ip": self.bridge_ip,
                "chain": self.chain, "robots": {str(r): {"namespace": self.namespace(r), "ip": self.robot_ip(r),
                                                         "host_veth": self.host_veth(r)} for r in self.robot_ids}}

    # -- lifecycle -----------------------------------------------------------------------------
    @classmethod
    def create(cls, robot_ids: Iterable[int]) -> "NetLab":
        REGISTRY.mkdir(mode=0o700, exist_ok=True)
        with open(REGISTRY / ".lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            sweep_stale()
            lab = cls(_free_tag(), _free_subnet(), sorted(robot_ids))
            lab._register()
        try:
            lab._build()
        except BaseException:
            lab.close()
            raise
        return lab

    def _register(self) -> None:
        path = REGISTRY / f"{self.tag}.json"
        path.write_text(json.dumps({"pid": os.getpid(), **self.describe()}) + "\n")

    def _build(self) -> None:
        batch = [f"link add {self.bridge} type bridge", f"addr add {self.bridge_ip}/24 dev {self.bridge}",
                 f"link set {self.bridge} up"]
        for rid in self.robot_ids:
            ns = self.namespace(rid)
            batch.append(f"netns add {ns}")
            self.namespaces[rid] = ns
        _run(["ip", "-batch", "-"], "\n".join(batch) + "\n")
        batch = []
        for rid in self.robot_ids:
            batch += [f"link add {self.host_veth(rid)} type veth peer name eth0 netns {self.namespace(rid)}",
                      f"link set {self.host_veth(rid)} master {self.bridge} up"]
        _run(["ip", "-batch", "-"], "\n".join(batch) + "\n")
        run_parallel([(["ip", "-n", self.namespace(rid), "-batch", "-"],
                       f"addr add {self.robot_ip(rid)}/24 dev eth0\nlink set eth0 up\nlink set lo up\n")
                      for rid in self.robot_ids])
        _run(["iptables", "-w", "-N", self.chain])
        _run(["iptables", "-w", "-I", "INPUT", "1", "-s", self.subnet, "-j", self.chain])

    def close(self) -> None:
        """Remove everything the lab made (module doc); idempotent, never raises."""
        if self.closed:
            return
        self.closed = True
        _teardown(self.tag, self.subnet, [self.namespace(r) for r in self.robot_ids],
                  [self.host_veth(r) for r in self.robot_ids])


def _teardown(tag: str, subnet: str, namespaces: list[str], veths: list[str]) -> None:
    chain = f"SHOAL-{tag}"
    try:
        # deleting a veth removes both ends at once; a namespace's deletion would take its end
        # with it too, but later, from a kernel work queue
        existing = set(os.listdir("/sys/class/net"))
        batch = [f"link del {v}" for v in veths if v in existing]
        batch += [f"netns del {ns}" for ns in namespaces if os.path.exists(f"/run/netns/{ns}")]
        if batch:
            _run(["ip", "-force", "-batch", "-"], "\n".join(batch) + "\n", check=False)
        _run(["ip", "link", "del", f"shb{tag}"], check=False)
        for _ in range(10):  # the jump, however often it was inserted
            if subprocess.run(["iptables", "-w", "-D", "INPUT", "-s", subnet, "-j", chain],
                              capture_output=True, timeout=10).returncode != 0:
                break
        _run(["iptables", "-w", "-F", chain], check=False)
        _run(["iptables", "-w", "-X", chain], check=False)
    except (OSError, subprocess.TimeoutExpired):
        pass
    try:
        (REGISTRY / f"{tag}.json").unlink()
    except OSError:
        pass


def sweep_stale() -> list[str]:
    """Remove the labs whose owner process is gone (module doc); returns their tags."""
    gone = []
    for path in REGISTRY.glob("*.json"):
        try:
            rec = json.loads(path.read_text())
            pid = int(rec["pid"])
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if pid == os.getpid() or process_running(pid):
            continue
        robots = rec.get("robots", {}).values()
        _teardown(rec["tag"], rec["subnet"], [r["namespace"] for r in robots], [r["host_veth"] for r in robots])
        gone.append(rec["tag"])
    return gone


def _free_tag() -> str:
    taken = {p.stem for p in REGISTRY.glob("*.json")}
    names = set(os.listdir("/sys/class/net"))
    for _ in range(100):
        tag = secrets.token_hex(3)[:5]
        if tag not in taken and f"shb{tag}" not in names:
            return tag
    raise RuntimeError("no free network tag")  # pragma: no cover


def _free_subnet() -> int:
    """A /24 of 10.231.0.0/16 that no interface and no registered lab holds."""
    used = set()
    out = _run(["ip", "-j", "-4", "addr", "show"], check=False)
    try:
        for link in json.loads(out or "[]"):
            for a in link.get("addr_info", []):
                parts = a.get("local", "").split(".")
                if ".".join(parts[:2]) == SUBNET_PREFIX:
                    used.add(int(parts[2]))
    except (ValueError, IndexError):
        pass
    for path in REGISTRY.glob("*.json"):
        try:
            used.add(int(json.loads(path.read_text())["subnet"].split(".")[2]))
        except (OSError, ValueError, KeyError, IndexError):
            continue
    order = list(range(256))
    start = secrets.randbelow(256)
    for k in order[start:] + order[:start]:
        if k not in used:
            return k
    raise RuntimeError(f"no free /24 in {SUBNET_PREFIX}.0.0/16")

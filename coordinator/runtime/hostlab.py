"""Several hosts on one machine: network namespaces on a bridge, for the tests and benches of
runs across hosts (``coordinator.runtime.join``). Needs root and ``ip``.

Layout for a lab tag ``T`` (4 hex digits) and K hosts::

    namespace shs-T (the switch)       bridge br0, veths shv-T-<k> (one per host, enslaved)
    namespace shh-T-<k> (host k)       eth0 10.233.S.(k+1)/24, lo up

The bridge lives in a namespace of its own, so nothing of the root namespace (its addresses,
iptables, a bridge netfilter) is touched or touches the lab; hosts reach one another only over
the bridge, as machines on one switch would. ``HostLab.create`` removes what it made if any step
fails; ``close`` (idempotent, never raises) deletes every namespace, which takes the veths and the
bridge with it. ``cut(k)`` / ``heal(k)`` drop (iptables DROP, both directions, nothing answers)
and restore everything host k sends or receives on its link: a host that falls off the network.
"""

from __future__ import annotations

import secrets
import subprocess
from dataclasses import dataclass, field
from typing import Optional

SUBNET_PREFIX = "10.233"


def _ip(*argv: str, stdin: Optional[str] = None, check: bool = True) -> str:
    r = subprocess.run(["ip", *argv], input=stdin, capture_output=True, text=True, timeout=20)
    if check and r.returncode != 0:
        raise RuntimeError(f"ip {' '.join(argv)}: exit {r.returncode}: {r.stderr.strip()}")
    return r.stdout


@dataclass
class HostLab:
    tag: str
    hosts: int
    subnet_octet: int
    made: list[str] = field(default_factory=list)  # namespaces created so far
    closed: bool = False

    @property
    def switch(self) -> str:
        return f"shs-{self.tag}"

    def namespace(self, k: int) -> str:
        return f"shh-{self.tag}-{k}"

    def address(self, k: int) -> str:
        return f"{SUBNET_PREFIX}.{self.subnet_octet}.{k + 1}"

    def exec_prefix(self, k: int) -> list[str]:
        """argv prefix running a command on host k (``ip netns exec``: a mount namespace of its
        own too, so a mount made there stays there)."""
        return ["ip", "netns", "exec", self.namespace(k)]

    @classmethod
    def create(cls, hosts: int) -> "HostLab":
        lab = cls(secrets.token_hex(2), hosts, 1 + secrets.randbelow(254))
        try:
            lab._build()
        except BaseException:
            lab.close()
            raise
        return lab

    def _build(self) -> None:
        for ns in [self.switch, *(self.namespace(k) for k in range(self.hosts))]:
            _ip("netns", "add", ns)
            self.made.append(ns)
        batch = ["link add br0 type bridge", "link set br0 up", "link set lo up"]
        _ip("-n", self.switch, "-batch", "-", stdin="\n".join(batch) + "\n")
        for k in range(self.hosts):
            veth = f"shv-{self.tag}-{k}"
            _ip("-n", self.switch, "link", "add", veth, "type", "veth", "peer", "name", "eth0",
                "netns", self.namespace(k))
            _ip("-n", self.switch, "link", "set", veth, "master", "br0", "up")
            _ip("-n", self.namespace(k), "-batch", "-",
                stdin=f"addr add {self.address(k)}/24 dev eth0\nlink set eth0 up\nlink set lo up\n")

    def _iptables(self, k: int, op: str) -> None:
        for chain, side in (("INPUT", "-i"), ("OUTPUT", "-o")):
            subprocess.run([*self.exec_prefix(k), "iptables", "-w", op, chain, side, "eth0", "-j", "DROP"],
                           capture_output=True, timeout=20, check=op == "-A")

    def cut(self, k: int) -> None:
        """Drop everything host k sends or receives on its link (no RST, no FIN: leases expire)."""
        self._iptables(k, "-A")

    def heal(self, k: int) -> None:
        self._iptables(k, "-D")

    def close(self) -> None:
        """Delete every namespace of the lab (with them its veths and bridge); never raises."""
        if self.closed:
            return
        self.closed = True
        for ns in reversed(self.made):
            try:
                _ip("netns", "del", ns, check=False)
            except (OSError, subprocess.TimeoutExpired):
                pass

    def __enter__(self) -> "HostLab":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

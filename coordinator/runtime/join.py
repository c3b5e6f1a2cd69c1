"""The join file: what another host needs to bring robots into a run, and nothing more.

``shoal run SCENARIO --listen tcp/ADDR:PORT --remote-robots 4-8`` writes ``RUN_DIR/join.json5``
(0600) once its router listens there; ``shoal agents --join FILE`` (``coordinator.runtime.agents``)
reads it on the other host. The file is JSON (a subset of JSON5; lines starting with ``//`` are
comments) with::

    shoal_join      1 (the format)
    run_id          the run's id (``wire.keys``)
    endpoint        where the joined routers dial the run's router: tcp/ADDR:PORT, or tls/ with TLS
    security        usrpwd | tls | insecure (``coordinator.runtime.trust``)
    router_zid      the run's router's zenoh id (the joined router's ACL names it: ``wire.acl``)
    robots          the ids of the robots that run on other hosts
    join_timeout_s  how long the run waits for them before it fails, naming the missing ones
    passwords       identity -> password: ``mesh`` (the joined routers, to the run's router) and
                    ``r<id>`` per remote robot (to its own host's router)
    tls             with TLS: the run's CA certificate and the mesh identity's client certificate
                    and key, PEM text (``ca_certificate``, ``mesh_certificate``, ``mesh_private_key``)

It holds secrets of this run only (identities and certificates are made anew per run, and the run
deletes the file when it ends): copy it to the joined hosts privately (``scp``), never through a
shared folder. A robot process reads no file at all: its configuration comes over the network from
the coordinator's queryable (``agent.process``).
"""

from __future__ import annotations

import ipaddress
import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Optional

from wire.acl import MESH, robot_identity
from wire.keys import check_run_id

JOIN_FORMAT = 1
FILE_NAME = "join.json5"
SECURITY = ("usrpwd", "tls", "insecure")
_ENDPOINT = re.compile(r"^(tcp|tls)/(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]+):([0-9]{1,5})$")
_TLS_FIELDS = ("ca_certificate", "mesh_certificate", "mesh_private_key")


class JoinError(ValueError):
    """A join file (or a ``--listen`` / robot list) that cannot be used: names it and why."""


@dataclass(frozen=True)
class JoinFile:
    run_id: str
    endpoint: str
    security: str
    robots: tuple[int, ...]
    join_timeout_s: float
    router_zid: Optional[str] = None
    passwords: dict = field(default_factory=dict)
    tls: Optional[dict] = None

    def to_dict(self) -> dict:
        return {"shoal_join": JOIN_FORMAT, "run_id": self.run_id, "endpoint": self.endpoint,
                "security": self.security, "router_zid": self.router_zid, "robots": list(self.robots),
                "join_timeout_s": self.join_timeout_s, "passwords": dict(self.passwords), "tls": self.tls}

    @classmethod
    def from_dict(cls, data, source: str = "join file") -> "JoinFile":
        """Every field checked (module doc); ``JoinError`` names the first one that is wrong."""
        def bad(what: str) -> JoinError:
            return JoinError(f"{source}: {what} (is this a join file written by `shoal run --remote-robots`?)")

        if not isinstance(data, dict) or data.get("shoal_join") != JOIN_FORMAT:
            raise bad(f"not a shoal join file of format {JOIN_FORMAT} (no 'shoal_join: {JOIN_FORMAT}')")
        try:
            run_id = check_run_id(data.get("run_id"))
        except ValueError as exc:
            raise bad(f"key 'run_id': {exc}") from None
        endpoint = check_endpoint(data.get("endpoint"), f"{source}: key 'endpoint'")
        security = data.get("security")
        if security not in SECURITY:
            raise bad(f"key 'security': expected one of {', '.join(SECURITY)}, got {security!r}")
        if (security == "tls") != endpoint.startswith("tls/"):
            raise bad(f"key 'endpoint': {endpoint} does not fit security {security!r} (tls/ goes with tls)")
        robots = data.get("robots")
        if (not isinstance(robots, list) or not robots or len(set(robots)) != len(robots)
                or not all(type(r) is int and r >= 0 for r in robots)):
            raise bad(f"key 'robots': expected a non-empty list of distinct robot ids, got {robots!r}")
        timeout = data.get("join_timeout_s")
        if isinstance(timeout, bool) or not isinstance(timeout, (int, float)) or not 0 < timeout < 1e6:
            raise bad(f"key 'join_timeout_s': expected a positive number of seconds, got {timeout!r}")
        zid, passwords, tls = data.get("router_zid"), data.get("passwords"), data.get("tls")
        if security != "insecure":
            if not isinstance(zid, str) or not re.fullmatch(r"[0-9a-f]{1,32}", zid):
                raise bad(f"key 'router_zid': expected the run's router's zenoh id (hex), got {zid!r}")
            need = [MESH, *(robot_identity(r) for r in robots)]
            if not isinstance(passwords, dict) or not all(isinstance(passwords.get(n), str) and passwords[n]
                                                          for n in need):
                missing = [n for n in need if not isinstance(passwords, dict) or not passwords.get(n)]
                raise bad(f"key 'passwords': no password for {', '.join(missing)}")
        if security == "tls":
            if not isinstance(tls, dict) or not all(isinstance(tls.get(k), str) and "-----BEGIN" in tls[k]
                                                    for k in _TLS_FIELDS):
                raise bad(f"key 'tls': expected PEM text for {', '.join(_TLS_FIELDS)}")
        return cls(run_id, endpoint, security, tuple(robots), float(timeout), zid,
                   dict(passwords or {}), dict(tls) if security == "tls" else None)


def check_endpoint(text, what: str = "--listen") -> str:
    """``tcp/ADDR:PORT`` (or ``tls/``) with a concrete address other hosts can dial (not 0.0.0.0
    nor ::) and a port in 1..65535; returns it. ``JoinError`` names ``what`` otherwise."""
    m = _ENDPOINT.match(text) if isinstance(text, str) else None
    if m is None:
        raise JoinError(f"{what}: expected tcp/ADDR:PORT (an address of this host other hosts can reach), "
                        f"got {text!r}")
    host, port = m.group(2).strip("[]"), int(m.group(3))
    if not 1 <= port <= 65535:
        raise JoinError(f"{what}: port {port} is not in 1..65535")
    try:
        unspecified = ipaddress.ip_address(host).is_unspecified
    except ValueError:  # a host name
        unspecified = False
    if unspecified:
        raise JoinError(f"{what}: {host} is no address another host can dial: give this host's own address "
                        "(the router listens on it, and the join file tells the other hosts to dial it)")
    return text


def parse_robot_ids(text: str) -> list[int]:
    """``4-8`` / ``4,6-7`` -> sorted distinct robot ids; ``JoinError`` otherwise."""
    ids: set[int] = set()
    for part in str(text).split(","):
        m = re.fullmatch(r"\s*([0-9]+)\s*(?:-\s*([0-9]+)\s*)?", part)
        if m is None or (m.group(2) is not None and int(m.group(2)) < int(m.group(1))):
            raise JoinError(f"expected robot ids like 4-8 or 4,6-7, got {text!r}")
        ids.update(range(int(m.group(1)), int(m.group(2) or m.group(1)) + 1))
    return sorted(ids)


def format_robot_ids(ids: Iterable[int]) -> str:
    """[4, 5, 6, 8] -> ``4-6,8`` (what ``parse_robot_ids`` reads)."""
    out, run = [], []
    for r in sorted(ids):
        if run and r == run[-1] + 1:
            run.append(r)
            continue
        if run:
            out.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]))
        run = [r]
    if run:
        out.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]))
    return ",".join(out)


def join_file_of(trust, run_id: str, listen: str, robots: Iterable[int], join_timeout_s: float) -> JoinFile:
    """The join file of a run's remote ``robots`` from its ``coordinator.runtime.trust.RunTrust``
    (made with ``listen``): the passwords it holds for them and the mesh, the PEM texts of its CA
    and of the mesh's certificate and key with TLS."""
    tls = None
    if trust.join["tls"] is not None:
        paths = trust.join["tls"]
        tls = {"ca_certificate": Path(paths["root_ca_certificate"]).read_text(),
               "mesh_certificate": Path(paths["connect_certificate"]).read_text(),
               "mesh_private_key": Path(paths["connect_private_key"]).read_text()}
    return JoinFile(run_id, listen, trust.mode, tuple(sorted(robots)), float(join_timeout_s), trust.router_zid,
                    dict(trust.join["passwords"]), tls)


def write_join_file(path: Path, join: JoinFile) -> Path:
    """Write ``join`` to ``path``, created 0600 (it holds secrets)."""
    text = ("// shoal join file: copy it privately to the hosts that run robots "
            f"{format_robot_ids(join.robots)} of run {join.run_id}, then run there:\n"
            f"//   shoal agents --join {FILE_NAME} --robots {format_robot_ids(join.robots)}\n"
            + json.dumps(join.to_dict(), indent=1) + "\n")
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)
    return Path(path)


def read_join_file(path: Path) -> JoinFile:
    """The join file at ``path``, checked (``JoinFile.from_dict``). A missing or unreadable file
    raises ``OSError``; anything else wrong, ``JoinError`` naming the file."""
    text = Path(path).read_text(encoding="utf-8", errors="replace")
    body = "\n".join(line for line in text.splitlines() if not line.lstrip().startswith("//"))
    try:
        data = json.loads(body)
    except ValueError as exc:
        raise JoinError(f"{path}: not a shoal join file (not JSON: {exc})") from None
    return JoinFile.from_dict(data, str(path))


def join_instructions(path: Path, join: JoinFile) -> str:
    """What ``shoal run`` prints for the operator of the other hosts."""
    ids = format_robot_ids(join.robots)
    return (f"shoal: waiting up to {join.join_timeout_s:g} s for robots {ids} from other hosts (router on "
            f"{join.endpoint}). Copy {path} to each of those hosts privately (it holds this run's secrets), "
            f"then run there:\n  shoal agents --join {FILE_NAME} --robots {ids}\n"
            "(split the robots between hosts with --robots, e.g. 4-6 on one and 7-8 on another)")

"""Per-run identities: credentials, certificates and zenoh configs in ``RUN_DIR/secrets/``.

Security modes of the processes runtime:

- ``usrpwd`` (the default): every identity of the run (``wire.acl.identities``) gets a fresh
  random password; the router checks it (``transport/auth/usrpwd``) and enforces the run's
  default-deny ACL (``wire.acl.run_acl``), so a client without credentials cannot open a
  session and an identity can publish and subscribe only where its role allows.
- ``tls``: the same, over TLS with mutual authentication: a per-run CA (``cryptography``),
  a router certificate for the loopback address and one client certificate per identity
  (CN = identity).
- ``insecure``: a plain router, no credentials (today's behaviour before identities).

A run with robots on other hosts (``remote_ids``, ``listen``: ``coordinator.runtime.join``) also
listens on ``listen``, has a fixed zenoh id (``RunTrust.router_zid``: the joined routers' ACL
names the run's router by it) and one more identity, ``mesh``, for the joined hosts' routers
(``wire.acl``); the remote robots' passwords and the mesh's credentials (with TLS its client
certificate, and the router's certificate names the listen address) are in ``RunTrust.join``,
for the join file, never in a file of their own.

``RUN_DIR/secrets/`` is 0700 and every file in it 0600: ``router.json5`` and its password
dictionary, ``<identity>.json5`` (a complete zenoh client config per identity), and with TLS the
CA, keys and certificates. A process is told the path of its own config, never a secret on its
command line or in its environment. ``remove`` deletes the folder when the run ends.
"""

from __future__ import annotations

import datetime
import os
import secrets
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Optional

from wire.acl import MESH, identities, robot_identity, run_acl
from wire.keys import Keys
from wire.zenoh_bus import (CLIENT_CONFIG, ROUTER_CONFIG, ROUTER_HUB_CONFIG, client_overrides, router_overrides,
                            write_config)

MODES = ("usrpwd", "tls", "insecure")


@dataclass(frozen=True)
class RunTrust:
    mode: str
    endpoint: str
    folder: Optional[Path]  # None when insecure
    router_zid: Optional[str] = None  # with joined hosts: the run's router's zenoh id
    join: Optional[dict] = None  # with joined hosts: {"passwords": {identity: password}, "tls": {...} or None}

    def client_config(self, identity: str) -> Optional[Path]:
        """The zenoh client config of ``identity`` (None when insecure)."""
        return None if self.folder is None else self.folder / f"{identity}.json5"

    @property
    def router_config(self) -> Optional[Path]:
        return None if self.folder is None else self.folder / "router.json5"

    def remove(self) -> None:
        if self.folder is not None:
            shutil.rmtree(self.folder, ignore_errors=True)


def _private_file(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def create_trust(run_dir: Path, keys: Keys, robot_ids: Iterable[int], mode: str, port: int,
                 fault_injector: bool = False, robot_endpoint: Optional[str] = None,
                 extra_ips: Iterable[str] = (), remote_ids: Iterable[int] = (),
                 listen: Optional[str] = None) -> RunTrust:
    """Make the run's identities for a router on loopback ``port``; returns where they are.
    ``robot_ids``: the robots of this host; ``robot_endpoint``: what they dial instead (a run with
    network faults: the relay on its bridge, ``coordinator.runtime.netfaults``), written into
    their configs; ``extra_ips``: more addresses the router's TLS certificate must name (that
    bridge address); ``remote_ids``, ``listen``: the robots of joined hosts and the endpoint
    their routers dial (module doc)."""
    if mode not in MODES:
        raise ValueError(f"security mode must be one of {', '.join(MODES)}, got {mode!r}")
    robot_ids, remote_ids = list(robot_ids), sorted(remote_ids)
    scheme = "tls" if mode == "tls" else "tcp"
    endpoint = f"{scheme}/127.0.0.1:{port}"
    zid = ("a" + secrets.token_hex(15)) if listen is not None else None  # a fixed id, no leading zero
    if mode == "insecure":
        return RunTrust(mode, endpoint, None, zid, {"passwords": {}, "tls": None} if listen else None)
    folder = Path(run_dir) / "secrets"
    folder.mkdir(mode=0o700)
    os.chmod(folder, 0o700)
    names = identities(robot_ids, fault_injector, mesh=listen is not None)
    passwords = {name: secrets.token_urlsafe(24) for name in names}
    dictionary = folder / "users.txt"
    _private_file(dictionary, "".join(f"{n}:{pw}\n" for n, pw in passwords.items()).encode())
    tls_router = tls_clients = None
    if mode == "tls":
        sans = [*extra_ips, *([_endpoint_host(listen)] if listen is not None else [])]
        tls_router, tls_clients = _make_certificates(folder, names, sans)
    acl = run_acl(keys, names, mesh_robots=remote_ids)
    overrides = router_overrides([endpoint, *([listen] if listen else [])], str(dictionary),
                                 secrets.token_urlsafe(24), acl, tls_router)
    if zid is not None:
        overrides["id"] = zid
    write_config(folder / "router.json5", ROUTER_CONFIG if listen is None else ROUTER_HUB_CONFIG, overrides)
    join = None
    if listen is not None:
        join = {"passwords": {MESH: passwords[MESH],
                              **{robot_identity(r): secrets.token_urlsafe(24) for r in remote_ids}},
                "tls": tls_clients[MESH] if tls_clients else None}
    robots = {robot_identity(r) for r in robot_ids}
    for name in names:
        dial = robot_endpoint if robot_endpoint is not None and name in robots else endpoint
        write_config(folder / f"{name}.json5", CLIENT_CONFIG,
                     client_overrides(dial, name, passwords[name], tls_clients[name] if tls_clients else None))
    return RunTrust(mode, endpoint, folder, zid, join)


def _endpoint_host(endpoint: str) -> str:
    """``tcp/10.0.0.1:7447`` -> ``10.0.0.1`` (``tls/[::1]:7447`` -> ``::1``)."""
    host = endpoint.split("/", 1)[1].rsplit(":", 1)[0]
    return host[1:-1] if host.startswith("[") else host


def _make_certificates(folder: Path, names: list[str], extra_ips: Iterable[str] = ()
                       ) -> tuple[dict[str, str], dict[str, dict[str, str]]]:
    """A per-run CA, the router's certificate (SAN 127.0.0.1, localhost and ``extra_ips``: IP
    addresses or host names) and one
    client certificate per identity (CN = identity). Returns the router's and each client's TLS paths."""
    import ipaddress

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = datetime.datetime.now(datetime.timezone.utc)
    valid = (now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=2))

    def key_pem(key) -> bytes:
        return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                 serialization.NoEncryption())

    def _san(name: str):
        try:
            return x509.IPAddress(ipaddress.ip_address(name))
        except ValueError:  # a host name
            return x509.DNSName(name)

    def cert(subject: str, key, issuer_name, issuer_key, *, ca: bool = False, server: bool = False):
        b = (x509.CertificateBuilder().subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject)]))
             .issuer_name(issuer_name).public_key(key.public_key()).serial_number(x509.random_serial_number())
             .not_valid_before(valid[0]).not_valid_after(valid[1])
             .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True))
        if server:
            b = b.add_extension(x509.SubjectAlternativeName(
                [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1")),
                 *(_san(name) for name in extra_ips)]), critical=False)
        if not ca:
            usage = ExtendedKeyUsageOID.SERVER_AUTH if server else ExtendedKeyUsageOID.CLIENT_AUTH
            b = b.add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
        return b.sign(issuer_key, hashes.SHA256())

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "shoal-run-ca")])
    ca_cert = cert("shoal-run-ca", ca_key, ca_name, ca_key, ca=True)
    ca_path = folder / "ca.crt"
    _private_file(ca_path, ca_cert.public_bytes(serialization.Encoding.PEM))

    def issue(name: str, server: bool) -> tuple[str, str]:
        key = ec.generate_private_key(ec.SECP256R1())
        c = cert(name, key, ca_name, ca_key, server=server)
        crt, pem = folder / f"{name}.crt", folder / f"{name}.key"
        _private_file(crt, c.public_bytes(serialization.Encoding.PEM))
        _private_file(pem, key_pem(key))
        return str(crt), str(pem)

    crt, pem = issue("router", server=True)
    router = {"root_ca_certificate": str(ca_path), "listen_certificate": crt, "listen_private_key": pem}
    clients = {}
    for name in names:
        crt, pem = issue(name, server=False)
        clients[name] = {"root_ca_certificate": str(ca_path), "connect_certificate": crt,
                         "connect_private_key": pem}
    return router, clients

"""The run's access-control list, derived from the key space (``wire.keys``), default deny.

Identities: ``r<id>`` for each robot, ``simworld``, ``coordinator``, ``observer`` (read-only:
the recorder and the view) and, only when a run injects the garbage fault, ``fault-injector``
(the experimenter's own source of malformed traffic, allowed to publish anywhere in the run).
Each identity authenticates to the router (``transport/auth/usrpwd``, and with TLS a client
certificate); the router enforces what each may do:

=============== =============================================== ==============================
identity        publishes (ingress put, liveliness token)       subscribes to
=============== =============================================== ==============================
robot N         its own pose (any cell), cmd, report; token     pose cells, its own sense,
                ``alive/N``                                      control; liveliness
simworld        sense (every robot), tick, log; token            every cmd, control; liveliness
                ``alive/simworld``
coordinator     control, signal; token ``alive/coordinator``     tick, every cmd, every report
observer        nothing                                          everything of the run
agents          nothing                                          signal (the launcher of a
                                                                 joined host)
mesh            what its hosts' robots and launchers publish     what they subscribe to
=============== =============================================== ==============================

Several hosts (``coordinator.runtime.join``): each host runs a router; the routers of joined
hosts dial the run's router as ``mesh`` (their own credentials, and with TLS a client
certificate). zenoh's ACL acts on every face of every router, so a message is checked twice:

- where it enters the mesh, by the router its publisher is a client of: a joined host's router
  (``joined_acl``) holds the same per-identity rules for its own robots and its launcher, and
  lets through what comes from the run's router (subject ``upstream``, matched by that router's
  zenoh id), which checked it where it entered;
- on the run's router, the face of a joined router is ``mesh``, allowed only what the remote
  robots and launchers may do together (``mesh_robots``): a joined host can never speak for
  simworld, the coordinator or a robot of the run's host, even with its router's ACL off.

Two rules of zenoh's ACL (``docs/zenoh.md`` section 6) shape the table: a rule's key
expression must *include* the message's key, and a subscriber's declaration is forwarded to
publishers as an egress message, so every identity may receive (egress) subscriber and
liveliness declarations anywhere in its run: they reveal interest, never data. Data reaches an
identity (egress put) only on the keys it may subscribe to.
"""

from __future__ import annotations

from typing import Any, Iterable

from wire.keys import Keys

SIMWORLD, COORDINATOR, OBSERVER, FAULT_INJECTOR = "simworld", "coordinator", "observer", "fault-injector"
AGENTS, MESH, UPSTREAM = "agents", "mesh", "upstream"


def robot_identity(robot_id: int) -> str:
    return f"r{robot_id}"


def identities(robot_ids: Iterable[int], fault_injector: bool = False, mesh: bool = False) -> list[str]:
    """Every identity of a run's router, robots by id first; ``mesh``: joined hosts' routers too."""
    return ([robot_identity(r) for r in sorted(robot_ids)] + [SIMWORLD, COORDINATOR, OBSERVER]
            + ([FAULT_INJECTOR] if fault_injector else []) + ([MESH] if mesh else []))


def _is_robot(identity: str) -> bool:
    return identity.startswith("r") and identity[1:].isdigit()


def _rights(keys: Keys, identity: str, mesh_robots: Iterable[int] = ()) -> tuple[list[str], list[str], list[str]]:
    """(keys it may put, liveliness tokens it may declare, key expressions it may subscribe to)."""
    if identity == SIMWORLD:
        return ([keys.sense_all(), keys.tick(), keys.log()], [keys.alive_simworld()],
                [keys.cmd_all(), keys.ctl()])
    if identity == COORDINATOR:
        return ([keys.ctl(), keys.signal_all()], [keys.alive_coordinator()],
                [keys.tick(), keys.cmd_all(), keys.report_all(), keys.log()])
    if identity == OBSERVER:
        return [], [], [keys.run_all()]
    if identity == FAULT_INJECTOR:
        return [keys.run_all()], [], [keys.tick()]
    if identity == AGENTS:
        return [], [], [keys.signal_all()]
    if identity == MESH:  # the union of what its robots and launchers may do
        puts, tokens, subs = [], [], [keys.pose_cells(), keys.ctl(), keys.signal_all()]
        for rid in sorted(mesh_robots):
            puts += [keys.pose_of(rid), keys.cmd(rid), keys.report(rid)]
            tokens.append(keys.alive(rid))
            subs.append(keys.sense(rid))
        return puts, tokens, subs
    rid = int(identity[1:])
    return ([keys.pose_of(rid), keys.cmd(rid), keys.report(rid)], [keys.alive(rid)],
            [keys.pose_cells(), keys.sense(rid), keys.ctl()])


def run_acl(keys: Keys, names: Iterable[str], subject_field: str = "usernames",
            mesh_robots: Iterable[int] = ()) -> dict[str, Any]:
    """The router's ``access_control`` section for a run's identities (default deny).
    ``subject_field``: how the router recognises an identity (``usernames`` with usrpwd,
    ``cert_common_names`` with mTLS); ``mesh_robots``: the robots of joined hosts, whose rights
    the ``mesh`` identity holds together (module doc)."""
    mesh_robots = sorted(mesh_robots)
    root = keys.run_all()
    rules: list[dict] = [
        {"id": "declarations", "permission": "allow", "flows": ["egress"],
         "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_token"],
         "key_exprs": [root]},
        {"id": "watch_liveliness", "permission": "allow", "flows": ["ingress"],
         "messages": ["declare_liveliness_subscriber", "liveliness_query"], "key_exprs": [keys.alive_all()]},
        {"id": "liveliness_replies", "permission": "allow", "flows": ["egress"],
         "messages": ["reply"], "key_exprs": [keys.alive_all()]},
    ]
    subjects: list[dict] = []
    policies: list[dict] = []
    for name in names:
        puts, tokens, subs = _rights(keys, name, mesh_robots)
        mine = []
        if name == COORDINATOR:  # it serves every robot's config (agent.config) on a queryable
            rules.append({"id": "serve-configs", "permission": "allow", "flows": ["ingress", "egress"],
                          "messages": ["declare_queryable", "query", "reply"], "key_exprs": [keys.config_all()]})
            mine.append("serve-configs")
        elif _is_robot(name) or (name == MESH and mesh_robots):  # a robot asks for its own config only
            asks = [int(name[1:])] if _is_robot(name) else mesh_robots
            rules.append({"id": f"{name}-config", "permission": "allow", "flows": ["ingress", "egress"],
                          "messages": ["query", "reply"], "key_exprs": [keys.config(r) for r in asks]})
            mine.append(f"{name}-config")
            if name == MESH:  # a joined router routes its robots' queries: it must know the queryable
                rules.append({"id": "mesh-queryable", "permission": "allow", "flows": ["egress"],
                              "messages": ["declare_queryable"], "key_exprs": [keys.config_all()]})
                mine.append("mesh-queryable")
        for kind, messages, flows, exprs in (("put", ["put", "delete"], ["ingress"], puts),
                                              ("token", ["liveliness_token"], ["ingress"], tokens),
                                              ("sub", ["declare_subscriber"], ["ingress"], subs),
                                              ("deliver", ["put", "delete"], ["egress"], subs)):
            if exprs:
                rules.append({"id": f"{name}-{kind}", "permission": "allow", "flows": flows,
                              "messages": messages, "key_exprs": exprs})
                mine.append(f"{name}-{kind}")
        subjects.append({"id": name, subject_field: [name]})
        policies.append({"id": f"{name}-policy", "subjects": [name],
                         "rules": ["declarations", "watch_liveliness", "liveliness_replies", *mine]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def joined_acl(keys: Keys, robot_ids: Iterable[int], upstream_zid: str) -> dict[str, Any]:
    """The ``access_control`` section of a joined host's router: its own robots' and launcher's
    rules (as on the run's router) and everything of the run to and from the run's router,
    recognised by its zenoh id ``upstream_zid`` (module doc)."""
    acl = run_acl(keys, [*(robot_identity(r) for r in sorted(robot_ids)), AGENTS])
    acl["rules"].append({"id": "upstream-all", "permission": "allow", "flows": ["ingress", "egress"],
                         "messages": ["put", "delete", "declare_subscriber", "declare_queryable", "query", "reply",
                                      "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"],
                         "key_exprs": [keys.run_all()]})
    acl["subjects"].append({"id": UPSTREAM, "zids": [upstream_zid]})
    acl["policies"].append({"id": f"{UPSTREAM}-policy", "subjects": [UPSTREAM], "rules": ["upstream-all"]})
    return acl

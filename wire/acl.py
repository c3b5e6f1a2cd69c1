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
coordinator     control; token ``alive/coordinator``             tick, every cmd, every report
observer        nothing                                          everything of the run
=============== =============================================== ==============================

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


def robot_identity(robot_id: int) -> str:
    return f"r{robot_id}"


def identities(robot_ids: Iterable[int], fault_injector: bool = False) -> list[str]:
    """Every identity of a run, robots by id first."""
    return ([robot_identity(r) for r in sorted(robot_ids)] + [SIMWORLD, COORDINATOR, OBSERVER]
            + ([FAULT_INJECTOR] if fault_injector else []))


def _rights(keys: Keys, identity: str) -> tuple[list[str], list[str], list[str]]:
    """(keys it may put, liveliness tokens it may declare, key expressions it may subscribe to)."""
    if identity == SIMWORLD:
        return ([keys.sense_all(), keys.tick(), keys.log()], [keys.alive_simworld()],
                [keys.cmd_all(), keys.ctl()])
    if identity == COORDINATOR:
        return [keys.ctl()], [keys.alive_coordinator()], [keys.tick(), keys.cmd_all(), keys.report_all(), keys.log()]
    if identity == OBSERVER:
        return [], [], [keys.run_all()]
    if identity == FAULT_INJECTOR:
        return [keys.run_all()], [], [keys.tick()]
    rid = int(identity[1:])
    return ([keys.pose_of(rid), keys.cmd(rid), keys.report(rid)], [keys.alive(rid)],
            [keys.pose_cells(), keys.sense(rid), keys.ctl()])


def run_acl(keys: Keys, names: Iterable[str], subject_field: str = "usernames") -> dict[str, Any]:
    """The router's ``access_control`` section for a run's identities (default deny).
    ``subject_field``: how the router recognises an identity (``usernames`` with usrpwd,
    ``cert_common_names`` with mTLS)."""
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
        puts, tokens, subs = _rights(keys, name)
        mine = []
        if name == COORDINATOR:  # it serves every robot's config (agent.config) on a queryable
            rules.append({"id": "serve-configs", "permission": "allow", "flows": ["ingress", "egress"],
                          "messages": ["declare_queryable", "query", "reply"], "key_exprs": [keys.config_all()]})
            mine.append("serve-configs")
        elif name.startswith("r") and name[1:].isdigit():  # a robot asks for its own config only
            rules.append({"id": f"{name}-config", "permission": "allow", "flows": ["ingress", "egress"],
                          "messages": ["query", "reply"], "key_exprs": [keys.config(int(name[1:]))]})
            mine.append(f"{name}-config")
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

"""The join file, robot lists, ``--listen`` and the mesh's access rights, without any network
(the three-host runs are ``tests/test_hosts.py``)."""

from __future__ import annotations

import json
import stat

import pytest

from coordinator.runtime.join import (
    JoinError,
    JoinFile,
    check_endpoint,
    format_robot_ids,
    parse_robot_ids,
    read_join_file,
    write_join_file,
)
from wire.acl import MESH, UPSTREAM, joined_acl, run_acl
from wire.keys import Keys

KEYS = Keys("run1")


def _join(**kw) -> JoinFile:
    base = dict(run_id="run1", endpoint="tcp/10.0.0.1:7447", security="usrpwd", robots=(4, 5, 6),
                join_timeout_s=120.0, router_zid="a1b2", passwords={"mesh": "m", "r4": "a", "r5": "b", "r6": "c"})
    base.update(kw)
    return JoinFile(**base)


def test_a_join_file_round_trips_and_is_private(tmp_path):
    path = write_join_file(tmp_path / "join.json5", _join())
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert "shoal agents --join join.json5 --robots 4-6" in path.read_text()  # the comment says what to run
    assert read_join_file(path) == _join()


@pytest.mark.parametrize("change, message", [
    ({"shoal_join": 2}, "not a shoal join file of format 1"),
    ({"run_id": "a/b"}, "key 'run_id'"),
    ({"endpoint": "tcp/0.0.0.0:7447"}, "0.0.0.0 is no address another host can dial"),
    ({"endpoint": "udp/10.0.0.1:7447"}, "expected tcp/ADDR:PORT"),
    ({"endpoint": "tls/10.0.0.1:7447"}, "does not fit security 'usrpwd'"),
    ({"robots": []}, "key 'robots'"),
    ({"robots": [4, 4]}, "key 'robots'"),
    ({"join_timeout_s": -1}, "key 'join_timeout_s'"),
    ({"router_zid": "XYZ"}, "key 'router_zid'"),
    ({"passwords": {"mesh": "m"}}, "no password for r4, r5, r6"),
    ({"security": "tls", "endpoint": "tls/10.0.0.1:7447"}, "key 'tls'"),
])
def test_a_damaged_join_file_names_the_key(tmp_path, change, message):
    data = {**_join().to_dict(), **change}
    path = tmp_path / "join.json5"
    path.write_text(json.dumps(data))
    with pytest.raises(JoinError, match=message.replace("(", r"\(").replace(".", r"\.")) as exc:
        read_join_file(path)
    assert str(path) in str(exc.value)


def test_robot_lists_and_listen_endpoints():
    assert parse_robot_ids("4-8") == [4, 5, 6, 7, 8] and parse_robot_ids("4,6-7, 9") == [4, 6, 7, 9]
    assert format_robot_ids([4, 5, 6, 8]) == "4-6,8" and parse_robot_ids(format_robot_ids([1, 3, 4])) == [1, 3, 4]
    for bad in ("", "8-4", "a", "4-"):
        with pytest.raises(JoinError):
            parse_robot_ids(bad)
    assert check_endpoint("tcp/192.168.1.5:7447") == "tcp/192.168.1.5:7447"
    assert check_endpoint("tcp/robots.lan:7447") == "tcp/robots.lan:7447"
    for bad in ("tcp/0.0.0.0:7447", "tcp/[::]:7447", "tcp/10.0.0.1:0", "tcp/10.0.0.1", "10.0.0.1:7447"):
        with pytest.raises(JoinError):
            check_endpoint(bad)


def _rights(acl: dict, subject: str) -> list[dict]:
    policy = next(p for p in acl["policies"] if subject in p["subjects"])
    return [r for r in acl["rules"] if r["id"] in policy["rules"]]


def _may(acl: dict, subject: str, flow: str, message: str, key: str) -> bool:
    """Whether a rule of ``subject`` names ``key`` exactly or by ``/*`` or ``/**`` (enough here)."""
    def covers(expr: str) -> bool:
        if expr.endswith("/**"):
            return key.startswith(expr[:-3])
        a, b = expr.split("/"), key.split("/")
        return len(a) == len(b) and all(x in ("*", y) for x, y in zip(a, b))

    return any(flow in r["flows"] and message in r["messages"] and any(covers(e) for e in r["key_exprs"])
               for r in _rights(acl, subject))


def test_the_mesh_may_speak_only_for_the_remote_robots():
    acl = run_acl(KEYS, ["r0", "simworld", "coordinator", MESH], mesh_robots=[4, 5])
    assert _may(acl, MESH, "ingress", "put", KEYS.pose(3, 4, 5))
    assert _may(acl, MESH, "ingress", "put", KEYS.cmd(4)) and _may(acl, MESH, "ingress", "liveliness_token", KEYS.alive(4))
    assert not _may(acl, MESH, "ingress", "put", KEYS.pose(3, 4, 0))  # a robot of the run's host
    assert not _may(acl, MESH, "ingress", "put", KEYS.sense(4))  # simworld's
    assert not _may(acl, MESH, "ingress", "put", KEYS.ctl()) and not _may(acl, MESH, "ingress", "put", KEYS.signal(4))
    assert not _may(acl, MESH, "ingress", "liveliness_token", KEYS.alive_simworld())
    assert _may(acl, MESH, "egress", "put", KEYS.sense(5)) and not _may(acl, MESH, "egress", "put", KEYS.sense(0))
    assert _may(acl, MESH, "ingress", "query", KEYS.config(4)) and not _may(acl, MESH, "ingress", "query", KEYS.config(0))
    assert _may(acl, MESH, "egress", "declare_queryable", KEYS.config_all())  # it routes its robots' queries
    assert _may(acl, "coordinator", "ingress", "put", KEYS.signal(4))


def test_a_joined_router_checks_its_robots_and_trusts_the_runs_router_by_zid():
    acl = joined_acl(KEYS, [4, 5], "a1b2c3")
    assert {"id": UPSTREAM, "zids": ["a1b2c3"]} in acl["subjects"]
    assert _may(acl, "r4", "ingress", "put", KEYS.pose(1, 1, 4)) and not _may(acl, "r4", "ingress", "put", KEYS.pose(1, 1, 5))
    assert _may(acl, "agents", "egress", "put", KEYS.signal(4)) and not _may(acl, "agents", "ingress", "put", KEYS.ctl())
    assert _may(acl, UPSTREAM, "ingress", "put", KEYS.sense(4)) and _may(acl, UPSTREAM, "egress", "put", KEYS.pose(1, 1, 4))


def test_bench_hosts_splits_robots_in_blocks_and_measures_rates_over_the_window():
    from coordinator.bench.hosts import _rates, robot_blocks

    assert robot_blocks(9, 3) == [[0, 1, 2], [3, 4, 5], [6, 7, 8]]
    assert [len(b) for b in robot_blocks(25, 3)] == [8, 8, 9] and sum(robot_blocks(50, 3), []) == list(range(50))
    samples = [(0.0, {0: 1.0, 1: 1.0}, {1: (0, 0)}), (1.0, {0: 1.5, 1: 1.1}, {1: (1000, 500)}),
               (3.0, {0: 2.5, 1: 1.3}, {1: (5000, 2500)}), (4.0, {0: 2.6}, {1: (9000, 9000)})]  # router 1 gone
    r = _rates(samples, 0.5)
    assert r == {"window_s": 2.0, "router0_cpu_pct": 50.0, "router1_cpu_pct": 10.0,
                 "host1_out_kB_s": 2.0, "host1_in_kB_s": 1.0}

"""One contract suite for the bus port, run against the in-memory bus and the zenoh adapter.

The zenoh parameter starts a real router (``python -m wire.router``) on a free loopback port
and stops it afterwards (only its own pid). zenoh delivery is asynchronous: every wait is a
bounded poll for a condition; a timeout fails the test, no test asserts a duration.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from wire import messages as m
from wire.bus import BadKeyExpr, Bus, BusClosed, Inbox, SubscriptionSet
from wire.codec import RejectCounter, encode
from wire.keys import Keys
from wire.memory_bus import MemoryNetwork

REPO = Path(__file__).resolve().parent.parent
K = Keys("contract")
WAIT_S = 10.0


def wait_for(pred, timeout_s: float = WAIT_S, poll_s: float = 0.005) -> bool:
    end = time.monotonic() + timeout_s
    while True:
        if pred():
            return True
        if time.monotonic() > end:
            return False
        time.sleep(poll_s)


class Collect:
    """Drains an Inbox into a list as the test polls."""

    def __init__(self) -> None:
        self.inbox = Inbox()
        self.items: list[tuple[str, bytes]] = []

    def poll(self) -> list[tuple[str, bytes]]:
        self.items.extend(self.inbox.drain())
        return self.items

    def payloads(self) -> list[bytes]:
        return [p for _, p in self.poll()]


# --------------------------------------------------------------------------- harnesses


class MemoryHarness:
    kind = "memory"

    def __init__(self) -> None:
        self.net = MemoryNetwork(seed=1)

    def endpoint(self, name: str) -> Bus:
        return self.net.endpoint(name)

    def ready(self, pub: Bus, sub_key: str, probe_key: str | None, collect: Collect) -> None:
        """Subscriptions are live at once in memory."""


class _Router:
    def __init__(self) -> None:
        self.proc = None
        self.endpoint = None
        for _ in range(5):
            with socket.socket() as s:
                s.bind(("127.0.0.1", 0))
                port = s.getsockname()[1]
            ep = f"tcp/127.0.0.1:{port}"
            env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
            env.pop("ZENOH_RUNTIME", None)
            proc = subprocess.Popen([sys.executable, "-m", "wire.router", "--listen", ep], cwd=REPO, env=env,
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            lines: list[str] = []
            t = threading.Thread(target=lambda p=proc, out=lines: out.extend(iter(p.stdout.readline, "")), daemon=True)
            t.start()
            if wait_for(lambda p=proc, out=lines: any(ln.startswith("READY") for ln in out) or p.poll() is not None):
                if proc.poll() is None:
                    self.proc, self.endpoint = proc, ep
                    return
            self._stop(proc)
        raise RuntimeError("could not start a zenoh router")

    @staticmethod
    def _stop(proc) -> None:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10)

    def stop(self) -> int | None:
        self._stop(self.proc)
        return self.proc.returncode


@pytest.fixture(scope="module")
def router():
    r = _Router()
    yield r
    assert r.stop() == 0  # SIGTERM is a clean stop


class ZenohHarness:
    kind = "zenoh"

    def __init__(self, router: _Router) -> None:
        from wire.zenoh_bus import ZenohBus

        self._cls = ZenohBus
        self.router = router
        self.buses: list[Bus] = []

    def endpoint(self, name: str) -> Bus:
        b = self._cls(self.router.endpoint, name=name)
        self.buses.append(b)
        return b

    def ready(self, pub: Bus, sub_key: str, probe_key: str | None, collect: Collect) -> None:
        """Wait until ``pub``'s samples on ``probe_key`` reach the subscription (declare propagated)."""
        probe_key = probe_key or sub_key
        assert wait_for(lambda: (pub.publish(probe_key, b"probe"), b"probe" in collect.payloads())[1])
        # probes still in flight arrive before this fence (one publisher's samples stay in order)
        pub.publish(probe_key, b"fence")
        assert wait_for(lambda: b"fence" in collect.payloads())
        collect.inbox.drain()
        collect.items.clear()

    def close(self) -> None:
        for b in self.buses:
            b.close()


@pytest.fixture(params=["memory", pytest.param("zenoh", marks=pytest.mark.slow)])
def harness(request):
    if request.param == "memory":
        yield MemoryHarness()
        return
    h = ZenohHarness(request.getfixturevalue("router"))
    yield h
    h.close()


# ----------------------------------------------------------------------------- contract


def test_exact_and_wildcard_delivery(harness):
    a, b = harness.endpoint("a"), harness.endpoint("b")
    exact, cell, every = Collect(), Collect(), Collect()
    b.subscribe(K.cmd(3), exact.inbox)
    b.subscribe(K.cell_subscription(2, -1), cell.inbox)
    b.subscribe(K.pose_all(), every.inbox)
    harness.ready(a, K.cmd(3), None, exact)
    harness.ready(a, K.pose(2, -1, 0), None, cell)
    every.inbox.drain()
    every.items.clear()

    a.publish(K.cmd(3), b"c3")
    a.publish(K.cmd(4), b"c4")  # matches nothing we hold
    a.publish(K.pose(2, -1, 7), b"p7")
    a.publish(K.pose(2, -2, 8), b"p8")  # other cell
    a.publish(K.pose(2, -1, 9), b"end")  # sentinel: same publisher, so it arrives last
    assert wait_for(lambda: b"end" in cell.payloads() and b"end" in every.payloads())
    assert wait_for(lambda: b"c3" in exact.payloads())
    assert exact.poll() == [(K.cmd(3), b"c3")]
    assert cell.poll() == [(K.pose(2, -1, 7), b"p7"), (K.pose(2, -1, 9), b"end")]
    assert [p for _, p in every.poll()] == [b"p7", b"p8", b"end"]


def test_callback_target_gets_key_and_payload(harness):
    a, b = harness.endpoint("a"), harness.endpoint("b")
    got: list = []
    probe = Collect()
    b.subscribe(K.tick(), lambda k, p: got.append((k, p)))
    b.subscribe(K.tick(), probe.inbox)
    harness.ready(a, K.tick(), None, probe)
    n0 = len(got)
    a.publish(K.tick(), b"t1")
    assert wait_for(lambda: (K.tick(), b"t1") in got[n0:])
    assert all(isinstance(p, bytes) for _, p in got)


def test_remote_only_hides_own_publications(harness):
    a, b = harness.endpoint("a"), harness.endpoint("b")
    mine, probe = Collect(), Collect()
    a.subscribe(K.ctl(), mine.inbox, remote_only=True)
    b.subscribe(K.ctl(), probe.inbox)
    harness.ready(b, K.ctl(), None, mine)  # b's probe reaches a's remote-only subscription
    a.publish(K.ctl(), b"own")
    b.publish(K.ctl(), b"other")
    assert wait_for(lambda: b"other" in mine.payloads())
    assert wait_for(lambda: b"own" in probe.payloads())  # and a's sample did go out
    assert b"own" not in mine.payloads()


def test_undeclare_stops_delivery(harness):
    a, b = harness.endpoint("a"), harness.endpoint("b")
    c, sentinel = Collect(), Collect()
    sub = b.subscribe(K.report(1), c.inbox)
    b.subscribe(K.report_all(), sentinel.inbox)
    harness.ready(a, K.report(1), None, c)
    sub.undeclare()
    sub.undeclare()  # idempotent
    a.publish(K.report(1), b"after")
    assert wait_for(lambda: b"after" in sentinel.payloads())
    assert c.poll() == []


def test_make_before_break_resubscription_loses_nothing(harness):
    """Re-subscribe the same expression (declare new, then undeclare old) while publishing."""
    a, b = harness.endpoint("robot1"), harness.endpoint("robot2")
    c = Collect()
    key, expr = K.pose(5, 5, 1), K.cell_subscription(5, 5)
    sub = b.subscribe(expr, c.inbox)
    harness.ready(a, key, None, c)
    n = 1000
    for i in range(n):
        a.publish(key, i.to_bytes(4, "big"))
        if i % 5 == 0:
            new = b.subscribe(expr, c.inbox)  # make ...
            sub.undeclare()  # ... before break
            sub = new
    a.publish(key, b"end")
    assert wait_for(lambda: b"end" in c.payloads())
    seen = {int.from_bytes(p, "big") for p in c.payloads() if p != b"end"}
    assert seen == set(range(n)), f"lost {sorted(set(range(n)) - seen)[:10]}"


def test_moving_robot_keeps_every_beacon_of_cells_it_keeps(harness):
    """A robot crossing cells (SubscriptionSet, make-before-break): nothing lost on kept cells."""
    from wire.keys import CellGrid

    grid = CellGrid(2.0)
    pubs = {rid: harness.endpoint(f"robot{rid}") for rid in (1, 2)}
    me = harness.endpoint("robot0")
    c = Collect()
    subs = SubscriptionSet(me, c.inbox, remote_only=True)
    # robot 1 sits in cell (5, 5) the whole time; robot 2 in (7, 5), heard only part of the way
    k1, k2 = K.pose(5, 5, 1), K.pose(7, 5, 2)
    subs.update(K.cell_subscription(*cell) for cell in grid.cells_covering(8.0, 11.0, 4.0))
    harness.ready(pubs[1], k1, None, c)
    n, x, changes = 600, 8.0, 0
    for i in range(n):
        pubs[1].publish(k1, i.to_bytes(4, "big"))
        pubs[2].publish(k2, i.to_bytes(4, "big"))
        if i % 3 == 0:
            x += 0.05 if (i // 150) % 2 == 0 else -0.05  # back and forth across cell borders
            added, removed = subs.update(K.cell_subscription(*cell) for cell in grid.cells_covering(x, 11.0, 4.0))
            changes += added + removed
            assert K.cell_subscription(5, 5) in subs.exprs
    pubs[1].publish(k1, b"end")
    assert wait_for(lambda: b"end" in c.payloads())
    seen = {int.from_bytes(p, "big") for k, p in c.poll() if k == k1 and p != b"end"}
    assert seen == set(range(n)), f"lost {sorted(set(range(n)) - seen)[:10]}"
    assert changes > 20
    assert all(k in (k1, k2) for k, _ in c.poll())
    subs.close()
    assert subs.exprs == frozenset()


def test_liveliness_token_appear_and_disappear(harness):
    watcher = harness.endpoint("coordinator")
    early = harness.endpoint("robot0")
    early.declare_token(K.alive(0))
    events: list = []
    lock = threading.Lock()

    def on_change(key, alive):
        with lock:
            events.append((key, alive))

    watcher.watch_liveliness(K.alive_all(), on_change, history=True)
    assert wait_for(lambda: (K.alive(0), True) in events)  # history

    late = harness.endpoint("robot1")
    tok = late.declare_token(K.alive(1))
    assert wait_for(lambda: (K.alive(1), True) in events)
    tok.undeclare()
    assert wait_for(lambda: (K.alive(1), False) in events)

    early.close()  # closing the endpoint withdraws its tokens
    assert wait_for(lambda: (K.alive(0), False) in events)
    assert events.count((K.alive(0), True)) == 1


def test_liveliness_without_history_only_reports_changes(harness):
    watcher, r = harness.endpoint("coordinator"), harness.endpoint("robot")
    r.declare_token(K.alive(7))
    seen: list = []
    # a history watcher as a barrier: once it has seen robot 7, so has the router
    barrier: list = []
    watcher.watch_liveliness(K.alive(7), lambda k, a: barrier.append(a), history=True)
    assert wait_for(lambda: True in barrier)
    watcher.watch_liveliness(K.alive_all(), lambda k, a: seen.append((k, a)), history=False)
    sim = harness.endpoint("simworld")
    sim.declare_token(K.alive_simworld())
    assert wait_for(lambda: (K.alive_simworld(), True) in seen)
    assert (K.alive(7), True) not in seen


def test_malformed_payload_is_counted_and_dropped_by_the_codec_guard(harness):
    robot, sim = harness.endpoint("robot3"), harness.endpoint("simworld")
    c = Collect()
    sim.subscribe(K.cmd_all(), c.inbox)
    harness.ready(robot, K.cmd(3), None, c)
    good = m.Cmd(3, 12, 0.25, 1.0, 2, 1, False, 5, 2)
    robot.publish(K.cmd(3), b"\xc1garbage")
    robot.publish(K.cmd(3), encode(m.Cmd(4, 12, 0.25, 1.0, 2, 1, False, 5, 2)))  # spoofing robot 4
    robot.publish(K.cmd(3), encode(m.Cmd(3, 2, 0.25, 1.0, 2, 1, False, 5, 2)))  # stale
    robot.publish(K.cmd(3), encode(good))
    assert wait_for(lambda: len(c.poll()) == 4)
    guard = RejectCounter("simworld")
    out = guard.decode_all(c.poll(), expect=m.Cmd, tick_window=(12, 13))
    assert out == [(K.cmd(3), good)]
    assert guard.counts == {"malformed": 1, "spoofed_sender": 1, "stale_tick": 1}


def test_close_is_clean_and_idempotent(harness):
    b = harness.endpoint("x")
    other = harness.endpoint("y")
    b.subscribe(K.ctl(), Inbox())
    b.subscribe(K.tick(), lambda k, p: None)
    b.declare_token(K.alive(11))
    b.watch_liveliness(K.alive_all(), lambda k, a: None)
    b.publish(K.ctl(), b"x")
    b.close()
    b.close()
    with pytest.raises(BusClosed):
        b.publish(K.ctl(), b"x")
    with pytest.raises(BusClosed):
        b.subscribe(K.ctl(), Inbox())
    other.publish(K.ctl(), b"still fine")
    with b if False else other:  # context manager closes
        pass
    with pytest.raises(BusClosed):
        other.declare_token(K.alive(12))


def test_bad_keys_are_refused(harness):
    b = harness.endpoint("x")
    with pytest.raises(BadKeyExpr):
        b.publish(f"{K.root}/pose/*/0/1", b"x")
    with pytest.raises(BadKeyExpr):
        b.subscribe("a//b", Inbox())
    with pytest.raises(BadKeyExpr):
        b.declare_token(K.alive_all())
    with pytest.raises(TypeError):
        b.publish(K.ctl(), "not bytes")


# ------------------------------------------------------------------ zenoh process hygiene


@pytest.mark.slow
def test_process_exits_even_if_it_forgets_to_close(router):
    """A callback subscriber left open must not hang interpreter exit (atexit closes it)."""
    code = (
        "from wire.zenoh_bus import ZenohBus\n"
        f"b = ZenohBus({router.endpoint!r})\n"
        "b.subscribe('shoal/v1/x/ctl', lambda k, p: None)\n"
        "b.declare_token('shoal/v1/x/alive/1')\n"
        "print('OPEN', flush=True)\n"
    )
    p = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=30)
    assert p.returncode == 0 and "OPEN" in p.stdout, p.stderr


@pytest.mark.slow
def test_killed_process_token_disappears(router):
    from wire.zenoh_bus import ZenohBus

    code = (
        "import sys, time\n"
        "from wire.zenoh_bus import ZenohBus\n"
        f"b = ZenohBus({router.endpoint!r})\n"
        f"b.declare_token({K.alive(42)!r})\n"
        "print('UP', flush=True)\n"
        "time.sleep(60)\n"
    )
    events: list = []
    with ZenohBus(router.endpoint, name="watcher") as w:
        w.watch_liveliness(K.alive(42), lambda k, a: events.append(a))
        p = subprocess.Popen([sys.executable, "-c", code], cwd=REPO, stdout=subprocess.PIPE, text=True)
        try:
            assert p.stdout.readline().strip() == "UP"
            assert wait_for(lambda: True in events)
            p.kill()
            p.wait(10)
            assert wait_for(lambda: events[-1] is False)
        finally:
            if p.poll() is None:
                p.kill()
                p.wait(10)


def _rss_kb(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS:"))


DISTINCT_KEYS = 5000


@pytest.mark.slow
def test_publishing_on_many_distinct_keys_leaves_no_state_behind():
    """A robot publishes on one pose key per cell it visits: over a long run, thousands of
    distinct keys. Publishing must not leave per-key state in the router or the publisher
    (a declared zenoh Publisher does, even undeclared: ~3 KB of router RSS and ~1.9 KB of the
    publisher's per key, zenoh.md section 13), and every sample still reaches a wildcard
    subscriber. Own router: the module's one carries other tests' state."""
    from wire.zenoh_bus import ZenohBus

    keys = [K.pose(i % 100, i // 100, 7) for i in range(DISTINCT_KEYS)]
    warm = [K.pose(-1 - i, 0, 7) for i in range(200)]  # sets the allocators' working size
    code = (
        "import sys, time\n"
        "from wire.keys import Keys\n"
        "from wire.zenoh_bus import ZenohBus\n"
        "def rss():\n"
        "    return next(int(l.split()[1]) for l in open('/proc/self/status') if l.startswith('VmRSS:'))\n"
        "K = Keys('contract')\n"
        "b = ZenohBus(sys.argv[1], name='pub')\n"
        "def burst(keys):\n"
        "    for n, key in enumerate(keys):\n"
        "        b.publish(key, b'x' * 100)\n"
        "        if n % 100 == 99:\n"
        "            time.sleep(0.01)\n"
        f"burst([K.pose(-1 - i, 0, 7) for i in range({len(warm)})])\n"
        "time.sleep(0.5)\n"
        "print('WARM', rss(), flush=True)\n"
        "sys.stdin.readline()\n"
        f"burst([K.pose(i % 100, i // 100, 7) for i in range({DISTINCT_KEYS})])\n"
        "time.sleep(0.5)\n"
        "print('DONE', rss(), flush=True)\n"
        "sys.stdin.readline()\n"
    )
    router = _Router()
    seen: set[str] = set()
    try:
        with ZenohBus(router.endpoint, name="sub") as sub:
            sub.subscribe(K.pose_all(), lambda key, payload: seen.add(key))
            p = subprocess.Popen([sys.executable, "-c", code, router.endpoint], cwd=REPO,
                                 stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
            try:
                word, pub_warm = p.stdout.readline().split()
                assert word == "WARM" and wait_for(lambda: seen.issuperset(warm))
                router_warm = _rss_kb(router.proc.pid)
                p.stdin.write("\n")
                p.stdin.flush()
                word, pub_done = p.stdout.readline().split()
                assert word == "DONE"
                assert wait_for(lambda: len(seen.intersection(keys)) >= 0.95 * DISTINCT_KEYS)
                router_growth_kb = _rss_kb(router.proc.pid) - router_warm
                pub_growth_kb = int(pub_done) - int(pub_warm)
                p.stdin.write("\n")
                p.stdin.flush()
                p.wait(10)
            finally:
                if p.poll() is None:
                    p.kill()
                    p.wait(10)
    finally:
        router.stop()
    # a declared Publisher per key: router +15 MB, publisher +9 MB for 5000 keys
    assert router_growth_kb < 3000, f"router grew {router_growth_kb} kB over {DISTINCT_KEYS} distinct keys"
    assert pub_growth_kb < 3000, f"publisher grew {pub_growth_kb} kB over {DISTINCT_KEYS} distinct keys"


# ------------------------------------------------------------- memory-only: fault rules


def _pub_seq(net, key, n, pub="a", sub="b"):
    a, b = net.endpoint(pub), net.endpoint(sub)
    c = Collect()
    b.subscribe(key, c.inbox)
    for i in range(n):
        a.publish(key, bytes([i % 256]))
    return a, b, c


def test_memory_drop_is_seeded_and_deterministic():
    runs = []
    for _ in range(2):
        net = MemoryNetwork(seed=42)
        net.drop(K.pose_all(), 0.3)
        *_, c = _pub_seq(net, K.pose(0, 0, 1), 200)
        runs.append(c.payloads())
    assert runs[0] == runs[1]
    assert 100 < len(runs[0]) < 180
    net = MemoryNetwork(seed=43)
    net.drop(K.pose_all(), 0.3)
    *_, c = _pub_seq(net, K.pose(0, 0, 1), 200)
    assert c.payloads() != runs[0]


def test_memory_literal_heads():
    from wire.bus import literal_head

    assert literal_head("a/b/c") == "a/b/c"
    assert literal_head("a/b/*") == "a/b"
    assert literal_head("a/**/c") == "a"
    assert literal_head("a/x$*/c") == "a"
    assert literal_head("**") == ""


def test_memory_routes_by_head_in_declaration_order_without_a_scan(monkeypatch):
    # a publish looks at the subscriptions whose literal head prefixes its key, not at all of them
    # (in-process runs at 100 robots hold thousands of cell subscriptions), and delivers in
    # declaration order whatever the heads
    import wire.memory_bus as memory_bus

    net = MemoryNetwork(seed=1)
    a, b = net.endpoint("a"), net.endpoint("b")
    got: list[str] = []
    for expr, name in ((K.pose(3, 4, 7), "exact"), (K.run_all(), "run"), (K.cell_subscription(3, 4), "cell"),
                       ("**", "all")):
        b.subscribe(expr, lambda key, payload, name=name: got.append(name))
    for cx in range(50):
        for cy in range(50):
            b.subscribe(K.cell_subscription(100 + cx, cy), lambda key, payload: got.append("elsewhere"))
    calls = []
    real = memory_bus.key_matches
    monkeypatch.setattr(memory_bus, "key_matches", lambda e, k: calls.append(e) or real(e, k))
    a.publish(K.pose(3, 4, 7), b"x")
    assert got == ["exact", "run", "cell", "all"]
    assert len(calls) <= 4
    sub = b.subscribe(K.cell_subscription(3, 4), lambda key, payload: got.append("late"))
    sub.undeclare()
    got.clear()
    a.publish(K.pose(3, 4, 7), b"y")
    assert got == ["exact", "run", "cell", "all"]


def _liveliness_story(net: MemoryNetwork, seed: int) -> list[tuple[str, str, bool]]:
    """A seeded sequence of token, watcher, partition and endpoint changes; every event seen."""
    import random

    rng = random.Random(seed)
    events: list[tuple[str, str, bool]] = []
    eps = [net.endpoint(f"e{i}") for i in range(6)]
    tokens: list = []
    rules: list = []
    for step in range(400):
        e = rng.choice(eps)
        if e.closed:
            continue
        op = rng.random()
        if op < 0.35:
            tokens.append(e.declare_token(K.alive(rng.randrange(8))))  # the same key twice at times
        elif op < 0.55 and tokens:
            tokens.pop(rng.randrange(len(tokens))).undeclare()
        elif op < 0.7:
            expr = rng.choice([K.alive_all(), K.alive(rng.randrange(8))])
            e.watch_liveliness(expr, lambda k, alive, w=f"{e.name}#{step}": events.append((w, k, alive)),
                               history=rng.random() < 0.7)
        elif op < 0.8:
            cut = {f"e{i}" for i in rng.sample(range(6), 2)}
            rules.append(net.partition(lambda s, r, cut=cut: (s in cut) != (r in cut)))
        elif op < 0.9 and rules:
            rules.pop(rng.randrange(len(rules))).remove()
        elif op < 0.905:
            e.close()
    return events


@pytest.mark.parametrize("seed", range(5))
def test_memory_liveliness_refreshed_by_key_tells_what_a_full_refresh_tells(seed, monkeypatch):
    # a token coming or going refreshes only the watchers of its key (at 100 robots the full
    # refresh per declaration was most of an in-process start-up): the same events, same order
    incremental = _liveliness_story(MemoryNetwork(seed=1), seed)
    full_refresh = MemoryNetwork._refresh_liveliness
    monkeypatch.setattr(MemoryNetwork, "_refresh_liveliness", lambda self, key=None, watcher=None: full_refresh(self))
    assert incremental == _liveliness_story(MemoryNetwork(seed=1), seed)
    assert len(incremental) > 15


def test_memory_drop_applies_only_to_matching_keys_and_can_be_removed():
    net = MemoryNetwork(seed=1)
    rule = net.drop(K.cmd_all(), 1.0)
    a, b = net.endpoint("a"), net.endpoint("b")
    c = Collect()
    b.subscribe(K.run_all(), c.inbox)
    a.publish(K.cmd(1), b"lost")
    a.publish(K.tick(), b"kept")
    rule.remove()
    a.publish(K.cmd(1), b"back")
    assert c.payloads() == [b"kept", b"back"]


def test_memory_delay_in_steps_with_jitter_is_deterministic():
    orders = []
    for _ in range(2):
        net = MemoryNetwork(seed=5)
        net.delay(K.tick(), 2, jitter_steps=3)
        *_, c = _pub_seq(net, K.tick(), 20)
        assert c.payloads() == [] and net.pending == 20
        net.step()
        assert len(c.payloads()) < 20
        net.flush()
        orders.append(c.payloads())
    assert orders[0] == orders[1]
    assert sorted(orders[0]) == [bytes([i]) for i in range(20)]
    assert orders[0] != sorted(orders[0])  # jitter reorders


def test_memory_partition_cuts_data_and_liveliness_until_healed():
    net = MemoryNetwork(seed=0)
    a, b, c3 = net.endpoint("r1"), net.endpoint("r2"), net.endpoint("r3")
    got = Collect()
    b.subscribe(K.pose_all(), got.inbox)
    events: list = []
    b.watch_liveliness(K.alive_all(), lambda k, alive: events.append((k, alive)))
    a.declare_token(K.alive(1))
    c3.declare_token(K.alive(3))
    assert events == [(K.alive(1), True), (K.alive(3), True)]
    rule = net.split({"r1"}, {"r2", "r3"})
    assert events[-1] == (K.alive(1), False)
    a.publish(K.pose(0, 0, 1), b"cut")
    c3.publish(K.pose(0, 0, 3), b"same side")
    rule.remove()
    assert events[-1] == (K.alive(1), True)
    a.publish(K.pose(0, 0, 1), b"healed")
    assert got.payloads() == [b"same side", b"healed"]
    assert net.stats["partitioned"] == 1


def test_memory_kill_silences_endpoint_and_withdraws_tokens():
    net = MemoryNetwork(seed=0)
    a, w = net.endpoint("r1"), net.endpoint("coord")
    got, events = Collect(), []
    w.subscribe(K.run_all(), got.inbox)
    w.watch_liveliness(K.alive_all(), lambda k, alive: events.append((k, alive)))
    a.declare_token(K.alive(1))
    net.kill("r1")
    assert events == [(K.alive(1), True), (K.alive(1), False)]
    a.publish(K.tick(), b"ghost")  # a dead process says nothing, and does not crash its caller
    assert got.payloads() == []
    again = net.endpoint("r1")  # restart under the same name
    again.declare_token(K.alive(1))
    assert events[-1] == (K.alive(1), True)


def test_memory_delayed_delivery_to_undeclared_subscription_is_dropped():
    net = MemoryNetwork(seed=0)
    net.delay(K.tick(), 1)
    a, b = net.endpoint("a"), net.endpoint("b")
    c = Collect()
    s = b.subscribe(K.tick(), c.inbox)
    a.publish(K.tick(), b"x")
    s.undeclare()
    net.flush()
    assert c.payloads() == []


def test_a_queryable_answers_and_undeclares(harness):
    a, b = harness.endpoint("a"), harness.endpoint("b")
    asked: list = []

    def answer(key: str, payload: bytes):
        asked.append((key, payload))
        return b"config-of-" + key.rsplit("/", 1)[1].encode() if key.endswith("/3") else None

    q = a.declare_queryable(f"{K.root}/config/*", answer)
    assert wait_for(lambda: b.query(f"{K.root}/config/3", b"who", timeout_s=0.5) == [(f"{K.root}/config/3", b"config-of-3")])
    assert (f"{K.root}/config/3", b"who") in asked
    assert b.query(f"{K.root}/config/4", timeout_s=0.3) == []  # the handler chose not to answer
    q.undeclare()
    assert wait_for(lambda: b.query(f"{K.root}/config/3", timeout_s=0.3) == [])

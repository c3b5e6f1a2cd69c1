"""The floor world process (``python -m coordinator.bench.floor.world``): simworld's lockstep
message pattern, with no physics.

A ``wire.zenoh_bus.ZenohBus`` client (simworld's identity under the run's ACL) subscribed, as
simworld is, to every robot's command and to control, into ``wire.bus.Inbox``es. It waits until
every robot's liveliness token is up (simworld's start barrier), then ticks as fast as the robots
go: publish Sense(t) to each of the N robots, then wait as ``simworld.process.SimworldDriver``
does (drain, check, ``Inbox.get`` with a 20 ms timeout per command) until the N Cmd(t) are in,
then tick t + 1.

Talks to the bench over its standard streams, one line each:

- ``UP <n>`` once every token is up;
- after at least ``--warmup-s`` and ``WARMUP_TICKS`` ticks: ``PAUSE <t0>`` before Sense(t0), then
  it waits for a line on stdin (the bench reads ``/proc`` meanwhile: every process is idle);
- Sense(t0) carries ``plan.MARK``; ``TICK <t> <seconds into the window>`` about every 2 s;
- after ``--seconds``: ``PAUSE <t1>`` before tick t1 (the window is ticks t0 .. t1 - 1), a line
  on stdin, then Sense(t1) flagged ``plan.STOP`` to every robot (they write their counters and
  exit) and ``DONE <json>``: {"t0", "t1", "window_s" (Sense(t0) out to the last Cmd(t1 - 1) in),
  "cmds_in", "cmds_late", "cmds_other_tick", "cmd_waits" (``Inbox.get`` calls), "ticks_late"}.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from coordinator.bench.floor.plan import MARK, STOP, payload, tick_of
from wire.bus import Bus, Inbox
from wire.keys import Keys
from wire.lifecycle import sigterm_as_keyboard_interrupt, watch_parent
from wire.liveliness import LOCKSTEP_COMMAND_WAIT_S

WARMUP_TICKS = 5
PROGRESS_S = 2.0
START_TIMEOUT_S = 300.0


class FloorWorld:
    def __init__(self, bus: Bus, keys: Keys, n: int, sense_bytes: int) -> None:
        self.bus, self.keys, self.n = bus, keys, n
        self.cmd_inbox, self.ctl_inbox = Inbox(), Inbox()
        self._subs = [bus.subscribe(keys.cmd_all(), self.cmd_inbox), bus.subscribe(keys.ctl(), self.ctl_inbox)]
        self._alive: set[str] = set()
        self._subs.append(bus.watch_liveliness(keys.alive_all(), self._on_liveliness, history=True))
        self.sense_keys = [keys.sense(r) for r in range(n)]
        self.sense_bytes = sense_bytes
        self.counts = {"cmds_in": 0, "cmds_late": 0, "cmds_other_tick": 0, "cmd_waits": 0, "ticks_late": 0}

    def _on_liveliness(self, key: str, alive: bool) -> None:  # a bus thread
        (self._alive.add if alive else self._alive.discard)(key)

    def wait_for_robots(self, timeout_s: float) -> bool:
        want = {self.keys.alive(r) for r in range(self.n)}
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if want <= self._alive:
                return True
            time.sleep(0.01)
        return False

    def tick(self, t: int, flag: int = 0) -> None:
        """Sense(t) to every robot, then every Cmd(t) in (or the deadline passed: counted late)."""
        data = payload(t, self.sense_bytes, flag)
        for key in self.sense_keys:
            self.bus.publish(key, data)
        got: set[int] = set()
        deadline = time.monotonic() + LOCKSTEP_COMMAND_WAIT_S
        counts = self.counts
        while True:
            for key, body in self.cmd_inbox.drain():
                self._take(t, key, body, got)
            self.ctl_inbox.drain()
            if len(got) >= self.n:
                return
            now = time.monotonic()
            if now >= deadline:
                counts["cmds_late"] += self.n - len(got)
                counts["ticks_late"] += 1
                return
            counts["cmd_waits"] += 1
            item = self.cmd_inbox.get(timeout_s=min(0.02, deadline - now))
            if item is not None:
                self._take(t, *item, got)

    def _take(self, t: int, key: str, body: bytes, got: set[int]) -> None:
        if tick_of(body)[0] != t:
            self.counts["cmds_other_tick"] += 1
            return
        got.add(int(key[key.rfind("/") + 1:]))
        self.counts["cmds_in"] += 1

    def stop_robots(self, t: int) -> None:
        data = payload(t, self.sense_bytes, STOP)
        for key in self.sense_keys:
            self.bus.publish(key, data)

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


def _say(line: str) -> None:
    print(line, flush=True)


def _pause(t: int) -> None:
    _say(f"PAUSE {t}")
    if not sys.stdin.readline():
        raise KeyboardInterrupt("the bench went away")


def run(world: FloorWorld, seconds: float, warmup_s: float) -> dict:
    """Warm-up, the measured window, the stop (module doc); returns ``DONE``'s fields."""
    t, start = 0, time.monotonic()
    while t < WARMUP_TICKS or time.monotonic() - start < warmup_s:
        world.tick(t)
        t += 1
    _pause(t)
    t0 = t
    before = dict(world.counts)
    start = last = time.monotonic()
    world.tick(t, MARK)
    t += 1
    while (now := time.monotonic()) - start < seconds:
        if now - last >= PROGRESS_S:
            _say(f"TICK {t} {now - start:.1f}")
            last = now
        world.tick(t)
        t += 1
    window_s = time.monotonic() - start
    _pause(t)
    world.stop_robots(t)
    return {"t0": t0, "t1": t, "window_s": round(window_s, 4),
            **{k: world.counts[k] - before[k] for k in world.counts}}


def main(argv=None) -> int:
    from wire.zenoh_bus import add_client_arguments, open_client_or_exit

    p = argparse.ArgumentParser(prog="python -m coordinator.bench.floor.world", description=__doc__.split("\n")[0])
    p.add_argument("--run-id", required=True)
    p.add_argument("--robots", type=int, required=True)
    p.add_argument("--sense-bytes", type=int, required=True)
    p.add_argument("--seconds", type=float, required=True, help="the measured window's wall time")
    p.add_argument("--warmup-s", type=float, default=2.0)
    add_client_arguments(p)
    args = p.parse_args(argv)
    sigterm_as_keyboard_interrupt()
    watch_parent()
    bus = open_client_or_exit(args, "floor-world", lease_ms=3000)  # simworld's lease
    world = FloorWorld(bus, Keys(args.run_id), args.robots, args.sense_bytes)
    code = 0
    try:
        if not world.wait_for_robots(START_TIMEOUT_S):
            _say(f"ERROR only {len(world._alive)} of {args.robots} robots came up")
            code = 1
        else:
            _say(f"UP {args.robots}")
            _say("DONE " + json.dumps(run(world, args.seconds, args.warmup_s)))
    except KeyboardInterrupt:
        code = 1
    finally:
        world.close()
        bus.close()
    return code


if __name__ == "__main__":
    sys.exit(main())

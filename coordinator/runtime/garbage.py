"""The garbage fault (``--fault garbage:all@T+D``): a separate process that publishes malformed
and hostile payloads on every key of a run for D seconds.

It sends everything a receiver can detect without authentication: random bytes, truncated and
non-array msgpack, unknown tags and versions, missing and extra fields, wrong types, NaN and
infinities, out-of-range values, oversize payloads, spoofed senders (a robot's message on another
robot's key), ticks far in the past or future, malformed keys. It never sends a well-formed
message that is valid for the current tick: such a forgery needs authentication to reject.
Nor does it flood bandwidth: zenoh drops samples under congestion (CongestionControl.DROP), and a
lockstep robot that loses a neighbour's beacon to a flood diverges; that is a load test, not
this one. Oversize payloads therefore go out once a second.
"""

from __future__ import annotations

import argparse
import math
import random
import sys
import time

import msgpack

from wire import codec
from wire.bus import Inbox
from wire.keys import Keys
from wire.lifecycle import sigterm_as_keyboard_interrupt, watch_parent
from wire.messages import Beacon, Cmd, Sense, TickEvent


OVERSIZE = b"\x00" * (300 * 1024)  # beyond wire.messages.MAX_PAYLOAD_BYTES


def hostile_payloads(rng: random.Random, tick: int, sender: int, other: int) -> list[bytes]:
    far_past = max(tick - 50, 0) if tick >= 50 else None
    future = tick + 100_000
    good_beacon = codec.encode(Beacon(sender, future, 1.0, 2.0, 0.0, 0, 0, False))
    out = [
        bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 64))),
        good_beacon[: len(good_beacon) // 2],  # truncated
        msgpack.packb({"tag": 1}),  # not an array
        msgpack.packb([999, 1, 1, 2]),  # unknown tag
        msgpack.packb([1, 77, sender, tick]),  # unknown version
        msgpack.packb([1, 1, sender, tick]),  # missing fields
        msgpack.packb([3, 1, sender, tick, 0.0, 1.0, 0, 0, False, -1, -1, 5]),  # extra field
        msgpack.packb([1, 1, sender, tick, "x", 2.0, 0.0, 0, 0, False, -1, -1, -1, 0.0, 0.0, b"", 0]),  # bad type
        msgpack.packb([1, 1, sender, tick, math.nan, 2.0, 0.0, 0, 0, False, -1, -1, -1, 0.0, 0.0, b"", 0]),
        msgpack.packb([3, 1, sender, tick, 0.0, math.inf, 0, 0, False, -1, -1]),
        msgpack.packb([3, 1, sender, tick, 0.0, -3.0, 0, 0, False, -1, -1]),  # negative speed
        msgpack.packb([1, 1, sender, tick, 1e12, 2.0, 0.0, 0, 0, False, -1, -1, -1, 0.0, 0.0, b"", 0]),
        msgpack.packb([1, 1, sender, tick, 1.0, 2.0, 0.0, 0, 0, False, -1, -1, -1, 0.0, 0.0,
                       b"\x93\xff\xff\xff", 0]),  # beacon with malformed gossip
        codec.encode(Beacon(other, tick, 1.0, 2.0, 0.0, 0, 0, False)),  # spoofed sender (key says `sender`)
        codec.encode(Cmd(other, tick, 0.0, 1.0, 0, 0, False, -1, -1)),
        codec.encode(Sense(other, tick, 0.0, 1.0, 1.0, 0.0, (), (), (), True)),
        good_beacon,  # far-future tick
        codec.encode(Cmd(sender, future, 0.0, 1.4, 0, 0, False, -1, -1)),
        codec.encode(Sense(sender, future, 0.0, 1.0, 1.0, 0.0, (), (), (), True)),
        msgpack.packb([4, 1, "explode", 0, {}]),  # control kind outside the fixed set
        msgpack.packb([4, 1, "stop", 0, {"x": [1, 2]}]),  # control with a bad argument type
        msgpack.packb([5, 1, sender, tick, {"rx": -5}]),  # report out of range
    ]
    if far_past is not None:
        out.append(codec.encode(Beacon(sender, far_past, 1.0, 2.0, 0.0, 0, 0, False)))
        out.append(codec.encode(Cmd(sender, far_past, 0.0, 1.0, 0, 0, False, -1, -1)))
        out.append(codec.encode(Sense(sender, far_past, 0.0, 1.0, 1.0, 0.0, (), (), (), True)))
    return out


class GarbageSource:
    """One round of hostile payloads on every key of a run per ``publish_round``: the same
    source for the garbage process (on zenoh, 10 rounds a second) and the in-process runtime
    (on the in-memory bus, a round a tick)."""

    def __init__(self, keys: Keys, robots: int, seed: int = 0, cells: int = 6):
        self.keys, self.robots, self.cells = keys, robots, cells
        self.rng = random.Random(seed)
        self.sent = 0
        self._next_oversize_s = 0.0

    def publish_round(self, bus, tick: int, now_s: float) -> None:
        """``tick``: the run's latest tick (for stale and future ticks); ``now_s``: a clock in
        seconds, for the one-a-second oversize payload."""
        keys, rng = self.keys, self.rng
        targets: list[str] = []
        for rid in range(self.robots):
            other = (rid + 1) % max(self.robots, 2)
            payloads = hostile_payloads(rng, tick, rid, other)
            targets = [keys.sense(rid), keys.cmd(rid), keys.report(rid), keys.ctl(), keys.tick()]
            targets += [keys.pose(rng.randrange(-1, self.cells), rng.randrange(-1, self.cells), rid)
                        for _ in range(3)]
            targets += [f"{keys.root}/pose/x/0/{rid}", f"{keys.root}/cmd/0{rid}", f"{keys.root}/bogus"]
            for key in targets:
                bus.publish(key, rng.choice(payloads))
                self.sent += 1
        if now_s >= self._next_oversize_s and targets:  # oversize payloads: one a second, rotating
            bus.publish(rng.choice(targets), OVERSIZE)  # keys, so this tests the size check
            self.sent += 1                              # and is not a bandwidth flood
            self._next_oversize_s = now_s + 1.0


def run_garbage(args, rate_hz: float = 10.0, seed: int = 0) -> int:
    from wire.zenoh_bus import open_client_or_exit

    keys = Keys(args.run_id)
    source = GarbageSource(keys, args.robots, seed)
    duration_s = args.duration_s
    with open_client_or_exit(args, "garbage") as bus:
        ticks = Inbox()
        sub = bus.subscribe(keys.tick(), ticks)
        tick = 0
        end = time.monotonic() + duration_s
        try:
            while time.monotonic() < end:
                for _key, payload in ticks.drain():
                    try:
                        tick = max(tick, codec.decode(payload, expect=TickEvent).tick)
                    except codec.WireError:
                        pass
                source.publish_round(bus, tick, time.monotonic())
                time.sleep(1.0 / rate_hz)
        except KeyboardInterrupt:
            pass
        finally:
            sub.undeclare()
    print(f"garbage sent {source.sent} payloads", flush=True)
    return 0


def main(argv=None) -> int:
    from wire.zenoh_bus import add_client_arguments

    p = argparse.ArgumentParser(prog="python -m coordinator.runtime.garbage")
    add_client_arguments(p)
    p.add_argument("--run-id", required=True)
    p.add_argument("--duration-s", type=float, required=True)
    p.add_argument("--robots", type=int, required=True)
    args = p.parse_args(argv)
    sigterm_as_keyboard_interrupt()
    watch_parent()
    return run_garbage(args)


if __name__ == "__main__":
    sys.exit(main())

"""How many robots may be starting at once: the start-up window of ``Swarm.start_robots``.

A robot is *starting* from the moment it is asked for until its liveliness token is up (its
session opened, its config fetched, its subscriptions declared: ``agent.process``); that costs a
robot ~30-70 ms of CPU and the router a share. Started all at once, a few hundred robots queue on
2 cores behind each other and the sessions that must not starve (simworld's, the coordinator's:
``coordinator_lost`` ended a 200-robot run before tick 0 so); started one by one, each waiting for
the last, the start-up is one robot's latency N times over. The window keeps up to ``size``
robots starting: the next is asked for as soon as one of them is up, so the machine is kept busy
with a bounded crowd and nobody waits on a timer.

The coordinator watches the run's liveliness tokens into ``on_liveliness`` (a bus thread);
``wait_room`` blocks the starting loop until there is room, at most ``timeout_s`` (a robot that
died starting never shows up: the window is a throttle, not a promise).
"""

from __future__ import annotations

import os
import threading

from wire.keys import Keys

# robots starting at once: enough to keep every core busy through a robot's round trips to the
# router (session, config query: a robot is ~20 ms of CPU but ~0.4 s from fork to token on a
# loaded 2-core machine, and a window of 8 started only ~20 robots a second), few enough that
# the coordinator's and simworld's sessions always get a core within their lease
START_WINDOW = int(os.environ.get("SHOAL_START_WINDOW", "0")) or 8 * (os.cpu_count() or 1)
ROOM_WAIT_S = 5.0


class StartWindow:
    def __init__(self, keys: Keys, size: int = START_WINDOW) -> None:
        if size < 1:
            raise ValueError(f"a start window holds at least one robot, not {size}")
        self.keys, self.size = keys, size
        self._cond = threading.Condition()
        self._asked: set[int] = set()
        self._up: set[int] = set()  # robots whose token has been seen (once is enough)

    def on_liveliness(self, key: str, alive: bool) -> None:  # a bus thread
        if not alive:
            return
        try:
            rid = self.keys.robot_of(key)
        except ValueError:
            return  # simworld's or the coordinator's token
        with self._cond:
            self._up.add(rid)
            self._cond.notify_all()

    def _starting_locked(self) -> int:
        return len(self._asked - self._up)

    def starting(self) -> int:
        """Robots asked for whose token has not been seen yet."""
        with self._cond:
            return self._starting_locked()

    def wait_room(self, timeout_s: float = ROOM_WAIT_S) -> bool:
        """Block until fewer than ``size`` robots are starting; False if ``timeout_s`` passed first."""
        with self._cond:
            return self._cond.wait_for(lambda: self._starting_locked() < self.size, timeout_s)

    def asked(self, robot_id: int) -> None:
        """Robot ``robot_id`` has been asked for (forked or spawned)."""
        with self._cond:
            self._asked.add(robot_id)

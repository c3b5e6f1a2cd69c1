"""The coordinator's side of the robots that run on other hosts (``--remote-robots``).

``RemoteRobots`` watches the run's liveliness tokens (``Keys.alive``): a remote robot has joined
once its token was seen (``missing`` names those that have not; ``timed_out`` is true once
``join_timeout_s`` passed with some missing, and the run then fails naming them). It is also the
``SignalActuator``'s hand for those robots (``coordinator.runtime.processes``): a kill or pause
fault becomes a ``wire.messages.Signal`` on ``Keys.signal(robot)``, which the agents launcher on
the robot's host (``coordinator.runtime.agents``) carries out with the same OS signal a local
robot gets. A remote robot counts as running while its token is up, or while it is paused by a
fault (a stopped process's lease runs out, yet it is there to resume), and never after a kill.
"""

from __future__ import annotations

import threading
import time
from typing import Iterable

from wire import codec
from wire.bus import Bus
from wire.keys import Keys, MalformedKey
from wire.messages import Signal


class RemoteRobots:
    def __init__(self, bus: Bus, keys: Keys, robot_ids: Iterable[int], join_timeout_s: float):
        self.bus, self.keys = bus, keys
        self.ids = frozenset(robot_ids)
        self.join_timeout_s = float(join_timeout_s)
        self.started = time.monotonic()
        self._lock = threading.Lock()
        self._alive: set[int] = set()
        self._seen: set[int] = set()
        self._paused: set[int] = set()
        self._killed: set[int] = set()
        self._sub = bus.watch_liveliness(keys.alive_all(), self._on_token, history=True)

    def _on_token(self, key: str, alive: bool) -> None:  # a bus thread
        try:
            rid = self.keys.robot_of(key)
        except MalformedKey:
            return  # simworld's, the coordinator's
        if rid not in self.ids:
            return
        with self._lock:
            if alive:
                self._alive.add(rid)
                self._seen.add(rid)
            else:
                self._alive.discard(rid)

    def missing(self) -> list[int]:
        """The remote robots whose token was never seen."""
        with self._lock:
            return sorted(self.ids - self._seen)

    def timed_out(self) -> bool:
        return bool(self.missing()) and time.monotonic() - self.started > self.join_timeout_s

    # -- the actuator's hand -------------------------------------------------------------------
    def running(self, robot: int) -> bool:
        with self._lock:
            return robot not in self._killed and (robot in self._alive or robot in self._paused)

    def _send(self, robot: int, signal: str, tick: int = 0) -> None:
        self.bus.publish(self.keys.signal(robot), codec.encode(Signal(robot=robot, tick=tick, signal=signal)))

    def kill(self, robot: int) -> None:
        with self._lock:
            self._killed.add(robot)
        self._send(robot, "kill")

    def pause(self, robot: int) -> None:
        with self._lock:
            self._paused.add(robot)
        self._send(robot, "pause")

    def resume(self, robot: int) -> None:
        with self._lock:
            self._paused.discard(robot)
        self._send(robot, "resume")

    def close(self) -> None:
        self._sub.undeclare()

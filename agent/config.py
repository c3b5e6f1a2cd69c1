"""What a robot is told before its first tick: its ``RobotConfig``.

A robot knows no world file. The coordinator builds one ``RobotConfig`` per robot from the
scenario and serves it on a zenoh queryable (``Keys.config(robot)``, msgpack), so a robot
process needs nothing but its router's endpoint, the run id, its id and its credentials (or
reads it as JSON from standard input or a file, for a robot started by hand). Everything in it is plain data, so
``as_dict``/``from_dict`` round-trip it through JSON or msgpack exactly.

- ``start_xy_m``: where the robot stands at tick 0, so it can subscribe to the pose cells around
  it before the run starts (in the field: its own localisation at boot).
- The targets are not here: every ``Sense`` carries the targets the robot knows at that tick.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import msgpack

from agent.core.params import BrainParams
from wire.physics import Physics

METHODS = ("shoal", "fira")
CLOCKS = ("lockstep", "realtime")


class ConfigError(ValueError):
    """A malformed ``RobotConfig`` mapping: the message names the key and what was expected."""


@dataclass(frozen=True)
class RobotConfig:
    robot_id: int
    method: str  # "shoal" (the paper) or "fira" (the baseline)
    clock: str  # "lockstep" or "realtime"
    run_seed: int  # the robot's generator is SeedSequence(run_seed, spawn_key=(robot_id,))
    dt_s: float  # control tick
    world_size_m: tuple[int, int]  # (W, H): positions live in [0, W-1] x [0, H-1]
    start_xy_m: tuple[float, float]
    physics: Physics
    brain: BrainParams

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ConfigError(f"method: expected one of {', '.join(METHODS)}, got {self.method!r}")
        if self.clock not in CLOCKS:
            raise ConfigError(f"clock: expected one of {', '.join(CLOCKS)}, got {self.clock!r}")
        if not self.dt_s > 0:
            raise ConfigError(f"dt_s: expected a number > 0, got {self.dt_s!r}")

    def to_bytes(self) -> bytes:
        """The config as msgpack (what the coordinator's queryable answers)."""
        return msgpack.packb(self.as_dict(), use_bin_type=True)

    @classmethod
    def from_bytes(cls, payload: bytes) -> "RobotConfig":
        try:
            data = msgpack.unpackb(payload, raw=False, use_list=True)
        except Exception as exc:
            raise ConfigError(f"not msgpack: {type(exc).__name__}: {exc}") from None
        return cls.from_dict(data)

    def as_dict(self) -> dict[str, Any]:
        return {"robot_id": self.robot_id, "method": self.method, "clock": self.clock,
                "run_seed": self.run_seed, "dt_s": self.dt_s, "world_size_m": list(self.world_size_m),
                "start_xy_m": list(self.start_xy_m), "physics": self.physics.as_dict(),
                "brain": self.brain.as_dict()}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "RobotConfig":
        """Strict: every key required, no unknown key, values of the right type."""
        keys = {"robot_id", "method", "clock", "run_seed", "dt_s", "world_size_m", "start_xy_m",
                "physics", "brain"}
        if not isinstance(data, Mapping):
            raise ConfigError(f"expected a mapping, got {type(data).__name__}")
        missing, unknown = keys - set(data), set(data) - keys
        if missing or unknown:
            raise ConfigError(f"keys: missing {sorted(missing)}, unknown {sorted(unknown)}")

        def integer(key: str) -> int:
            v = data[key]
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ConfigError(f"{key}: expected a non-negative integer, got {v!r}")
            return v

        def pair(key: str, typ: type) -> tuple:
            v = data[key]
            ok = isinstance(v, (list, tuple)) and len(v) == 2 and all(
                isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
            if not ok or (typ is int and not all(isinstance(x, int) for x in v)):
                raise ConfigError(f"{key}: expected two {typ.__name__}s, got {v!r}")
            return tuple(typ(x) for x in v)

        dt = data["dt_s"]
        if isinstance(dt, bool) or not isinstance(dt, (int, float)):
            raise ConfigError(f"dt_s: expected a number, got {dt!r}")
        try:
            physics = Physics.from_dict(data["physics"])
            brain = BrainParams.from_dict(data["brain"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"physics/brain: {exc}") from None
        return cls(integer("robot_id"), str(data["method"]), str(data["clock"]), integer("run_seed"),
                   float(dt), pair("world_size_m", int), pair("start_xy_m", float), physics, brain)

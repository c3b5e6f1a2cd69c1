"""Scenario files: strict TOML in, a frozen ``Scenario`` out.

A malformed file fails at load time with ``ScenarioError`` naming the file, the key and what
was expected. Built-in scenarios live in ``simworld/scenarios/<name>.toml``.

Format (all lengths in metres, 1 m grid cells; rectangles are inclusive cell bounds)::

    name = "paper-4.2"
    seed = 7
    [world]
    size_m = [70, 70]
    dt_s = 0.1               # control tick
    max_time_s = 300         # the run ends unforaged after this
    [robots]
    positions = [[29, 25], [26, 16]]   # or: count = 9 and region = [x0, y0, x1, y1]
    [[targets]]
    position = [11, 41]
    phase = 0                # optional; phase k+1 begins when every target of phase k is foraged
    delay_s = 0.0            # optional: seconds after its phase begins
    [[obstacles]]
    rect = [20, 30, 50, 31]  # or disc = [xo, yo, lambda_o] (eq. 3)
    phase = 0
    [params]                 # optional overrides by name: the world's physics (wire.physics,
                             # e.g. comm_radius_m) and the robots' brain (agent.core.params, e.g. mu)

Beyond types and shapes the loader checks that the start is a state the world can run from: every
robot inside the world, off every phase-0 obstacle and at least ``robot_collision_m`` from every
other robot; every target inside the world, off every obstacle of its phase and of the phases
before it and, when visible at start (phase 0, no delay), farther than ``capture_radius_m`` from
every robot; ``count`` placement fails at once when the region cannot hold the robots.
Parameter values must lie in the ranges declared beside their defaults (``wire.strict_config``).

simworld knows the physics names; brain names are checked by whoever builds the robots' configs,
through ``load_scenario(..., brain_check=...)`` (the coordinator passes
``BrainParams.with_overrides``), so a misspelt name still fails at load time with the file.
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np

from simworld.placement import NoRoom, place_robots, start_problem
from wire.messages import MAX_TARGETS
from wire.physics import Physics
from wire.strict_config import ParamError, ParamTypeError


class ScenarioError(ValueError):
    """A scenario file is malformed: the message names the file, the key and the expectation."""


@dataclass(frozen=True)
class TargetSpec:
    target_id: int
    x_m: float
    y_m: float
    phase: int = 0
    delay_s: float = 0.0


@dataclass(frozen=True)
class ObstacleSpec:
    """A rectangle of cells ``rect=(x0, y0, x1, y1)`` inclusive, or a disc of eq. 3
    ``disc=(xo, yo, lambda_o)``: the cells whose centre has Gamma <= 1."""

    rect: Optional[tuple[int, int, int, int]] = None
    disc: Optional[tuple[float, float, float]] = None
    phase: int = 0

    def cells(self, width: int, height: int) -> np.ndarray:
        """Bool mask (width, height) indexed [x, y] of the cells this obstacle covers."""
        mask = np.zeros((width, height), dtype=bool)
        if self.rect is not None:
            x0, y0, x1, y1 = self.rect
            mask[max(x0, 0) : min(x1, width - 1) + 1, max(y0, 0) : min(y1, height - 1) + 1] = True
        else:
            xo, yo, lam = self.disc  # type: ignore[misc]
            xs, ys = np.meshgrid(np.arange(width), np.arange(height), indexing="ij")
            mask |= ((xs - xo) ** 2 + (ys - yo) ** 2) / lam <= 1.0
        return mask


@dataclass(frozen=True)
class Scenario:
    name: str
    seed: int
    width_m: int
    height_m: int
    dt_s: float
    max_time_s: float
    robots: tuple[tuple[float, float], ...]  # start positions; robot id = index
    targets: tuple[TargetSpec, ...]
    obstacles: tuple[ObstacleSpec, ...]
    params_overrides: dict[str, Any] = field(default_factory=dict)
    source: str = "<memory>"

    @property
    def max_ticks(self) -> int:
        return int(round(self.max_time_s / self.dt_s))

    @property
    def phases(self) -> int:
        return 1 + max([t.phase for t in self.targets] + [o.phase for o in self.obstacles])

    def physics(self) -> Physics:
        """The world's physics: defaults with the scenario's physics overrides."""
        return Physics().with_overrides(self.physics_overrides)

    @property
    def physics_overrides(self) -> dict[str, Any]:
        return {k: v for k, v in self.params_overrides.items() if k in Physics.names()}

    @property
    def brain_overrides(self) -> dict[str, Any]:
        """The ``[params]`` that are not physics: the robots' brain parameters, by name."""
        return {k: v for k, v in self.params_overrides.items() if k not in Physics.names()}

    def obstacle_mask(self, phase_at_most: int) -> np.ndarray:
        """Cells that are obstacles once every phase <= ``phase_at_most`` has begun."""
        mask = np.zeros((self.width_m, self.height_m), dtype=bool)
        for obstacle in self.obstacles:
            if obstacle.phase <= phase_at_most:
                mask |= obstacle.cells(self.width_m, self.height_m)
        return mask

    def to_toml(self) -> str:
        """The scenario as run, in the file format (robots always as explicit positions)."""
        lines = [f'name = "{self.name}"', f"seed = {self.seed}", "[world]",
                 f"size_m = [{self.width_m}, {self.height_m}]", f"dt_s = {self.dt_s!r}",
                 f"max_time_s = {self.max_time_s!r}", "[robots]",
                 "positions = [" + ", ".join(f"[{x!r}, {y!r}]" for x, y in self.robots) + "]"]
        for t in self.targets:
            lines += ["[[targets]]", f"position = [{t.x_m!r}, {t.y_m!r}]", f"phase = {t.phase}",
                      f"delay_s = {t.delay_s!r}"]
        for o in self.obstacles:
            lines.append("[[obstacles]]")
            if o.rect is not None:
                lines.append("rect = [" + ", ".join(str(v) for v in o.rect) + "]")
            else:
                lines.append("disc = [" + ", ".join(repr(v) for v in o.disc) + "]")  # type: ignore[union-attr]
            lines.append(f"phase = {o.phase}")
        if self.params_overrides:
            lines.append("[params]")
            for k, v in sorted(self.params_overrides.items()):
                if isinstance(v, str):
                    lines.append(f'{k} = "{v}"')
                elif isinstance(v, bool):
                    lines.append(f"{k} = {str(v).lower()}")
                else:
                    lines.append(f"{k} = {v!r}")
        return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------------------------
# strict loading


class _Reader:
    def __init__(self, source: str):
        self.source = source

    def fail(self, key: str, expected: str, got: Any = None) -> ScenarioError:
        got_s = "" if got is None else f", got {got!r}"
        return ScenarioError(f"{self.source}: key '{key}': expected {expected}{got_s}")

    def table(self, data: dict, key: str, allowed: set[str], required: set[str]) -> None:
        for k in data:
            if k not in allowed:
                raise ScenarioError(
                    f"{self.source}: unknown key '{key + '.' if key else ''}{k}'; expected one of "
                    + ", ".join(sorted(allowed)))
        for k in required:
            if k not in data:
                raise self.fail(f"{key + '.' if key else ''}{k}", "a value (it is required)")

    def number(self, value: Any, key: str, lo: float = -math.inf, hi: float = math.inf,
               lo_open: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise self.fail(key, "a finite number", value)
        if value < lo or value > hi or (lo_open and value == lo):
            bound = f"{'>' if lo_open else '>='} {lo}" + (f" and <= {hi}" if hi != math.inf else "")
            raise self.fail(key, f"a number {bound}", value)
        return float(value)

    def integer(self, value: Any, key: str, lo: int = -(2**62), hi: int = 2**62) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, "an integer", value)
        if value < lo or value > hi:
            raise self.fail(key, f"an integer in [{lo}, {hi}]", value)
        return value

    def vector(self, value: Any, key: str, n: int, integer: bool = False) -> list:
        kind = "integers" if integer else "numbers"
        if not isinstance(value, list) or len(value) != n:
            raise self.fail(key, f"a list of {n} {kind}", value)
        return [self.integer(v, key) if integer else self.number(v, key) for v in value]


BrainCheck = Callable[[dict], Any]  # raises KeyError(name) / TypeError / ValueError on a bad override


def load_scenario_text(text: str, source: str = "<memory>", brain_check: Optional[BrainCheck] = None) -> Scenario:
    r = _Reader(source)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    r.table(data, "", {"name", "seed", "world", "robots", "targets", "obstacles", "params"},
            {"name", "world", "robots", "targets"})
    name = data["name"]
    if not isinstance(name, str) or not name or not all(c.isalnum() or c in "-_." for c in name):
        raise r.fail("name", "a non-empty string of letters, digits, '-', '_' or '.'", name)
    seed = r.integer(data.get("seed", 0), "seed", 0)

    world = data["world"]
    if not isinstance(world, dict):
        raise r.fail("world", "a table")
    r.table(world, "world", {"size_m", "dt_s", "max_time_s"}, {"size_m"})
    width, height = r.vector(world["size_m"], "world.size_m", 2, integer=True)
    if width < 3 or height < 3 or width > 4096 or height > 4096:
        raise r.fail("world.size_m", "two integers in [3, 4096]", world["size_m"])
    dt_s = r.number(world.get("dt_s", 0.1), "world.dt_s", 0.0, 10.0, lo_open=True)
    max_time_s = r.number(world.get("max_time_s", 300.0), "world.max_time_s", 0.0, 1e6, lo_open=True)

    obstacles = []
    raw_obstacles = data.get("obstacles", [])
    if not isinstance(raw_obstacles, list):
        raise r.fail("obstacles", "an array of tables [[obstacles]]")
    for i, raw in enumerate(raw_obstacles):
        key = f"obstacles[{i}]"
        if not isinstance(raw, dict):
            raise r.fail(key, "a table")
        r.table(raw, key, {"rect", "disc", "phase"}, set())
        phase = r.integer(raw.get("phase", 0), f"{key}.phase", 0, 1000)
        if ("rect" in raw) == ("disc" in raw):
            raise r.fail(key, "exactly one of 'rect' or 'disc'")
        if "rect" in raw:
            x0, y0, x1, y1 = r.vector(raw["rect"], f"{key}.rect", 4, integer=True)
            if x1 < x0 or y1 < y0:
                raise r.fail(f"{key}.rect", "[x0, y0, x1, y1] with x0 <= x1 and y0 <= y1", raw["rect"])
            obstacles.append(ObstacleSpec(rect=(x0, y0, x1, y1), phase=phase))
        else:
            xo, yo, lam = r.vector(raw["disc"], f"{key}.disc", 3)
            if lam <= 0:
                raise r.fail(f"{key}.disc", "[xo, yo, lambda_o] with lambda_o > 0", raw["disc"])
            obstacles.append(ObstacleSpec(disc=(xo, yo, lam), phase=phase))

    targets = []
    raw_targets = data["targets"]
    if not isinstance(raw_targets, list) or not raw_targets:
        raise r.fail("targets", "a non-empty array of tables [[targets]]")
    if len(raw_targets) > MAX_TARGETS:  # one gossip heartbeat per pilot rides on every beacon
        raise r.fail("targets", f"at most {MAX_TARGETS} targets", f"{len(raw_targets)} targets")
    for i, raw in enumerate(raw_targets):
        key = f"targets[{i}]"
        if not isinstance(raw, dict):
            raise r.fail(key, "a table")
        r.table(raw, key, {"position", "phase", "delay_s"}, {"position"})
        x, y = r.vector(raw["position"], f"{key}.position", 2)
        if not (0 <= x <= width - 1 and 0 <= y <= height - 1):
            raise r.fail(f"{key}.position", f"a point inside the world [0, {width - 1}] x [0, {height - 1}]", raw["position"])
        targets.append(TargetSpec(i, x, y, r.integer(raw.get("phase", 0), f"{key}.phase", 0, 1000),
                                  r.number(raw.get("delay_s", 0.0), f"{key}.delay_s", 0.0, 1e6)))
    phases_with_targets = {t.phase for t in targets}
    for p in range(max(phases_with_targets) + 1):
        if p not in phases_with_targets:
            raise r.fail("targets", f"at least one target in every phase 0..{max(phases_with_targets)} (phase {p} has none)")

    overrides = data.get("params", {})
    if not isinstance(overrides, dict):
        raise r.fail("params", "a table of parameter overrides")
    physics_part = {k: v for k, v in overrides.items() if k in Physics.names()}
    brain_part = {k: v for k, v in overrides.items() if k not in Physics.names()}
    try:
        physics = Physics().with_overrides(physics_part)
        if brain_check is not None:
            brain_check(brain_part)
    except KeyError as exc:
        raise ScenarioError(f"{source}: unknown key 'params.{exc.args[0]}'; expected a physics name "
                            f"({', '.join(sorted(Physics.names()))}) or a brain parameter name of "
                            "agent.core.params (e.g. A, mu, patch_radius_cells)") from None
    except (ParamError, ParamTypeError) as exc:
        got = f", got {exc.got!r}" if isinstance(exc, ParamError) else f", got {exc.got}"
        raise ScenarioError(f"{source}: key 'params.{exc.name}': expected {exc.expected}{got}") from None
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f"{source}: key 'params': {exc}") from None

    robots_raw = data["robots"]
    if not isinstance(robots_raw, dict):
        raise r.fail("robots", "a table")
    r.table(robots_raw, "robots", {"positions", "count", "region"}, set())
    base = Scenario(name, seed, width, height, dt_s, max_time_s, (), tuple(targets), tuple(obstacles))
    phase0_mask = base.obstacle_mask(0)
    if "positions" in robots_raw:
        if "count" in robots_raw or "region" in robots_raw:
            raise r.fail("robots", "either 'positions' or 'count' with 'region', not both")
        pts = robots_raw["positions"]
        if not isinstance(pts, list) or not pts:
            raise r.fail("robots.positions", "a non-empty list of [x, y] points", pts)
        robots = [tuple(r.vector(p, f"robots.positions[{i}]", 2)) for i, p in enumerate(pts)]
        for i, (x, y) in enumerate(robots):
            if not (0 <= x <= width - 1 and 0 <= y <= height - 1):
                raise r.fail(f"robots.positions[{i}]", "a point inside the world", [x, y])
            if phase0_mask[int(round(x)), int(round(y))]:
                raise r.fail(f"robots.positions[{i}]", "a point outside every phase-0 obstacle", [x, y])
    else:
        if "count" not in robots_raw or "region" not in robots_raw:
            raise r.fail("robots", "'positions', or both 'count' and 'region'")
        count = r.integer(robots_raw["count"], "robots.count", 1, 10000)
        x0, y0, x1, y1 = r.vector(robots_raw["region"], "robots.region", 4)
        if not (0 <= x0 < x1 <= width - 1 and 0 <= y0 < y1 <= height - 1):
            raise r.fail("robots.region", "[x0, y0, x1, y1] inside the world with x0 < x1, y0 < y1", robots_raw["region"])
        gap = max(1.0, physics.robot_collision_m)
        try:
            robots = place_robots(np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(0x5C,))),
                                  count, (x0, y0, x1, y1), phase0_mask, min_gap_m=gap,
                                  keep_out=[(t.x_m, t.y_m, physics.capture_radius_m) for t in targets
                                            if t.phase == 0 and t.delay_s == 0])
        except NoRoom as exc:
            raise r.fail("robots.region", f"room for {count} robots {gap:g} m apart on free cells; {exc}") from None
    robots_key = "robots.positions" if "positions" in robots_raw else "robots.region"
    problem = start_problem(robots, robots_key, targets, base.obstacle_mask, physics)
    if problem is not None:
        raise r.fail(*problem)

    return Scenario(name, seed, width, height, dt_s, max_time_s, tuple(robots), tuple(targets),
                    tuple(obstacles), dict(overrides), source)


def builtin_names() -> list[str]:
    folder = resources.files("simworld") / "scenarios"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def is_path_spelling(name_or_path: str | Path) -> bool:
    """Whether a scenario argument means a file: a ``Path``, or a name with a ``/`` (``./x``) or
    ending in ``.toml``. Anything else is a built-in's name."""
    if isinstance(name_or_path, Path):
        return True
    text = str(name_or_path)
    return "/" in text or os.sep in text or text.endswith(".toml")


def read_scenario_file(path: Path) -> str:
    """The text of a scenario file; ``ScenarioError`` naming the file for a missing, unreadable,
    non-UTF-8 file or a directory."""
    if path.is_dir():
        raise ScenarioError(f"{path}: is a directory, not a scenario file")
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such scenario file") from None
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read the scenario file: {exc.strerror or exc}") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise ScenarioError(f"{path}: not UTF-8 text (byte {exc.start}, line {line}); a scenario "
                            "file is TOML, which is UTF-8") from None


def load_scenario(name_or_path: str | Path, brain_check: Optional[BrainCheck] = None,
                  on_clash: Optional[Callable[[str], Any]] = None) -> Scenario:
    """A built-in scenario by name (``shoal scenarios`` lists them) or a TOML file by path.

    A ``Path``, or a string with a ``/`` or ending in ``.toml``, is a file (``./paper-4.1`` is the
    file of that name); a bare name is a built-in, even when a file of that name exists in the
    current directory: then ``on_clash(message)`` is told (the CLI prints it). A bare name that
    is no built-in is an error that suggests ``./NAME`` when such a file exists.
    ``brain_check(brain_overrides)`` validates the brain parameters (module docstring)."""
    if is_path_spelling(name_or_path):
        path = Path(name_or_path)
        return load_scenario_text(read_scenario_file(path), str(path), brain_check)
    name = str(name_or_path)
    names = builtin_names()
    local = Path(name)
    if name not in names:
        hint = f"; for the file in this directory write ./{name}" if local.exists() else ""
        raise ScenarioError(f"{name}: not a built-in scenario ({', '.join(names)}){hint}")
    if on_clash is not None and local.exists():
        on_clash(f"'{name}' is the built-in scenario; ./{name} in this directory is not used "
                 f"(write ./{name} to run the file)")
    res = resources.files("simworld") / "scenarios" / f"{name}.toml"
    return load_scenario_text(res.read_text(encoding="utf-8"), f"builtin:{name}", brain_check)

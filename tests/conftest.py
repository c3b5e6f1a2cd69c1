"""Builders for tests: messages by keyword with defaults, and scenarios from a few facts.

``sense(...)``, ``beacon(...)`` and ``target(...)`` build the wire messages the core takes
(``wire.messages.Sense``, ``Beacon``, ``Target``); ``xy=(x, y)`` stands for ``x_m``, ``y_m``.
``make_scenario(...)`` writes a scenario file's text and loads it through the strict loader, so
a test scenario is exactly what a user's file would give.
"""

from __future__ import annotations

from typing import Any, Iterable, Optional, Sequence

from simworld.scenario import Scenario, load_scenario_text
from wire.messages import Beacon, Body, Sense, Target


def target(id: int, x_m: float, y_m: float, open: bool = True) -> Target:
    return Target(id=id, x_m=float(x_m), y_m=float(y_m), open=open)


def targets_of(points: Iterable[Sequence[float]]) -> tuple[Target, ...]:
    """Open targets with ids 0.. at ``points``."""
    return tuple(target(i, x, y) for i, (x, y) in enumerate(points))


def sense(*, robot: int = 0, tick: int = 0, xy: Optional[Sequence[float]] = None, x_m: float = 0.0,
          y_m: float = 0.0, heading_rad: float = 0.0, obstacle_cells: Sequence[int] = (),
          targets: Sequence[Target] = (), in_range: Sequence[int] = (), dt_s: float = 0.1,
          bodies: Sequence[Body] = ()) -> Sense:
    if xy is not None:
        x_m, y_m = xy
    return Sense(robot=robot, tick=tick, time_s=tick * dt_s, x_m=float(x_m), y_m=float(y_m),
                 heading_rad=heading_rad, obstacle_cells=tuple(obstacle_cells), targets=tuple(targets),
                 in_range=tuple(in_range), alive=True, bodies=tuple(bodies))


def beacon(*, sender: int, tick: int, xy: Optional[Sequence[float]] = None, x_m: float = 0.0,
           y_m: float = 0.0, heading_rad: float = 0.0, epoch: int = -1, group: int = -1,
           is_pilot: bool = False, gossip: bytes = b"", **pilot: Any) -> Beacon:
    """``pilot``: the relayed sighting fields (``pilot_id``, ``pilot_epoch``, ``pilot_tick``,
    ``pilot_x_m``, ``pilot_y_m``)."""
    if xy is not None:
        x_m, y_m = xy
    return Beacon(sender=sender, tick=tick, x_m=float(x_m), y_m=float(y_m), heading_rad=heading_rad,
                  epoch=epoch, group=group, is_pilot=is_pilot, gossip=gossip, **pilot)


def scenario_text(*, robots: Sequence[Sequence[float]], targets: Sequence[Sequence[float]],
                  rects: Sequence[Sequence[int]] = (), size_m: Sequence[int] = (70, 70), seed: int = 0,
                  name: str = "test", max_time_s: float = 300.0, params: Optional[dict] = None) -> str:
    """A scenario file's text: ``robots`` and ``targets`` as points, ``rects`` as bar obstacles
    ``[x0, y0, x1, y1]``, ``params`` as ``[params]`` overrides."""
    lines = [f'name = "{name}"', f"seed = {seed}", "[world]", f"size_m = [{size_m[0]}, {size_m[1]}]",
             f"max_time_s = {max_time_s!r}", "[robots]",
             "positions = [" + ", ".join(f"[{float(x)!r}, {float(y)!r}]" for x, y in robots) + "]"]
    for x, y in targets:
        lines += ["[[targets]]", f"position = [{float(x)!r}, {float(y)!r}]"]
    for r in rects:
        lines += ["[[obstacles]]", "rect = [" + ", ".join(str(int(v)) for v in r) + "]"]
    if params:
        lines.append("[params]")
        lines += [f"{k} = {v!r}" if not isinstance(v, bool) else f"{k} = {str(v).lower()}"
                  for k, v in params.items()]
    return "\n".join(lines) + "\n"


def make_scenario(**kw: Any) -> Scenario:
    """``scenario_text(**kw)`` loaded strictly."""
    return load_scenario_text(scenario_text(**kw), f"<test {kw.get('name', 'test')}>")

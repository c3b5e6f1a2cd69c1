"""What the coordinator hands each process of a run: robot configs and simworld's header.

The coordinator is the one place that knows both the world (``simworld.scenario``) and the
robots' minds (``agent.core.params``): it loads a scenario with the brain parameters checked,
builds every robot's ``RobotConfig`` from it, and tells simworld which brain parameters to
record in the tick-log header.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from agent.config import RobotConfig
from agent.core.params import BrainParams
from simworld.scenario import Scenario, load_scenario
from wire.physics import Physics


def check_brain_overrides(overrides: dict) -> None:
    BrainParams().with_overrides(overrides)


def load_run_scenario(name_or_path: str | Path) -> Scenario:
    """A scenario whose every ``[params]`` name (physics and brain) is checked at load time."""
    return load_scenario(name_or_path, brain_check=check_brain_overrides)


def brain_params(scenario: Scenario) -> BrainParams:
    return BrainParams().with_overrides(scenario.brain_overrides)


def robot_configs(scenario: Scenario, method: str, clock: str) -> dict[int, RobotConfig]:
    """robot id -> its ``RobotConfig`` (ids are the scenario's robot indices)."""
    physics, brain = scenario.physics(), brain_params(scenario)
    return {rid: RobotConfig(robot_id=rid, method=method, clock=clock, run_seed=scenario.seed,
                             dt_s=scenario.dt_s, world_size_m=(scenario.width_m, scenario.height_m),
                             start_xy_m=(float(x), float(y)), physics=physics, brain=brain)
            for rid, (x, y) in enumerate(scenario.robots)}


def header_fields(scenario: Scenario, method: str, runtime: str, clock: str) -> dict[str, Any]:
    """The tick-log header fields the coordinator contributes (simworld adds the world's)."""
    return {"method": method, "runtime": runtime, "clock": clock, "brain": brain_params(scenario).as_dict()}


def params_from_header(header: dict) -> tuple[Physics, BrainParams]:
    """The physics and brain parameters a run used, from its tick-log header; names this
    version does not know are ignored so an older log still loads."""
    import dataclasses

    raw_physics = header.get("physics") or {}
    physics = Physics.from_dict({k: v for k, v in raw_physics.items() if k in Physics.names()})
    raw_brain = header.get("brain") or {}
    groups = {}
    for f in dataclasses.fields(BrainParams):
        cls = f.default_factory  # type: ignore[misc]
        known = {g.name for g in dataclasses.fields(cls)}
        groups[f.name] = cls(**{k: v for k, v in (raw_brain.get(f.name) or {}).items() if k in known})
    return physics, BrainParams(**groups)

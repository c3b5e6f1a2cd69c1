"""What the coordinator hands each process of a run: robot configs and simworld's header.

The coordinator is the one place that knows both the world (``simworld.scenario``) and the
robots' minds (``agent.core.params``): it loads a scenario with the brain parameters checked,
builds every robot's ``RobotConfig`` from it, and tells simworld which brain parameters to
record in the tick-log header.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Optional, Sequence

from agent.config import RobotConfig
from agent.core.params import BrainParams
from simworld.scenario import Scenario, ScenarioError, load_scenario
from wire.physics import Physics


def check_brain_overrides(overrides: dict) -> None:
    BrainParams().with_overrides(overrides)


# The processes runtime starts one OS process per robot (~50 MB and ~6 ms of CPU per tick each,
# README "Scale"): 100 robots already fill the 2-core development machine. Larger swarms need
# ``--allow-large`` (or the in-process runtime, which has no such cap).
PROCESSES_MAX_ROBOTS = 100


def load_run_scenario(name_or_path: str | Path, runtime: Optional[str] = None, allow_large: bool = False,
                      on_clash: Optional[Callable[[str], Any]] = None) -> Scenario:
    """A scenario whose every ``[params]`` name (physics and brain) is checked at load time and,
    for the processes runtime, whose robot count is at most ``PROCESSES_MAX_ROBOTS`` unless
    ``allow_large``. ``on_clash``: told when a bare built-in name is also a local file
    (``simworld.scenario.load_scenario``)."""
    scenario = load_scenario(name_or_path, brain_check=check_brain_overrides, on_clash=on_clash)
    n = len(scenario.robots)
    if runtime == "processes" and n > PROCESSES_MAX_ROBOTS and not allow_large:
        raise ScenarioError(f"{scenario.source}: key 'robots': expected at most {PROCESSES_MAX_ROBOTS} robots for "
                            f"the processes runtime (one OS process each), got {n}; --allow-large runs "
                            "them anyway, --runtime inproc runs them in one process")
    return scenario


def with_preset(scenario: Scenario, preset: str = "paper") -> Scenario:
    """``scenario`` with the brain-parameter preset ``preset`` (``agent.core.params.PRESETS``)
    under its own ``[params]``: a name the scenario sets keeps the scenario's value. The result's
    ``scenario.toml`` lists the preset's values, so a run directory says what it ran."""
    import dataclasses

    from agent.core.params import preset_overrides

    overrides = {**preset_overrides(preset), **scenario.params_overrides}
    check_brain_overrides({k: v for k, v in overrides.items() if k not in Physics.names()})
    return dataclasses.replace(scenario, params_overrides=overrides)


def brain_params(scenario: Scenario) -> BrainParams:
    return BrainParams().with_overrides(scenario.brain_overrides)


def robot_configs(scenario: Scenario, method: str, clock: str) -> dict[int, RobotConfig]:
    """robot id -> its ``RobotConfig`` (ids are the scenario's robot indices)."""
    physics, brain = scenario.physics(), brain_params(scenario)
    return {rid: RobotConfig(robot_id=rid, method=method, clock=clock, run_seed=scenario.seed,
                             dt_s=scenario.dt_s, world_size_m=(scenario.width_m, scenario.height_m),
                             start_xy_m=(float(x), float(y)), physics=physics, brain=brain)
            for rid, (x, y) in enumerate(scenario.robots)}


def header_fields(scenario: Scenario, method: str, runtime: str, clock: str,
                  fault_plan: Sequence[str] = ()) -> dict[str, Any]:
    """The tick-log header fields the coordinator contributes (simworld adds the world's);
    ``fault_plan``: the spec of every planned fault, so the log alone tells one that never
    applied (``coordinator.report.fault_metrics``), and the partitions among them as simworld
    switches them (``partition_schedule``)."""
    from coordinator.runtime.faults import FaultPlan, partition_schedule

    return {"method": method, "runtime": runtime, "clock": clock, "brain": brain_params(scenario).as_dict(),
            "fault_plan": list(fault_plan),
            "partition_schedule": partition_schedule(FaultPlan.parse(list(fault_plan)), scenario.dt_s)}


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

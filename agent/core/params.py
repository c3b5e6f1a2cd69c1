"""Typed, frozen parameters of the robot brains, each default citing its source and declaring
its meaningful range (``wire.strict_config.param``: ``gt``/``ge``/``lt``/``le`` bounds or
``choices``; floats are always finite), checked in one place (``wire.strict_config``).

Sources: [P] Li & Yang 2024 (the paper), [R §n] ``docs/algorithms.md`` (section cited),
[A] our assumption, stated where it is made.

The world's physics (V_max, sensing and communication radii, capture and collision distances)
are not brain parameters: they live in ``wire.physics.Physics``, which simworld enforces and a
robot is told. Every parameter here and there has a unique name, so a scenario file's
``[params]`` table can override any of them by that name (``BrainParams.with_overrides``,
``Physics.with_overrides``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from dataclasses import field as dc_field
from typing import Any, Mapping

from wire import strict_config
from wire.strict_config import param


@dataclass(frozen=True)
class FieldParams:
    """Shunting equation (eq. 8) on a grid patch; one neuron per 1 m cell."""

    A: float = param(15.0, gt=0, le=1e4)  # passive decay [P §4]
    B: float = param(1.0, gt=0, le=1e4)  # upper bound of activity [P §4]
    D: float = param(1.0, gt=0, le=1e4)  # lower bound of activity is -D [P §4]
    mu: float = param(1.0, gt=0, le=1e4)  # lateral weight gain, eq. 9 [P §4]
    E: float = param(40.0, gt=0, le=1e4)  # external input magnitude, eqs. 11 and 14 [P §4]
    sigma: float = param(-0.8, ge=-1e4, le=1e4)  # inhibitory lateral threshold, eq. 8 [P §4]; inert
    # with A, E above [R §2.2]
    beta: float = param(0.5, ge=0, le=1e4)  # v_kl = beta * w_kl, eq. 10 [R §7, A: the paper gives
    # no value]
    r0: float = param(math.sqrt(2.0), ge=1, le=10)  # receptive radius: the 8-neighbourhood [P §4]
    step_h: float = param(0.05, gt=0, le=1)  # neural time per exponential sub-step [R §2.2: exact
    # for frozen inputs, h=0.05 fine]
    substeps_per_tick: int = param(2, ge=1, le=1000)  # sub-steps per control tick: neural time 1.0
    # per robot second at dt=0.1 [R §2.2 tau=1]
    warmup_substeps: int = param(120, ge=0, le=100_000)  # at start and when a field's sources jump:
    # >= patch diameter [R §2.2]
    patch_radius_cells: int = param(20, ge=2, le=200)  # the local patch is (2r+1)^2 cells around the
    # robot: 41x41 [issue core]; at most 401x401 (a few MB per field and robot)

    def __post_init__(self) -> None:
        strict_config.check_fields(self)


@dataclass(frozen=True)
class ForceParams:
    """Virtual forces (eqs. 12-17), self-adaptive weights (eq. 18, Alg. 2), speed map (eq. 19)."""

    C_A: float = param(5.0, ge=0, le=1e4)  # attractive force gain, eq. 13 [R §7, A: calibrated to
    # Table 1 speeds]
    C_R: float = param(5.0, ge=0, le=1e4)  # repulsive force gain, eq. 16 [R §7, A]
    R_d_m: float = param(5.0, gt=0, le=1e4)  # desired distance between neighbours [P §4]
    alpha_A0: float = param(0.5, ge=0, le=1)  # initial attraction weight; alpha_R = 1 - alpha_A [P Alg. 2]
    U_per_s: float = param(0.05, ge=0, le=1e3)  # adaptation stride per second of robot time, eq. 18
    # [R §7: 0.05 per 1 s step]
    kappa_m: float = param(1.0, gt=0, le=1e4)  # metres per activity unit in eq. 18's sum [R §5 item 20]
    robot_guard: bool = True  # [A, not in the paper] refuse a move that ends within
    # robot_collision_m + V_max*dt of a neighbour and closer than now: with U_per_s = 0.05 a
    # forager arriving from > 10 m with alpha_A near 1 otherwise drives into its pilot (measured
    # minimum distance 0.02-0.2 m); see agent/core/brain.py
    # -- deviations of the preset "tuned" [S, R §9]; each off (0) by default: the paper's brain
    sight_cells: int = param(0, ge=0, le=200)  # > 0: aim at the farthest of the next this many cells
    # of the field's ascent chain in a straight line of sight, not eq. 12's neighbour cell (no grid
    # zig-zag; agent/core/steering.py)
    pilot_lead_m: float = param(0.0, ge=0, le=1e4)  # > 0: the pilot drives at V_max while it hears
    # every group mate within this distance, else at eq. 19's speed
    full_speed_force: float = param(0.0, ge=0, le=1e4)  # > 0: eq. 19 rescaled so |F| = this gives
    # V_max (foragers keep up with a leading pilot)

    def __post_init__(self) -> None:
        strict_config.check_fields(self)


@dataclass(frozen=True)
class SomParams:
    """SOM of eqs. 4-6 with the two guards of [R §3.2]."""

    som_gamma: float = param(0.5, gt=0, le=1)  # learning rate [R §7, A]
    som_G0_m: float = param(10.0, gt=0, le=1e4)  # initial neighbourhood width [R §7, A]
    som_alpha: float = param(0.05, ge=0, le=10)  # decay of G per epoch [R §7, A]
    som_r_m: float = param(10.0, gt=0, le=1e4)  # neighbourhood radius (2 R_d) [R §7, A]
    som_eps_m: float = param(1e-3, gt=0, le=1e4)  # convergence threshold on weight change [R §7, A]
    som_t_max: int = param(300, ge=1, le=1_000_000)  # epoch cap [R §7, A]
    pilot_choice: str = param("random", choices=("random", "first_locked", "nearest"))  # "random"
    # (seeded, the paper) or "first_locked" [P §3.2, R §3.4 item 8]; "nearest" (the member nearest
    # its target) [S, preset tuned: R §9]

    def __post_init__(self) -> None:
        strict_config.check_fields(self)


@dataclass(frozen=True)
class FiraParams:
    """FIRA baseline (eqs. 20-21 read as in [R §1.3]); coefficients unchanged: do not tune the baseline."""

    fira_C_f: float = param(1.0, ge=0, le=1e4)
    fira_D_f: float = param(10.0, gt=0, le=1e4)
    fira_C_o: float = param(1.0, ge=0, le=1e4)
    fira_D_o: float = param(2.0, gt=0, le=1e4)
    fira_C_s: float = param(4.0, ge=0, le=1e4)
    fira_R_s_m: float = param(3.0, gt=0, le=1e4)
    fira_C_a: float = param(0.3, ge=0, le=1e4)
    fira_R_a_m: float = param(10.0, gt=0, le=1e4)
    fira_C_c: float = param(0.3, ge=0, le=1e4)
    fira_R_c_m: float = param(15.0, gt=0, le=1e4)
    fira_C_w: float = param(0.05, ge=0, le=1e4)
    fira_sigma_w_rad: float = param(0.3, ge=0, le=10)
    fira_budget_M: float = param(2.0, gt=0, le=1e4)
    fira_P_t_s: float = param(0.0, ge=0, le=1e6)

    def __post_init__(self) -> None:
        strict_config.check_fields(self)


@dataclass(frozen=True)
class GossipParams:
    """Gossip-based distributed SOM and pilot election [A: issue gossip]."""

    silence_ticks: int = param(3, ge=1, le=10_000)  # a neighbour silent this many ticks leaves my
    # adjacency
    repair_after_ticks: int = param(8, ge=1, le=1_000_000)  # a digest mismatch with a neighbour
    # lasting this long (longer than a flood over diameter 6) makes me push my whole view to it once
    beat_silence_ticks: int = param(10, ge=1, le=10_000)  # a pilot's or the root's heartbeat that
    # stops advancing this long means it left my component (died, or a split took it away); well
    # above silence_ticks so a route that gets several hops longer (sparse swarms: diameter up to
    # ~17 measured) is no loss
    range_margin_m: float = param(1.0, ge=0, le=1e4)  # a neighbour that fell silent closer than
    # comm_radius_m minus this (and minus both robots' travel during silence_ticks) cannot have
    # driven out of range: it left
    view_refresh_ticks: int = param(600, ge=1, le=10_000_000)  # a delta census reuses its base
    # view's positions (module docs/gossip.md §4); once they are older than this, an event
    # takes a full census instead
    census_stall_ticks: int = param(6, ge=1, le=10_000)  # an incomplete census that got no new
    # record this long is blocked (a link it flooded over broke, a listed robot died before
    # answering): start a new one. In a fixed graph records arrive at most 2 ticks apart (d(i,y) +
    # d(y,me) moves by <= 2 per hop)

    def __post_init__(self) -> None:
        strict_config.check_fields(self)


@dataclass(frozen=True)
class BrainParams:
    """Everything a robot brain may be tuned by (the world's physics is ``wire.physics.Physics``)."""

    field: FieldParams = dc_field(default_factory=FieldParams)
    force: ForceParams = dc_field(default_factory=ForceParams)
    som: SomParams = dc_field(default_factory=SomParams)
    fira: FiraParams = dc_field(default_factory=FiraParams)
    gossip: GossipParams = dc_field(default_factory=GossipParams)

    @staticmethod
    def names() -> dict[str, tuple[str, type]]:
        """Every overridable parameter name -> (group attribute, type)."""
        out: dict[str, tuple[str, type]] = {}
        for group in dataclasses.fields(BrainParams):
            for name, typ in strict_config.field_types(group.default_factory).items():  # type: ignore[arg-type]
                out[name] = (group.name, typ)
        return out

    def with_overrides(self, overrides: Mapping[str, Any]) -> "BrainParams":
        """A copy with ``{name: value}`` applied. Raises KeyError for an unknown name, TypeError
        for a value of the wrong type (ints are accepted for floats) and ValueError for a value a
        group refuses."""
        known = self.names()
        per_group: dict[str, dict[str, Any]] = {}
        for name, value in overrides.items():
            if name not in known:
                raise KeyError(name)
            per_group.setdefault(known[name][0], {})[name] = value
        changes = {g: strict_config.with_overrides(getattr(self, g), kv) for g, kv in per_group.items()}
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Mapping[str, Any]]) -> "BrainParams":
        """From ``as_dict`` output (all or some groups and fields); strict like ``with_overrides``."""
        groups = {f.name: f.default_factory for f in dataclasses.fields(cls)}  # type: ignore[misc]
        unknown = set(data) - set(groups)
        if unknown:
            raise KeyError(sorted(unknown)[0])
        return cls(**{g: strict_config.from_dict(groups[g], kv) for g, kv in data.items()})


#: Named sets of parameter overrides (by name, as a scenario's ``[params]``): ``paper`` is the
#: paper's reading (no override); ``tuned`` turns on every deviation of [R §9], each with its
#: reason and measured effect there. ``shoal run --preset`` and ``shoal bench compare --preset``
#: apply one under the scenario's own ``[params]`` (``coordinator.runtime.configs.with_preset``),
#: so it reaches robot processes in their ``RobotConfig`` like any parameter.
PRESETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "tuned": {"pilot_choice": "nearest", "sight_cells": 20, "pilot_lead_m": 15.0, "full_speed_force": 5.0},
}


def preset_overrides(name: str) -> dict[str, Any]:
    """The overrides of preset ``name`` (a copy); KeyError names the known presets."""
    if name not in PRESETS:
        raise KeyError(f"unknown preset {name!r} (expected one of {', '.join(PRESETS)})")
    return dict(PRESETS[name])

"""Steering deviations of the ``tuned`` preset (docs/algorithms.md §9): where a robot aims on its
field and how fast its pilot drives. Each is off at its parameter's default, where the shoal
brain is the paper's (eq. 12's adjacent command neuron, eq. 19's speed). Pure functions.

* **Sight** (``ForceParams.sight_cells`` = k > 0): eq. 12 picks the best of the 8 cells around
  the robot, so a robot heads at a neighbouring cell's centre and its path zig-zags between the
  grid's 8 directions (octile paths, up to 8 % longer than straight ones). Instead the robot aims
  at the farthest cell of the field's steepest-ascent chain (eq. 12 applied again from each
  chain cell, at most k cells) that it sees in a straight line over free, remembered cells with
  ``SIGHT_CLEARANCE_M`` to spare. The chain is the field's own route, so the field still decides
  the way round obstacles; only the corners of the route are cut. When no farther cell is in
  sight it is eq. 12's command neuron.
* **Lead** (``ForceParams.pilot_lead_m`` = d > 0): eq. 19 drives a lone force C_A = 5 at
  (2/π) arctan 5 = 0.87 V_max, so a pilot never reaches V_max. The pilot drives at V_max while no
  group mate lags (``Lead``: beyond d and falling behind, or not heard), and at eq. 19's speed
  otherwise, so a lagging forager closes in at V_max - 0.87 V_max.
* **Pace** (``ForceParams.full_speed_force``, f > 0): a forager's eq. 19 rescaled so that a
  force of magnitude f gives V_max (``paced_speed``): foragers in free travel keep up with a
  leading pilot.
"""

from __future__ import annotations

import math
from typing import Optional, Sequence, Tuple

import numpy as np

from agent.core import forces as fz
from agent.core.params import ForceParams
from agent.core.patch import Patch
from agent.core.percept import NeighbourPose, Role

__all__ = ["SIGHT_CLEARANCE_M", "ascent_chain", "in_sight", "aim_index", "Lead", "paced_speed", "command",
           "tuned_speed"]

SIGHT_CLEARANCE_M = 0.3  # a sight line keeps this far from obstacle cells (the safe-step filter's job below it)
_SAMPLE_M = 0.25  # the sight line is tested at this spacing
_CORNERS = np.array([(0.0, 0.0), (1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)])


def ascent_chain(activity: np.ndarray, start: Tuple[int, int], max_cells: int) -> list[Tuple[int, int]]:
    """The steepest-ascent chain from ``start`` (eq. 12 from each cell in turn), at most
    ``max_cells`` cells, ``start`` excluded; it ends at a peak or at the patch's edge."""
    chain: list[Tuple[int, int]] = []
    cur = (int(start[0]), int(start[1]))
    for _ in range(int(max_cells)):
        nxt = fz.attract_command(activity, cur)
        if nxt is None:
            break
        chain.append(nxt)
        cur = nxt
    return chain


def in_sight(blocked: np.ndarray, from_ij: Sequence[float], to_ij: Sequence[float],
             clearance_m: float = SIGHT_CLEARANCE_M) -> bool:
    """Is the straight line between two points (patch index coordinates, metres) clear: every
    sample of it, and the corners of a square of half-side ``clearance_m`` around each, in a
    cell of the patch that is not ``blocked``?"""
    a = np.asarray(from_ij, dtype=np.float64)
    b = np.asarray(to_ij, dtype=np.float64)
    n = max(int(math.ceil(float(np.hypot(*(b - a))) / _SAMPLE_M)), 1)
    t = np.linspace(0.0, 1.0, n + 1)[:, None]
    pts = (a + t * (b - a))[:, None, :] + clearance_m * _CORNERS[None, :, :]
    idx = np.rint(pts.reshape(-1, 2)).astype(np.int64)
    nx, ny = blocked.shape
    if np.any((idx[:, 0] < 0) | (idx[:, 1] < 0) | (idx[:, 0] >= nx) | (idx[:, 1] >= ny)):
        return False
    return not bool(blocked[idx[:, 0], idx[:, 1]].any())


def aim_index(activity: np.ndarray, centre: Tuple[int, int], blocked: np.ndarray, pos_ij: Sequence[float],
              max_cells: int) -> Optional[Tuple[int, int]]:
    """The sight rule (module doc): the patch index to aim at, None where eq. 12 says stay.
    ``pos_ij``: the robot's continuous position in patch index coordinates."""
    chain = ascent_chain(activity, centre, max_cells)
    if not chain:
        return None
    for cell in reversed(chain[1:]):
        if in_sight(blocked, pos_ij, cell):
            return cell
    return chain[0]


class Lead:
    """The lead rule (module doc) with its one tick of memory: a mate *lags* when it is heard
    farther than ``lead_m`` from the pilot and farther than it was the tick before (it is falling
    behind, not closing in from a wide start), or when it is not heard at all. The memory is per
    pilot role: ``reset`` when the role changes."""

    def __init__(self) -> None:
        self._before: dict[int, float] = {}
        self._key: object = None

    def reset(self, key: object) -> None:
        if key != self._key:
            self._key = key
            self._before = {}

    def speed(self, eq19_speed_mps: float, v_max_mps: float, pilot_xy_m: Sequence[float],
              mates_heard: dict[int, Tuple[float, float]], mates: Sequence[int], lead_m: float) -> float:
        """V_max while no mate lags, else eq. 19's speed; a pilot with no mates leads nobody: V_max."""
        now = {r: math.hypot(xy[0] - pilot_xy_m[0], xy[1] - pilot_xy_m[1]) for r, xy in mates_heard.items()}
        lags = any(r not in now for r in mates) or any(
            d > lead_m and d > self._before.get(r, math.inf) for r, d in now.items())
        self._before = now
        return eq19_speed_mps if lags else v_max_mps


def paced_speed(force_magnitude: float, v_max_mps: float, full_speed_force: float) -> float:
    """The pace rule (module doc): eq. 19's (2/π) arctan|F| V_max scaled by 1/((2/π) arctan f),
    at most V_max."""
    if force_magnitude <= 0.0:
        return 0.0
    return min(math.atan(force_magnitude) / math.atan(full_speed_force), 1.0) * v_max_mps


def command(activity: np.ndarray, patch: Patch, blocked: np.ndarray, pos_xy_m: Sequence[float],
            sight_cells: int) -> Optional[Tuple[int, int]]:
    """The shoal brain's command neuron (patch index): eq. 12's with ``sight_cells`` 0 (the
    paper), else the sight rule's from the robot's continuous position."""
    centre = (patch.r, patch.r)
    if sight_cells <= 0:
        return fz.attract_command(activity, centre)
    rel = (float(pos_xy_m[0]) - patch.origin[0], float(pos_xy_m[1]) - patch.origin[1])
    return aim_index(activity, centre, blocked, rel, sight_cells)


def tuned_speed(force: ForceParams, lead: Lead, F: np.ndarray, eq19_speed_mps: float, v_max_mps: float, role: Role,
                robot_id: int, others: Sequence[NeighbourPose], pos_xy_m: Sequence[float]) -> float:
    """The shoal brain's speed: eq. 19's with ``pilot_lead_m`` and ``full_speed_force`` 0 (the
    paper), else the pilot's lead rule (``lead``, its memory) or a forager's pace rule."""
    if eq19_speed_mps <= 0:
        return eq19_speed_mps
    if role.pilot_id == robot_id:
        if force.pilot_lead_m > 0:
            lead.reset((role.epoch, role.group))
            heard = {n.robot_id: (n.x_m, n.y_m) for n in others if n.robot_id in role.mates}
            return lead.speed(eq19_speed_mps, v_max_mps, pos_xy_m, heard, role.mates, force.pilot_lead_m)
        return eq19_speed_mps
    if force.full_speed_force > 0:
        return paced_speed(math.hypot(float(F[0]), float(F[1])), v_max_mps, force.full_speed_force)
    return eq19_speed_mps

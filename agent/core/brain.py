"""The "shoal" robot brain: Li & Yang 2024's BINN-driven pilot / forager controller.

Pure: ``ShoalBrain.step(Observation) -> Command`` reads only the observation and its own state
(obstacle memory, warm-started fields, α_A). No clock, no randomness, no I/O.

Behaviour by ``obs.role`` (``agent/core/percept.Role``):

* ``None`` or ``role.holding``: hold still (speed 0, heading kept).
* pilot (``role.pilot_id == robot_id``): a *target field* (eq. 8) with source ``+E`` at the
  target (eq. 11 with the target as the source, §5 item 22) and ``-E`` at remembered obstacles;
  F = f_A toward its command neuron (eqs. 12-13), α_A = 1, no repulsion.
* forager: an *attraction field* with source = the pilot's pose (eq. 11; hold still when the
  pilot's pose is unknown) and a *repulsion field* with sources = every neighbour robot of
  ``obs.neighbours`` inside the patch, any group, self excluded (eq. 14, §5 item 19); both with
  the remembered obstacles at ``-E``. F = α_A f_A + α_R f_R (eqs. 13, 15-17) with α_A adapted
  each tick by eq. 18 / Alg. 2. Avr(i) of eq. 18 is the mean distance to the group-mates
  (``role.mates``) among ``obs.neighbours``; none heard -> +inf. (Averaging over every robot heard
  let the far group push Avr above R_d, alpha_A climbed to 1 and foragers crowded their pilot
  into a guard deadlock: 5 of 20 compare cases failed that way.)
  f_R is active when any of them is at 0 < D <= R_d (eq. 16).
* speed and heading by eq. 19, then the safe-step filter (§5 item 23): a move whose end point or
  segment midpoint lies in a remembered obstacle cell or out of the world [0, W-1] x [0, H-1] is
  replaced by the axis-aligned slide (x only, or y only, same speed; the larger component first)
  if that is safe, else by the heading turned +-30..150 degrees (smallest turn first), else the
  robot stops. Robot guard ([A], ``ForceParams.robot_guard``, not in the paper):
  a move is also unsafe if its end point is closer than ``robot_collision_m + V_max*dt_s`` to a
  neighbour's beacon pose, or to where that neighbour would be after a tick at V_max on its
  beacon heading, and closer than the robot is now (moves that open the gap are allowed; the
  second test stops two robots driving side by side from closing in a little each tick). The V_max*dt_s margin covers the neighbour moving toward us during the same tick, so
  two guarded robots never come closer than ``robot_collision_m``. Without it, with U_per_s=0.05 a
  forager arriving from >~10 m with α_A near 1 drives into its pilot (measured: 0.02-0.2 m).

Fields live on a (2r+1)^2 patch centred on the robot's cell (``agent/core/patch.py``); outside-world
cells are obstacles. They are warm-started: each tick the patch is shifted by the robot's cell
change and advanced ``substeps_per_tick`` exponential sub-steps; a field is reset and run
``warmup_substeps`` sub-steps on its first tick and whenever its source identity changes (new
target id, new pilot id or group, role switch). α_A is reset to α_A0 whenever the forager's pilot
or group changes.

A source beyond the patch is projected onto the patch border along the robot->source line
(``Patch.project_source``); if that border cell is a remembered obstacle (or outside the world), the
nearest free border cell is used instead (ties: first in the ring's fixed order).
The tuned preset (algorithms.md §9): ``steering.command``/``tuned_speed``, the paper's at defaults.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, Hashable, Optional, Sequence, Tuple

import numpy as np

from agent.core import forces as fz, steering
from agent.core.binn import ShuntingField, external_input
from agent.core.params import BrainParams
from wire.physics import Physics
from agent.core.patch import ObstacleMemory, Patch, cell_of
from agent.core.percept import Command, Observation

__all__ = ["ShoalBrain"]


@dataclass
class _Slot:
    field: ShuntingField
    origin: Tuple[int, int]
    key: Hashable


class ShoalBrain:
    """One robot's shoal controller. ``world_size_cells = (W, H)``; ``dt_s`` is the control
    tick (s) used for eq. 18's stride U = U_per_s * dt_s and the safe-step look-ahead."""

    def __init__(self, robot_id: int, params: BrainParams, world_size_cells: Tuple[int, int], dt_s: float,
                 *, physics: Physics = Physics(), robot_guard: Optional[bool] = None):
        if dt_s <= 0:
            raise ValueError("dt_s must be > 0")
        self.robot_id = int(robot_id)
        self.params = params
        self.physics = physics
        self.world_size = (int(world_size_cells[0]), int(world_size_cells[1]))
        self.dt_s = float(dt_s)
        self.memory = ObstacleMemory(self.world_size)
        self.robot_guard = params.force.robot_guard if robot_guard is None else bool(robot_guard)
        self._clear_m = physics.robot_collision_m + physics.V_max_mps * self.dt_s
        self._nb_xy = np.zeros((0, 2))
        self._nb_next_xy = np.zeros((0, 2))
        self._slots: Dict[str, _Slot] = {}
        self._lead = steering.Lead()  # the tuned preset's lead rule (off by default)
        self._alpha_A = float(params.force.alpha_A0)
        self._alpha_key: Optional[Hashable] = None
        r = params.field.patch_radius_cells
        n = 2 * r + 1
        # Border ring of the patch in a fixed order (for relocating a projected source).
        ii, jj = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        ring = (ii == 0) | (jj == 0) | (ii == n - 1) | (jj == n - 1)
        self._ring = np.stack([ii[ring], jj[ring]], axis=1)

    # ------------------------------------------------------------------ public
    @property
    def alpha_A(self) -> float:
        """Current attraction weight α_A (α_R = 1 - α_A)."""
        return self._alpha_A

    def fields(self) -> Dict[str, Tuple[np.ndarray, Tuple[int, int]]]:
        """name ("target" | "attraction" | "repulsion") -> (copy of the activity, indexed [x, y],
        patch origin cell (x0, y0)): activity[i, j] is the neuron of world cell (x0+i, y0+j)."""
        return {k: (s.field.activity.copy(), s.origin) for k, s in self._slots.items()}

    def step(self, obs: Observation) -> Command:
        """One control tick: update the obstacle memory, then the fields, then the command."""
        p = self.params
        self.memory.update((obs.x_m, obs.y_m), self.physics.sensing_radius_m, obs.obstacle_cells)
        others = [n for n in obs.neighbours if n.robot_id != self.robot_id]
        self._nb_xy = np.array([(n.x_m, n.y_m) for n in others], dtype=np.float64).reshape(-1, 2)
        step_m = self.physics.V_max_mps * self.dt_s
        self._nb_next_xy = self._nb_xy + step_m * np.array(
            [(math.cos(n.heading_rad), math.sin(n.heading_rad)) for n in others], dtype=np.float64).reshape(-1, 2)
        role = obs.role
        if role is None or role.holding:
            return self._hold(obs)
        W, H = self.world_size
        cx, cy = cell_of(obs.x_m, obs.y_m)
        cell = (min(max(cx, 0), W - 1), min(max(cy, 0), H - 1))
        patch = Patch(cell, p.field.patch_radius_cells, self.world_size)
        obst = patch.obstacle_mask(self.memory)
        centre = (patch.r, patch.r)
        pos = (float(obs.x_m), float(obs.y_m))
        fp, fo = p.field, p.force

        if role.pilot_id == self.robot_id:
            self._drop("attraction", "repulsion")
            src = self._source_index(patch, role.target_xy_m, obst)
            act = self._advance("target", ("target", role.target_id), patch,
                                external_input(patch.shape, [src], obst, fp.E))
            F = fz.attractive_force(self._cell_xy(patch, steering.command(act, patch, obst, pos, fo.sight_cells)), pos, fo.C_A)
        else:
            if role.pilot_xy_m is None:
                return self._hold(obs)
            self._drop("target")
            akey = ("pilot", role.pilot_id, role.group)
            if akey != self._alpha_key:
                self._alpha_key = akey
                self._alpha_A = float(fo.alpha_A0)
            src = self._source_index(patch, role.pilot_xy_m, obst)
            att = self._advance("attraction", akey, patch,
                                external_input(patch.shape, [src], obst, fp.E))
            nb = self._nb_xy
            nb_idx = np.rint(nb).astype(np.int64) - np.array(patch.origin, dtype=np.int64)
            rep = self._advance("repulsion", ("repulsion",), patch,
                                external_input(patch.shape, nb_idx, obst, fp.E))
            dists = np.hypot(nb[:, 0] - pos[0], nb[:, 1] - pos[1])
            # eq. 18's Avr(i): mean distance to the group-mates heard [R §5 item 20]
            mates = set(role.mates)
            mate_xy = nb[[n.robot_id in mates for n in others]] if mates else nb
            avr = fz.mean_distance_m(pos, mate_xy)
            self._alpha_A = fz.adapt_alpha(self._alpha_A, avr, fz.negative_neighbour_sum(att, centre),
                                           fo.R_d_m, fo.kappa_m, fo.U_per_s * self.dt_s)
            f_A = fz.attractive_force(self._cell_xy(patch, steering.command(att, patch, obst, pos, fo.sight_cells)), pos, fo.C_A)
            f_R = fz.repulsive_force(self._cell_xy(patch, fz.repel_command(rep, centre)), pos, fo.C_R,
                                     dists, fo.R_d_m)
            F = fz.resultant_force(self._alpha_A, f_A, f_R)

        heading, speed = fz.speed_heading(F, self.physics.V_max_mps, obs.heading_rad)
        speed = steering.tuned_speed(fo, self._lead, F, speed, self.physics.V_max_mps, role, self.robot_id, others, pos)
        return self._safe(pos, heading, speed)

    # ----------------------------------------------------------------- helpers
    @staticmethod
    def _hold(obs: Observation) -> Command:
        return Command(heading_rad=float(obs.heading_rad), speed_mps=0.0)

    @staticmethod
    def _cell_xy(patch: Patch, index: Optional[Tuple[int, int]]) -> Optional[Tuple[float, float]]:
        if index is None:
            return None
        c = patch.to_cell(index)
        return float(c[0]), float(c[1])

    def _drop(self, *names: str) -> None:
        for n in names:
            self._slots.pop(n, None)

    def _source_index(self, patch: Patch, xy_m: Sequence[float], obst: np.ndarray) -> Tuple[int, int]:
        """Patch index of a source; a border projection landing on a blocked cell is moved to
        the nearest free border cell."""
        i, j = patch.project_source((float(xy_m[0]), float(xy_m[1])))
        if patch.contains_cell(cell_of(xy_m[0], xy_m[1])) or not obst[i, j]:
            return i, j
        ring = self._ring
        free = ~obst[ring[:, 0], ring[:, 1]]
        if not free.any():
            return i, j
        d2 = ((ring[:, 0] - i) ** 2 + (ring[:, 1] - j) ** 2).astype(np.float64)
        d2[~free] = np.inf
        k = int(np.argmin(d2))
        return int(ring[k, 0]), int(ring[k, 1])

    def _advance(self, name: str, key: Hashable, patch: Patch, ext: np.ndarray) -> np.ndarray:
        """Warm-start (shift) or (re)create the named field, advance it, return its activity."""
        fp = self.params.field
        slot = self._slots.get(name)
        n_sub = fp.substeps_per_tick
        if slot is None or slot.key != key or slot.field.shape != patch.shape:
            slot = _Slot(ShuntingField(fp, patch.shape), patch.origin, key)
            self._slots[name] = slot
            n_sub = fp.warmup_substeps
        elif slot.origin != patch.origin:
            dx, dy = patch.origin[0] - slot.origin[0], patch.origin[1] - slot.origin[1]
            slot.field.shift(dx, dy)
            slot.origin = patch.origin
            if abs(dx) >= patch.n or abs(dy) >= patch.n:  # jumped off the old window: cold
                n_sub = fp.warmup_substeps
        slot.field.step(ext, max(n_sub, 1))
        return slot.field.activity

    def _blocked_xy(self, x: float, y: float) -> bool:
        cx, cy = cell_of(x, y)
        return self.memory.is_blocked(cx, cy)

    def _move_ok(self, pos: Tuple[float, float], heading: float, speed: float) -> bool:
        W, H = self.world_size
        d = speed * self.dt_s
        ex, ey = pos[0] + d * math.cos(heading), pos[1] + d * math.sin(heading)
        if not (0.0 <= ex <= W - 1 and 0.0 <= ey <= H - 1):
            return False
        if self._blocked_xy(ex, ey):
            return False
        mx, my = 0.5 * (pos[0] + ex), 0.5 * (pos[1] + ey)
        if cell_of(mx, my) != cell_of(*pos) and self._blocked_xy(mx, my):
            return False
        if self.robot_guard and self._nb_xy.shape[0]:
            nb, nxt = self._nb_xy, self._nb_next_xy
            d_now = np.hypot(nb[:, 0] - pos[0], nb[:, 1] - pos[1])
            d_end = np.hypot(nb[:, 0] - ex, nb[:, 1] - ey)  # the neighbour stays
            d_end_moving = np.hypot(nxt[:, 0] - ex, nxt[:, 1] - ey)  # it keeps its heading at V_max
            if np.any((d_end < self._clear_m) & (d_end < d_now)) or \
                    np.any((d_end_moving < self._clear_m) & (d_end_moving < d_now)):
                return False
        return True

    def _safe(self, pos: Tuple[float, float], heading: float, speed: float) -> Command:
        """Safe-step filter (module doc): the move, else an axis slide, else stop."""
        if speed <= 0.0 or self._move_ok(pos, heading, speed):
            return Command(heading_rad=heading, speed_mps=speed)
        c, s = math.cos(heading), math.sin(heading)
        slides = []
        if abs(c) > 1e-9:
            slides.append((abs(c), 0.0 if c > 0 else math.pi))
        if abs(s) > 1e-9:
            slides.append((abs(s), math.pi / 2 if s > 0 else -math.pi / 2))
        slides.sort(key=lambda t: -t[0])  # stable: x first on equal components
        for _, h in slides:
            if self._move_ok(pos, h, speed):
                return Command(heading_rad=h, speed_mps=speed)
        # then the heading turned by +-30, +-60, ... +-150 degrees (smallest turn first), so two
        # robots that block each other head-on can still side-step instead of both stopping
        for k in range(1, 6):
            for sign in (1.0, -1.0):
                h = math.atan2(math.sin(heading + sign * k * math.pi / 6), math.cos(heading + sign * k * math.pi / 6))
                if self._move_ok(pos, h, speed):
                    return Command(heading_rad=h, speed_mps=speed)
        return Command(heading_rad=heading, speed_mps=0.0)

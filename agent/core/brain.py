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

Real time (``ShoalBrain(realtime=True)``; lockstep never reads any of this). A neighbour's
beacon may be some ticks old (``NeighbourPose.age_ticks``) and my own command may stay in force
for several ticks (``Observation.hold_ticks``, a loop that falls behind skips ticks), while the
world may be ahead of my sensing (``Observation.lag_ticks``). So:

* each neighbour's pose is extrapolated from its beacon's tick to mine along its heading at its
  speed (``Beacon.speed_mps``), for at most ``EXTRAPOLATE_MAX_TICKS`` (a robot whose commands
  stop drives on that long at most: simworld decays a stale command to a stop), and the forces,
  eq. 18's Avr and the guard read the extrapolated pose;
* the guard gives it a berth wider by ``V_max*dt`` for every tick of age (and of my lag, and of
  my command's hold beyond one tick: it may land that late), up to ``BERTH_MAX_TICKS``: old
  information is a wider berth, never ignored;
* the guard and the safe-step filter check the move over every tick it may stay in force
  (``hold_ticks``), each tick's end against obstacles, the world's edge and every neighbour;
* graceful degradation: the speed is limited by the *staleness* of the decision, the ticks my
  command may lag the world by (its hold beyond one tick, my lag) plus the age of the newest
  beacon among the neighbours within ``R_d``: above ``FREE_STALENESS_TICKS`` the speed is capped
  at V_max (1 + free) / (1 + staleness), never below ``MIN_SPEED_FRACTION`` V_max: a late loop
  costs time, not collisions.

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
from agent.core.percept import Command, NeighbourPose, Observation

__all__ = ["ShoalBrain", "staleness_speed_cap", "extrapolated_xy", "berth_m", "EXTRAPOLATE_MAX_TICKS", "STALL_HORIZON_TICKS", "BERTH_MAX_TICKS",
           "FREE_STALENESS_TICKS", "MIN_SPEED_FRACTION"]

# real time (module doc)
# simworld applies a robot's latest command; one 5 ticks old (its stale_ticks) is halved each
# tick after: a command drives at most 6 ticks at full speed plus 1 more in decay
STALL_HORIZON_TICKS = 7
STALL_FACTORS = np.arange(1, STALL_HORIZON_TICKS + 1, dtype=np.float64)  # ticks of travel checked
EXTRAPOLATE_MAX_TICKS = STALL_HORIZON_TICKS
BERTH_MAX_TICKS = 10  # the berth grows with age up to 10 ticks of V_max (1.4 m at 10 Hz)
FREE_STALENESS_TICKS = 2  # the jitter of a healthy real-time loop: no slowdown
MIN_SPEED_FRACTION = 0.2


def extrapolated_xy(n: NeighbourPose, dt_s: float, v_max: float) -> Tuple[float, float]:
    """Real time: where a neighbour is at my tick, from its beacon ``n.age_ticks`` older: driven
    on along its heading at its speed (at most V_max) for at most ``EXTRAPOLATE_MAX_TICKS``; a
    beacon of my tick or newer stays where it is."""
    age = max(int(n.age_ticks), 0)
    ahead = min(max(n.speed_mps, 0.0), v_max) * dt_s * min(age, EXTRAPOLATE_MAX_TICKS)
    if ahead > 0.0:
        return n.x_m + ahead * math.cos(n.heading_rad), n.y_m + ahead * math.sin(n.heading_rad)
    return n.x_m, n.y_m


def berth_m(age_ticks: int, lag_ticks: int, dt_s: float, v_max: float, hold_ticks: int = 1) -> float:
    """Real time: the clearance the guard adds around a neighbour whose beacon is ``age_ticks``
    old, while my own sensing lags the world by ``lag_ticks`` and my command may land up to
    ``hold_ticks - 1`` ticks after this decision (a loop that falls behind): V_max dt for every
    tick by which the neighbour's pose may be off when the command acts (it may have changed
    speed), up to ``BERTH_MAX_TICKS``."""
    ticks = max(int(age_ticks), 0) + max(int(lag_ticks), 0) + max(int(hold_ticks) - 1, 0)
    return v_max * dt_s * min(ticks, BERTH_MAX_TICKS)


def staleness_speed_cap(staleness_ticks: float, v_max: float) -> float:
    """The speed limit of a real-time decision whose information is ``staleness_ticks`` old
    (module doc): V_max up to ``FREE_STALENESS_TICKS``, then V_max (1 + free) / (1 + staleness),
    never below ``MIN_SPEED_FRACTION`` V_max."""
    if staleness_ticks <= FREE_STALENESS_TICKS:
        return v_max
    return v_max * max((1.0 + FREE_STALENESS_TICKS) / (1.0 + staleness_ticks), MIN_SPEED_FRACTION)


@dataclass
class _Slot:
    field: ShuntingField
    origin: Tuple[int, int]
    key: Hashable


class ShoalBrain:
    """One robot's shoal controller. ``world_size_cells = (W, H)``; ``dt_s`` is the control
    tick (s) used for eq. 18's stride U = U_per_s * dt_s and the safe-step look-ahead."""

    def __init__(self, robot_id: int, params: BrainParams, world_size_cells: Tuple[int, int], dt_s: float,
                 *, physics: Physics = Physics(), robot_guard: Optional[bool] = None, realtime: bool = False):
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
        self.realtime = bool(realtime)
        self.hold_ticks = 1  # real time: ticks the command of this step may stay in force
        self._nb_heading = np.zeros((0, 2))  # real time: unit heading of each neighbour
        self._nb_berth = np.zeros(0)  # real time: extra clearance per neighbour (its age, my lag)
        self.speed_cap: Optional[float] = None  # real time: the staleness limit of the last step (None: none)
        self.staleness_ticks = 0  # real time: the staleness of the last step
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
        if self.realtime:
            self._aged_neighbours(obs, others)
        else:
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
            ox, oy = patch.origin  # each neighbour's cell (round half to even, as np.rint), as an index
            nb_idx = [(round(x) - ox, round(y) - oy) for x, y in nb.tolist()]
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
        if self.speed_cap is not None and speed > self.speed_cap:
            speed = self.speed_cap
        return self._safe(pos, heading, speed)

    def _aged_neighbours(self, obs: Observation, others) -> None:
        """Real time (module doc): the neighbours' poses extrapolated to my tick, their berths,
        my command's hold, and the staleness speed cap of this step."""
        v_max, dt = self.physics.V_max_mps, self.dt_s
        hold = max(int(obs.hold_ticks), 1)
        lag = max(int(obs.lag_ticks), 0)
        xy = [extrapolated_xy(n, dt, v_max) for n in others]
        heading = [(math.cos(n.heading_rad), math.sin(n.heading_rad)) for n in others]
        berth = [berth_m(n.age_ticks, lag, dt, v_max, hold) for n in others]
        self._nb_xy = np.array(xy, dtype=np.float64).reshape(-1, 2)
        self._nb_heading = np.array(heading, dtype=np.float64).reshape(-1, 2)
        self._nb_next_xy = self._nb_xy + v_max * dt * self._nb_heading
        self._nb_berth = np.array(berth, dtype=np.float64)
        self.hold_ticks = hold
        near = [max(int(n.age_ticks), 0) for n, (x, y) in zip(others, xy)
                if math.hypot(x - obs.x_m, y - obs.y_m) <= self.params.force.R_d_m]
        staleness = (hold - 1) + lag + (min(near) if near else 0)
        self.staleness_ticks = staleness
        cap = staleness_speed_cap(staleness, v_max)
        self.speed_cap = cap if cap < v_max else None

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
        if self.realtime:
            return self._move_ok_held(pos, heading, speed)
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
            if ((d_end < self._clear_m) & (d_end < d_now)).any() or \
                    ((d_end_moving < self._clear_m) & (d_end_moving < d_now)).any():
                return False
        return True

    def _move_ok_held(self, pos: Tuple[float, float], heading: float, speed: float) -> bool:
        """Real time (module doc): obstacles and the world's edge at the end point of every tick
        of ``STALL_HORIZON_TICKS`` (and the midpoints of the ``hold`` ticks), as ``_move_ok``
        checks one tick; and the worst case over the expected hold: each of its ticks' ends clear
        of every neighbour by ``robot_collision_m`` + V_max dt k + its berth, where it is at my
        tick and where it would be after k ticks at V_max on its heading, unless the move opens
        the gap (``_move_ok`` is k = 1 at age 0). The stall horizon's robot test is the speed
        limit ``_approach_limit`` puts on the move."""
        W, H = self.world_size
        d = speed * self.dt_s
        c, s = math.cos(heading), math.sin(heading)
        hold = self.hold_ticks
        ex, ey = pos[0] + STALL_FACTORS * d * c, pos[1] + STALL_FACTORS * d * s
        if not (np.all((0.0 <= ex) & (ex <= W - 1)) and np.all((0.0 <= ey) & (ey <= H - 1))):
            return False
        start = cell_of(*pos)
        for x, y in zip(ex.tolist(), ey.tolist()):
            if self._blocked_xy(x, y):
                return False
        for k in range(1, hold + 1):
            mx, my = pos[0] + (k - 0.5) * d * c, pos[1] + (k - 0.5) * d * s
            if cell_of(mx, my) != start and self._blocked_xy(mx, my):
                return False
        if not (self.robot_guard and self._nb_xy.shape[0]):
            return True
        nb, head = self._nb_xy, self._nb_heading
        step_m = self.physics.V_max_mps * self.dt_s
        d_now = np.hypot(nb[:, 0] - pos[0], nb[:, 1] - pos[1])[None, :]
        kh = np.arange(1, hold + 1, dtype=np.float64)[:, None]  # (hold, 1)
        hx, hy = pos[0] + kh * d * c, pos[1] + kh * d * s
        clear = self.physics.robot_collision_m + step_m * kh + self._nb_berth[None, :]
        stay = np.hypot(nb[None, :, 0] - hx, nb[None, :, 1] - hy)
        ahead = np.hypot(nb[None, :, 0] + step_m * kh * head[None, :, 0] - hx,
                         nb[None, :, 1] + step_m * kh * head[None, :, 1] - hy)
        return not (np.any((stay < clear) & (stay < d_now)) or np.any((ahead < clear) & (ahead < d_now)))

    def _approach_limit(self, pos: Tuple[float, float], heading: float) -> float:
        """Real time: the highest speed on ``heading`` at which, driven for the whole stall
        horizon (``STALL_HORIZON_TICKS``: my loop may stall right after this step while simworld
        keeps applying the command), I close at most half of the free gap to any neighbour (its
        distance less ``robot_collision_m`` and its berth): each of two robots takes half, so
        they keep apart even if both stall. inf when no neighbour limits it; 0 when I would close
        on one I am already within the berth of."""
        if not (self.robot_guard and self._nb_xy.shape[0]):
            return math.inf
        r = self._nb_xy - np.array(pos, dtype=np.float64)
        d0 = np.hypot(r[:, 0], r[:, 1])
        ur = r[:, 0] * math.cos(heading) + r[:, 1] * math.sin(heading)  # > 0: toward it
        floor = self.physics.robot_collision_m + self._nb_berth
        d_min = np.where(d0 > floor, 0.5 * (d0 + floor), d0)
        perp2 = np.maximum(d0 * d0 - ur * ur, 0.0)
        limited = (ur > 0.0) & (perp2 < d_min * d_min)
        if not np.any(limited):
            return math.inf
        travel = ur[limited] - np.sqrt(d_min[limited] ** 2 - perp2[limited])
        return max(float(travel.min()), 0.0) / (STALL_HORIZON_TICKS * self.dt_s)

    def _safe(self, pos: Tuple[float, float], heading: float, speed: float) -> Command:
        """Safe-step filter (module doc): the move, else an axis slide, else stop."""
        if self.realtime and speed > 0.0:
            return self._safe_held(pos, heading, speed)
        if speed <= 0.0 or self._move_ok(pos, heading, speed):
            return Command(heading_rad=heading, speed_mps=speed)
        for h in self._slides(heading):
            if self._move_ok(pos, h, speed):
                return Command(heading_rad=h, speed_mps=speed)
        # then the heading turned by +-30, +-60, ... +-150 degrees (smallest turn first), so two
        # robots that block each other head-on can still side-step instead of both stopping
        for h in self._turns(heading):
            if self._move_ok(pos, h, speed):
                return Command(heading_rad=h, speed_mps=speed)
        return Command(heading_rad=heading, speed_mps=0.0)

    @staticmethod
    def _slides(heading: float) -> list[float]:
        c, s = math.cos(heading), math.sin(heading)
        slides = []
        if abs(c) > 1e-9:
            slides.append((abs(c), 0.0 if c > 0 else math.pi))
        if abs(s) > 1e-9:
            slides.append((abs(s), math.pi / 2 if s > 0 else -math.pi / 2))
        slides.sort(key=lambda t: -t[0])  # stable: x first on equal components
        return [h for _, h in slides]

    @staticmethod
    def _turns(heading: float) -> list[float]:
        return [math.atan2(math.sin(heading + sign * k * math.pi / 6), math.cos(heading + sign * k * math.pi / 6))
                for k in range(1, 6) for sign in (1.0, -1.0)]

    def _safe_held(self, pos: Tuple[float, float], heading: float, speed: float) -> Command:
        """Real time: the safe-step filter's candidates in its order (the heading, the slides, the
        turns), each at its ``_approach_limit``: the first that keeps half its speed or more and
        is safe (``_move_ok_held``), else the fastest safe one, else a stop."""
        best: Optional[Tuple[float, float]] = None
        for h in [heading, *self._slides(heading), *self._turns(heading)]:
            v = min(speed, self._approach_limit(pos, h))
            if v <= 0.0 or not self._move_ok_held(pos, h, v):
                continue
            if v >= 0.5 * speed:
                return Command(heading_rad=h, speed_mps=v)
            if best is None or v > best[1]:
                best = (h, v)
        if best is not None:
            return Command(heading_rad=best[0], speed_mps=best[1])
        return Command(heading_rad=heading, speed_mps=0.0)

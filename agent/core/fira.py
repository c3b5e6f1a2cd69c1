"""FIRA baseline brain (Connor, Joordens & Champion 2023, as quoted by Li & Yang 2024 eqs. 20-21), built
exactly per ``docs/algorithms.md`` §1.3. Coefficients come from ``FiraParams`` unchanged: the
baseline is not tuned.

Behaviour vectors (2-D, robot i at p, dimensionless "acceleration" units):

* foraging, eq. 20 (unit-bearing reading, §1.3/§0 item 2):  F_f = C_f sum_j rho_hat_j * D_f / D_j over the
  *open* targets, rho_j = (T_j + P_t v_j) - p (static targets: v_j = 0), D_j = |rho_j|. The literal reading
  (f_P = relative position, i.e. D_f * unit vector) is available as ``foraging_reading="literal"`` for the
  regression test only; its gradient flow stalls on the segment between two targets.
* obstacle avoidance, eq. 21 (fully connected: no cut-off):  F_o = C_o sum_o (-omega_hat_o) * D_o / D_o,i
  over every obstacle *object* o in the robot's memory, omega_o = c_o - p with c_o the nearest point of the
  object (the union of its 1 m cell squares) to p. Objects = 8-connected components of the remembered
  obstacle cells (``scipy.ndimage.label``), recomputed only when the memory changes. (Sign fixed to repel and
  the "+P_t f_vo" slip dropped: static obstacles, §1.3.)
* separation  F_s = C_s sum_{k: d_k < R_s} -d_hat_k / d_k^2;  alignment  F_a = C_a mean_{k: d_k < R_a} u_hat_k
  (u_hat_k from ``NeighbourPose.heading_rad``);  cohesion  F_c = C_c unit(mean_{k: d_k < R_c} p_k - p);
  wandering  F_w = C_w (cos phi, sin phi), phi <- phi + N(0, sigma_w^2) every tick (from the ``rng`` argument
  only); predator avoidance F_p = 0. Neighbour positions are predicted P_t ahead along their heading at V_max
  (P_t = 0 by default, so the beacons are used as they are).
* Reynolds prioritised budget M, order [F_o, F_s, F_f, F_a, F_c, F_w]: each vector is added whole while it
  fits the remaining budget, the first one that does not is scaled to the remainder and the rest dropped.
  heading = atan2(acc) (previous heading if acc = 0); speed = V_max constant (§1.4 calibration).

Memory: a target seen closed (``open=False``) is dropped forever; targets learnt once stay known. Obstacle
memory: every tick the cells in ``obs.obstacle_cells`` are marked, and every other cell whose centre lies within
``SensingParams.sensing_radius_m`` of the robot (the sensor's own criterion) is marked free.

Safe step (the middleware's collision guard, applied equally to the shoal brain): a command whose end point or
segment midpoint falls in a remembered obstacle cell (cell of a point = its rounded coordinates) or outside the
world [0, W-1] x [0, H-1] is replaced by the axis slide (the x or the y component of the move alone, larger
component tried first) that is safe, else by a stop (speed 0). When no open target is known the robot stops
(the mission is over for it).
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np
from scipy import ndimage

from agent.core.params import BrainParams
from wire.physics import Physics
from agent.core.percept import Command, Observation

__all__ = ["FiraBrain", "safe_command", "prioritized_sum"]

_EPS_M = 1e-9
_LABEL_STRUCTURE = np.ones((3, 3), dtype=bool)  # 8-connected obstacle objects


def prioritized_sum(vectors: list[np.ndarray], budget: float) -> np.ndarray:
    """Reynolds prioritised acceleration allocation (algorithms.md §1.3): accumulate the vectors in priority
    order while |F| fits the remaining ``budget``; the first that does not is scaled to the remainder and the
    accumulation stops."""
    acc = np.zeros(2, dtype=np.float64)
    left = float(budget)
    for F in vectors:
        n = float(np.hypot(F[0], F[1]))
        if n <= left:
            acc += F
            left -= n
        else:
            if n > 0.0:
                acc += F * (left / n)
            break
    return acc


def _blocked(x_m: float, y_m: float, grid: np.ndarray) -> bool:
    W, H = grid.shape
    if not (0.0 <= x_m <= W - 1 and 0.0 <= y_m <= H - 1):
        return True
    return bool(grid[int(round(x_m)), int(round(y_m))])


def _move_ok(x_m: float, y_m: float, dx_m: float, dy_m: float, grid: np.ndarray) -> bool:
    return not (_blocked(x_m + dx_m, y_m + dy_m, grid) or _blocked(x_m + 0.5 * dx_m, y_m + 0.5 * dy_m, grid))


def safe_command(x_m: float, y_m: float, heading_rad: float, speed_mps: float, dt_s: float,
                 known_obstacles: np.ndarray) -> Command:
    """The collision guard: ``Command(heading, speed)`` if the move's end point and midpoint are in the world
    [0, W-1] x [0, H-1] (W, H = ``known_obstacles.shape``) and not in a known obstacle cell; otherwise the safe
    axis slide (x or y component alone, the larger first), otherwise a stop ``Command(heading, 0)``."""
    step_m = speed_mps * dt_s
    dx, dy = step_m * math.cos(heading_rad), step_m * math.sin(heading_rad)
    if step_m <= 0.0 or _move_ok(x_m, y_m, dx, dy, known_obstacles):
        return Command(heading_rad, speed_mps)
    slides = [(abs(dx), dx, 0.0), (abs(dy), 0.0, dy)]
    slides.sort(key=lambda s: -s[0])  # stable: x first on equal components
    for mag, sx, sy in slides:
        if mag <= _EPS_M:
            continue
        if _move_ok(x_m, y_m, sx, sy, known_obstacles):
            return Command(math.atan2(sy, sx), mag / dt_s)
    return Command(heading_rad, 0.0)


class FiraBrain:
    """One FIRA robot (module docstring). ``step`` maps an ``Observation`` to a ``Command``; the only state is
    the obstacle and target memory, the wander phase and the previous heading."""

    def __init__(self, robot_id: int, params: BrainParams, world_size_cells: tuple[int, int], dt_s: float,
                 rng: np.random.Generator, *, physics: Physics = Physics(), foraging_reading: str = "unit"):
        if foraging_reading not in ("unit", "literal"):
            raise ValueError("foraging_reading must be 'unit' or 'literal'")
        self.robot_id = int(robot_id)
        self.params = params
        self.fp = params.fira
        self.v_max_mps = float(physics.V_max_mps)
        self.sensing_radius_m = float(physics.sensing_radius_m)
        self.W, self.H = int(world_size_cells[0]), int(world_size_cells[1])
        self.dt_s = float(dt_s)
        self.rng = rng
        self.foraging_reading = foraging_reading
        self.obstacle_memory = np.zeros((self.W, self.H), dtype=bool)
        self._objects_dirty = False
        self._obj_cells = np.zeros((0, 2), dtype=np.float64)  # remembered obstacle cells sorted by object
        self._obj_starts = np.zeros(0, dtype=np.int64)  # start index of each object in _obj_cells
        self.known_targets: dict[int, tuple[float, float]] = {}
        self.foraged: set[int] = set()
        self.wander_phase_rad = float(rng.uniform(-math.pi, math.pi))
        self.heading_rad: Optional[float] = None
        k = int(math.ceil(self.sensing_radius_m))
        ox, oy = np.meshgrid(np.arange(-k, k + 1), np.arange(-k, k + 1), indexing="ij")
        self._disk_offsets = np.stack([ox.ravel(), oy.ravel()], axis=1)

    # -- memory -----------------------------------------------------------------------------------------
    def _update_obstacle_memory(self, obs: Observation) -> None:
        cx, cy = int(round(obs.x_m)), int(round(obs.y_m))
        cells = self._disk_offsets + np.array([cx, cy])
        inside = (cells[:, 0] >= 0) & (cells[:, 0] < self.W) & (cells[:, 1] >= 0) & (cells[:, 1] < self.H)
        cells = cells[inside]
        r2 = (cells[:, 0] - obs.x_m) ** 2 + (cells[:, 1] - obs.y_m) ** 2
        cells = cells[r2 <= self.sensing_radius_m ** 2]  # the sensor's own range criterion
        sensed = np.zeros(cells.shape[0], dtype=bool)
        oc = np.asarray(obs.obstacle_cells, dtype=np.int64).reshape(-1, 2)
        new = self.obstacle_memory.copy()
        new[cells[:, 0], cells[:, 1]] = sensed  # everything in range not reported is free
        if oc.size:
            ok = (oc[:, 0] >= 0) & (oc[:, 0] < self.W) & (oc[:, 1] >= 0) & (oc[:, 1] < self.H)
            oc = oc[ok]
            new[oc[:, 0], oc[:, 1]] = True
        if not np.array_equal(new, self.obstacle_memory):
            self.obstacle_memory = new
            self._objects_dirty = True

    def _refresh_objects(self) -> None:
        if not self._objects_dirty:
            return
        self._objects_dirty = False
        labels, n = ndimage.label(self.obstacle_memory, structure=_LABEL_STRUCTURE)
        xs, ys = np.nonzero(labels)
        lab = labels[xs, ys]
        order = np.argsort(lab, kind="stable")
        self._obj_cells = np.stack([xs[order], ys[order]], axis=1).astype(np.float64)
        lab = lab[order]
        self._obj_starts = np.searchsorted(lab, np.arange(1, n + 1)).astype(np.int64)

    def _update_targets(self, obs: Observation) -> None:
        for t in obs.targets:
            if not t.open:
                self.foraged.add(int(t.id))
            self.known_targets[int(t.id)] = (float(t.x_m), float(t.y_m))

    # -- behaviours -------------------------------------------------------------------------------------
    def _foraging(self, p: np.ndarray) -> np.ndarray:
        fp = self.fp
        F = np.zeros(2)
        for tid in sorted(self.known_targets):
            if tid in self.foraged:
                continue
            rho = np.asarray(self.known_targets[tid]) - p  # static targets: P_t v_j = 0
            D = float(np.hypot(rho[0], rho[1]))
            if D <= _EPS_M:
                continue
            if self.foraging_reading == "unit":
                F += (rho / D) * (fp.fira_D_f / D)  # eq. 20, unit bearing: pull D_f / D
            else:
                F += rho * (fp.fira_D_f / D)  # eq. 20 literal: relative position x D_f / D
        return fp.fira_C_f * F

    def _obstacle(self, p: np.ndarray) -> np.ndarray:
        self._refresh_objects()
        if self._obj_cells.shape[0] == 0:
            return np.zeros(2)
        c = self._obj_cells
        nearest = np.clip(p, c - 0.5, c + 0.5)  # nearest point of each cell square
        diff = nearest - p
        d = np.hypot(diff[:, 0], diff[:, 1])
        F = np.zeros(2)
        ends = np.append(self._obj_starts[1:], c.shape[0])
        for s, e in zip(self._obj_starts, ends):
            k = s + int(np.argmin(d[s:e]))
            D = float(d[k])
            if D > _EPS_M:
                omega_hat = diff[k] / D
            else:  # on the boundary: push away from the cell centre
                v = c[k] - p
                nv = float(np.hypot(v[0], v[1]))
                omega_hat = v / nv if nv > _EPS_M else np.zeros(2)
                D = _EPS_M
            F += -omega_hat * (self.fp.fira_D_o / D)  # eq. 21, fully connected
        return self.fp.fira_C_o * F

    def _flocking(self, p: np.ndarray, obs: Observation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        fp = self.fp
        Fs = np.zeros(2)
        headings = []
        coh = []
        for nb in obs.neighbours:
            if nb.robot_id == self.robot_id:
                continue
            u = np.array([math.cos(nb.heading_rad), math.sin(nb.heading_rad)])
            q = np.array([nb.x_m, nb.y_m]) + self.v_max_mps * fp.fira_P_t_s * u  # predicted position
            dv = q - p
            d = float(np.hypot(dv[0], dv[1]))
            if _EPS_M < d < fp.fira_R_s_m:
                Fs += -(dv / d) / (d * d)
            if d < fp.fira_R_a_m:
                headings.append(u)
            if d < fp.fira_R_c_m:
                coh.append(q)
        Fs *= fp.fira_C_s
        Fa = fp.fira_C_a * np.mean(headings, axis=0) if headings else np.zeros(2)
        Fc = np.zeros(2)
        if coh:
            v = np.mean(coh, axis=0) - p
            n = float(np.hypot(v[0], v[1]))
            if n > _EPS_M:
                Fc = fp.fira_C_c * v / n
        return Fs, Fa, Fc

    # -- the brain --------------------------------------------------------------------------------------
    def step(self, obs: Observation) -> Command:
        """One control tick: update memories, sum the prioritised behaviours, constant speed V_max, safe step."""
        if self.heading_rad is None:
            self.heading_rad = float(obs.heading_rad)
        self._update_obstacle_memory(obs)
        self._update_targets(obs)
        self.wander_phase_rad += float(self.rng.normal(0.0, self.fp.fira_sigma_w_rad))
        if all(t in self.foraged for t in self.known_targets):
            return Command(self.heading_rad, 0.0)
        p = np.array([obs.x_m, obs.y_m], dtype=np.float64)
        Fo = self._obstacle(p)
        Fs, Fa, Fc = self._flocking(p, obs)
        Ff = self._foraging(p)
        Fw = self.fp.fira_C_w * np.array([math.cos(self.wander_phase_rad), math.sin(self.wander_phase_rad)])
        acc = prioritized_sum([Fo, Fs, Ff, Fa, Fc, Fw], self.fp.fira_budget_M)
        if float(np.hypot(acc[0], acc[1])) > 0.0:
            self.heading_rad = math.atan2(acc[1], acc[0])
        return safe_command(obs.x_m, obs.y_m, self.heading_rad, self.v_max_mps, self.dt_s, self.obstacle_memory)

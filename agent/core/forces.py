"""Command neurons, virtual forces, self-adaptive weights and the speed map (Li & Yang 2024,
eqs. 12-19 and Algorithm 2, read as in algorithms.md §2.3 and §5 items 15-22).

Activity arrays are indexed ``[x, y]`` (``agent/core/binn.py``); a command neuron is returned as
an array index; the caller converts it to a world cell (cell (i, j) is the 1 m square centred on
(i, j)) and positions are metres. Pure functions, deterministic: ties go to the first candidate in
the fixed order ``NEIGHBOUR_OFFSETS`` (current cell first for eq. 12).
"""

from __future__ import annotations

import math
import operator
from typing import Optional, Sequence, Tuple

import numpy as np

__all__ = [
    "NEIGHBOUR_OFFSETS",
    "attract_command",
    "repel_command",
    "attractive_force",
    "repulsive_force",
    "resultant_force",
    "negative_neighbour_sum",
    "mean_distance_m",
    "adapt_alpha",
    "speed_heading",
]

#: Fixed order of the 8 neighbours (E, N, W, S, NE, NW, SW, SE) used for every tie-break.
NEIGHBOUR_OFFSETS = np.array(
    [(1, 0), (0, 1), (-1, 0), (0, -1), (1, 1), (-1, 1), (-1, -1), (1, -1)], dtype=np.int64)


_OFFSETS = tuple((int(dx), int(dy)) for dx, dy in NEIGHBOUR_OFFSETS)
_IN_BLOCK = operator.itemgetter(*[(dx + 1) * 3 + (dy + 1) for dx, dy in _OFFSETS])  # of a flat 3x3 block


def _neighbours(activity: np.ndarray, index: Tuple[int, int]) -> Tuple[Sequence[Tuple[int, int]], Sequence[float]]:
    """(offsets, values) of the in-array 8 neighbours of ``index`` in fixed order: offsets from
    ``index`` and the activity's float64 values as Python floats (at most 8 of them, where numpy's
    per-call cost is most of the work). Activity is finite (ζ in [-D, B])."""
    nx, ny = activity.shape
    i0, j0 = int(index[0]), int(index[1])
    if 0 < i0 < nx - 1 and 0 < j0 < ny - 1:  # all 8: one 3x3 block
        return _OFFSETS, _IN_BLOCK(activity[i0 - 1:i0 + 2, j0 - 1:j0 + 2].ravel().tolist())
    offsets = [(dx, dy) for dx, dy in _OFFSETS if 0 <= i0 + dx < nx and 0 <= j0 + dy < ny]
    item = activity.item
    return offsets, [item(i0 + dx, j0 + dy) for dx, dy in offsets]


def attract_command(activity: np.ndarray, index: Tuple[int, int]) -> Optional[Tuple[int, int]]:
    """Eq. 12 (§5 item 15): the attractive command neuron P_att = argmax of ζ over the current
    cell ``index`` and its 8 neighbours. Returns None when the current cell wins (ties included:
    the current cell comes first), i.e. the robot is at the activity peak and f_A = 0."""
    offsets, vals = _neighbours(activity, index)
    best = -1
    for k, v in enumerate(vals):  # the first of equal maxima
        if best < 0 or v > vals[best]:
            best = k
    i, j = int(index[0]), int(index[1])
    if best < 0 or not vals[best] > activity.item(i, j):
        return None
    return i + offsets[best][0], j + offsets[best][1]


def repel_command(activity: np.ndarray, index: Tuple[int, int]) -> Optional[Tuple[int, int]]:
    """Eq. 15: the repulsive command neuron P_rep = argmin of ζ over the 8 neighbours of
    ``index`` with ζ >= 0 (never an obstacle). None when no neighbour qualifies (f_R = 0)."""
    offsets, vals = _neighbours(activity, index)
    best = -1
    for k, v in enumerate(vals):  # the first of equal minima
        if v >= 0.0 and (best < 0 or v < vals[best]):
            best = k
    if best < 0:
        return None
    return int(index[0]) + offsets[best][0], int(index[1]) + offsets[best][1]


def _unit_times(gain: float, target_xy: Sequence[float], pos_xy: Sequence[float]) -> np.ndarray:
    d = np.array([float(target_xy[0]) - float(pos_xy[0]), float(target_xy[1]) - float(pos_xy[1])])
    n = math.hypot(d[0], d[1])
    if n == 0.0:
        return np.zeros(2)
    return d * (gain / n)


def attractive_force(p_att_xy_m: Optional[Sequence[float]], p_c_xy_m: Sequence[float],
                     C_A: float) -> np.ndarray:
    """Eq. 13 (§5 item 16): f_A = C_A (P_att - P_c)/||P_att - P_c||, P_att the command neuron's
    cell centre (m), P_c the robot's continuous position (m). Zero if P_att is None (eq. 12 said
    "stay") or coincides with P_c."""
    if p_att_xy_m is None:
        return np.zeros(2)
    return _unit_times(C_A, p_att_xy_m, p_c_xy_m)


def repulsive_force(p_rep_xy_m: Optional[Sequence[float]], p_c_xy_m: Sequence[float], C_R: float,
                    neighbour_distances_m: Sequence[float], R_d_m: float) -> np.ndarray:
    """Eq. 16 (§5 item 17): f_R = C_R (P_rep - P_c)/||P_rep - P_c|| if any neighbour robot is at
    distance 0 < D <= R_d, else 0 (also 0 if P_rep is None)."""
    if p_rep_xy_m is None:
        return np.zeros(2)
    d = np.asarray(neighbour_distances_m, dtype=np.float64)
    if not ((d > 0.0) & (d <= R_d_m)).any():
        return np.zeros(2)
    return _unit_times(C_R, p_rep_xy_m, p_c_xy_m)


def resultant_force(alpha_A: float, f_A: np.ndarray, f_R: np.ndarray) -> np.ndarray:
    """Eq. 17 (§5 item 18): F = α_A f_A + α_R f_R with α_R = 1 - α_A (a forager has exactly one
    attractive term, toward its pilot)."""
    return alpha_A * np.asarray(f_A, dtype=np.float64) + (1.0 - alpha_A) * np.asarray(f_R, dtype=np.float64)


def negative_neighbour_sum(activity: np.ndarray, index: Tuple[int, int]) -> float:
    """Σ_{l in 8 neighbours of index} [ζ_l]^- (eq. 18), [a]^- = max(-a, 0). Summed as numpy's
    ``sum`` of the 8-vector did (so the same bits): 0.0 + its pairwise tree of all 8, else (a
    patch edge: fewer) one after another from 0.0."""
    _, vals = _neighbours(activity, index)
    r = [-v if v < 0.0 else 0.0 for v in vals]
    if len(r) == 8:
        return 0.0 + (((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7])))
    total = 0.0
    for x in r:
        total += x
    return total


def mean_distance_m(pos_xy_m: Sequence[float], others_xy_m: np.ndarray) -> float:
    """Avr(i) of eq. 18: mean Euclidean distance from ``pos_xy_m`` to ``others_xy_m`` (k, 2);
    +inf when k = 0 (no neighbour heard: eq. 18 then gives +U). The sum is exactly rounded
    (``math.fsum``), so the result does not depend on the order of the rows."""
    o = np.asarray(others_xy_m, dtype=np.float64).reshape(-1, 2)
    if o.shape[0] == 0:
        return math.inf
    return math.fsum(np.hypot(o[:, 0] - pos_xy_m[0], o[:, 1] - pos_xy_m[1]).tolist()) / o.shape[0]


def adapt_alpha(alpha_A: float, avr_m: float, neg_sum: float, R_d_m: float, kappa_m: float,
                U: float) -> float:
    """Eq. 18 / Algorithm 2 (§5 items 20-21): Δ = +U if Avr + κ Σ[ζ_l]^- > R_d else -U;
    returns clip(α_A + Δ, 0, 1) (α_R = 1 - α_A). U is the stride of one control tick
    (``U_per_s * dt_s``)."""
    delta = U if (avr_m + kappa_m * neg_sum) > R_d_m else -U
    return min(max(alpha_A + delta, 0.0), 1.0)


def speed_heading(F: np.ndarray, V_max_mps: float, default_heading_rad: float) -> Tuple[float, float]:
    """Eq. 19 (§5 item 22): (heading θ = atan2(F_y, F_x), speed v = (2/π) arctan(|F|) V_max).
    A zero force gives (default_heading_rad, 0.0)."""
    fx, fy = float(F[0]), float(F[1])
    mag = math.hypot(fx, fy)
    if mag == 0.0:
        return float(default_heading_rad), 0.0
    return math.atan2(fy, fx), (2.0 / math.pi) * math.atan(mag) * V_max_mps

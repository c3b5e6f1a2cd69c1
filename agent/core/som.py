"""SOM sub-grouping (Li & Yang 2024, eqs. 4-6) as specified in ``docs/algorithms.md`` §3.2.

Reading (algorithms.md §3.2/§3.4): the *targets* are the inputs, presented once per epoch in
``rng.permutation`` order; there is one output neuron per robot whose 2-D weight ``V_i`` is a virtual
copy of the robot's position (robots do not move while the SOM runs). For a presented target T_h:

* eq. 4  winner w = the free neuron nearest to T_h (Euclidean; ties -> lowest robot id);
* eq. 5  neighbourhood f(d_j, G) = exp(-d_j^2 / G(t)^2) if d_j < r else 0, d_j = |V_j - V_w| (workspace
         distance between weights), G(t) = (1 - alpha)^t G_0;
* eq. 6  V_j <- V_j + gamma f(d_j, G) (T_h - V_j); snap V_j <- T_h and *lock* j to h when |T_h - V_j| <= d_f
         (d_f = ``SensingParams.capture_radius_m`` replaces the paper's unused eta, §5 item 8).

Guards (§3.2): (a) a neuron wins at most once per epoch and earlier winners of the epoch are excluded from
later neighbourhoods; (b) a snapped neuron is locked (never moves again, never wins again). Locked targets are
no longer presented. Two further guards make "no empty group when m >= q" a guarantee rather than a
statistical fact (both are inert in ordinary cases):

* (c) *reserve*: a **neighbour** (not the winner) may lock only if enough free neurons remain for the targets
  that still lack a locked neuron (it is still moved and, if within d_f, snapped, but stays free). Without it,
  robots that all start within d_f of one target would all lock to it and leave the others empty.
* (d) *forced lock*: if the epoch cap ``som_t_max`` is reached with a target still unlocked, the free neuron
  nearest to it (ties lowest id) is snapped to it and locked, targets handled in sorted id order.

Stopping rule (§3.4 item 7): all targets locked and max weight change < eps, or t_max epochs. Once every target
is locked no target is presented any more, so all later epochs are no-ops; we stop at the end of the epoch in
which the last target was locked (``epochs_run`` counts the epochs that presented at least one target).

Partition: group(i) = the target i is locked to, else the target nearest to i's *final weight* (ties lowest
target id). Pilot per group (``SomParams.pilot_choice``): ``"random"`` = ``rng.choice`` over the group's members
sorted by id, groups handled in sorted target-id order (the paper's "randomly selected"); ``"first_locked"`` =
the first neuron locked to the target; ``"nearest"`` (the ``tuned`` preset, docs/algorithms.md §9) = the member
whose robot (not weight) is nearest to the target, Euclidean (ties lowest id): the start a pilot's field
route begins from is the shortest its group has, as far as the census knows (it holds positions, not obstacles).

Special cases:
* one target (q = 1): no division (the paper: "robots bypass group division"); every robot is in the group;
  the pilot is drawn as above, with ``"first_locked"`` and ``"nearest"`` meaning the robot nearest to the
  target (the neuron that would win it first). ``epochs_run`` = 0.
* fewer robots than targets (0 < m < q): no SOM; each robot is assigned to a distinct target greedily (repeatedly
  the globally closest (robot, target) pair among the unassigned ones, ties by robot id then target id); it is its
  group's pilot; the remaining targets have no group (absent from ``pilot_of``).
* no target or no robot: an empty grouping.

Everything is a pure function of the inputs: robot and target ids are iterated in sorted order, the only
randomness is the ``rng`` argument, arithmetic is float64.
"""

from __future__ import annotations

import hashlib
import math
import struct
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from agent.core.params import SomParams

__all__ = ["Grouping", "som_partition", "som_rng", "SOM_RNG_TAG"]

SOM_RNG_TAG = 0x50  # first spawn-key word of the SOM's per-epoch RNG stream


@dataclass(frozen=True)
class Grouping:
    """Result of the SOM: who forages which target and who pilots each group.

    ``group_of``: robot id -> target id of its group. ``pilot_of``: target id -> pilot robot id (one entry per
    non-empty group). ``epochs_run``: SOM epochs that presented at least one target. ``weights_m``: final SOM
    weight V_i (metres) per robot id. ``locked_to``: robot id -> target id for the neurons that snapped to a
    target (eq. 6, first case). ``weights_m`` and ``locked_to`` are diagnostics: they are *not* part of the
    ``digest`` and do not take part in equality.
    """

    group_of: dict[int, int]
    pilot_of: dict[int, int]
    epochs_run: int
    weights_m: dict[int, tuple[float, float]] = field(default_factory=dict, compare=False)
    locked_to: dict[int, int] = field(default_factory=dict, compare=False)

    def members(self, target_id: int) -> tuple[int, ...]:
        """The robot ids of the group foraging ``target_id``, sorted (empty if there is none)."""
        return tuple(sorted(r for r, t in self.group_of.items() if t == target_id))

    def digest(self) -> int:
        """Stable unsigned 64-bit hash of (group_of, pilot_of): blake2b (8-byte digest) of a canonical
        little-endian int64 encoding of both maps sorted by key. Same value in every process and platform."""
        h = hashlib.blake2b(digest_size=8, person=b"shoal-grouping")
        h.update(struct.pack("<q", len(self.group_of)))
        for r in sorted(self.group_of):
            h.update(struct.pack("<qq", r, self.group_of[r]))
        h.update(struct.pack("<q", len(self.pilot_of)))
        for t in sorted(self.pilot_of):
            h.update(struct.pack("<qq", t, self.pilot_of[t]))
        return int.from_bytes(h.digest(), "little")


def som_rng(run_seed: int, epoch: int) -> np.random.Generator:
    """The RNG of grouping epoch ``epoch`` of run ``run_seed``:
    ``default_rng(SeedSequence(run_seed, spawn_key=(0x50, epoch)))``. Every robot derives the same stream, so
    the replicated SOM (algorithms.md §3.6 (i)) yields the same grouping everywhere."""
    return np.random.default_rng(np.random.SeedSequence(int(run_seed), spawn_key=(SOM_RNG_TAG, int(epoch))))


def _distance(a: np.ndarray, b: np.ndarray) -> float:
    """|a - b| of two 2-vectors, bit for bit ``float(np.linalg.norm(a - b))`` (which is
    ``sqrt(d.dot(d))``; both square roots are correctly rounded) without its dispatch."""
    d = a - b
    return math.sqrt(d.dot(d))


def _within(points: np.ndarray, centre: np.ndarray, radius: float, ids: np.ndarray) -> np.ndarray:
    """``ids`` (in order) of the rows of ``points`` that may lie closer than ``radius`` to
    ``centre`` by ``_distance``: a superset, from squared distances computed in one go with a
    margin of 1e-9 relative (their rounding, and ``_distance``'s, are ~1e-16), so every id left
    out has ``_distance >= radius``."""
    d = points - centre
    return ids[np.einsum("ij,ij->i", d, d) < radius * radius * (1.0 + 1e-9)]


def _pick_pilot(members: tuple[int, ...], rng: np.random.Generator) -> int:
    return int(rng.choice(np.asarray(members, dtype=np.int64)))


def _nearest_member(members: Sequence[int], positions: Mapping[int, tuple[float, float]],
                    target_xy: Sequence[float]) -> int:
    """The member nearest to the target (Euclidean; ties lowest id): ``pilot_choice = "nearest"``."""
    return min(members, key=lambda r: (math.hypot(positions[r][0] - target_xy[0], positions[r][1] - target_xy[1]), r))


def som_partition(
    robot_positions: Mapping[int, tuple[float, float]],
    targets: Mapping[int, tuple[float, float]],
    params: SomParams,
    capture_radius_m: float,
    rng: np.random.Generator,
) -> Grouping:
    """Partition the robots into one group per target with the SOM of eqs. 4-6 (module docstring).

    ``robot_positions``: robot id -> (x_m, y_m); ``targets``: target id -> (x_m, y_m); ``capture_radius_m`` is
    d_f, the snap/lock threshold of eq. 6. The rng is consumed as: one ``permutation`` per epoch, then one
    ``choice`` per group (sorted target ids) when ``pilot_choice == "random"``.
    Guarantee: if m >= q >= 1 every target has a non-empty group and a locked neuron whose final weight is the
    target itself.
    """
    rids = sorted(int(r) for r in robot_positions)
    tids = sorted(int(t) for t in targets)
    m, q = len(rids), len(tids)
    P = np.array([robot_positions[r] for r in rids], dtype=np.float64).reshape(m, 2)
    T = np.array([targets[t] for t in tids], dtype=np.float64).reshape(q, 2)
    d_f = float(capture_radius_m)

    if m == 0 or q == 0:
        return Grouping({}, {}, 0, {r: (float(x), float(y)) for r, (x, y) in zip(rids, P)}, {})

    if m < q:  # greedy distinct nearest targets; extra targets stay unassigned
        D = np.linalg.norm(P[:, None, :] - T[None, :, :], axis=2)
        pairs = sorted((float(D[i, h]), i, h) for i in range(m) for h in range(q))
        used_r: set[int] = set()
        used_t: set[int] = set()
        group_of: dict[int, int] = {}
        for _, i, h in pairs:
            if i in used_r or h in used_t:
                continue
            used_r.add(i)
            used_t.add(h)
            group_of[rids[i]] = tids[h]
        pilot_of = {t: r for r, t in group_of.items()}
        return Grouping(group_of, dict(sorted(pilot_of.items())), 0,
                        {r: (float(x), float(y)) for r, (x, y) in zip(rids, P)}, {})

    if q == 1:  # no division: one group
        t0 = tids[0]
        members = tuple(rids)
        if params.pilot_choice == "random":
            pilot = _pick_pilot(members, rng)
        elif params.pilot_choice == "nearest":
            pilot = _nearest_member(members, robot_positions, T[0])
        else:
            d = np.linalg.norm(P - T[0], axis=1)
            pilot = rids[int(np.argmin(d))]  # argmin returns the lowest index on ties
        return Grouping({r: t0 for r in rids}, {t0: pilot}, 0,
                        {r: (float(x), float(y)) for r, (x, y) in zip(rids, P)}, {})

    gamma, G0, alpha = params.som_gamma, params.som_G0_m, params.som_alpha
    r_nb = params.som_r_m  # som_eps_m: see the stopping rule in the module docstring
    V = P.copy()  # weights V_i, initialised to the robot positions
    lock = np.full(m, -1, dtype=np.int64)  # index of the target a neuron is locked to, -1 = free
    lock_order: list[list[int]] = [[] for _ in range(q)]  # neurons locked to each target, in lock order
    epochs = 0

    for t in range(params.som_t_max):
        open_h = [h for h in range(q) if not lock_order[h]]
        if not open_h:
            break
        epochs += 1
        G = (1.0 - alpha) ** t * G0
        won = np.zeros(m, dtype=bool)
        order = rng.permutation(np.asarray(open_h, dtype=np.int64))
        for k, h in enumerate(order):
            h = int(h)
            free = lock < 0
            cand = np.flatnonzero(free & ~won)
            if cand.size == 0:  # cannot happen thanks to guard (c); kept for safety
                continue
            dist = np.linalg.norm(T[h] - V[cand], axis=1)  # eq. 4 for the presented target
            w = int(cand[int(np.argmin(dist))])  # ties: lowest index = lowest robot id
            won[w] = True
            Vw = V[w].copy()
            later_open = sum(1 for hh in order[k + 1:] if not lock_order[int(hh)])
            others_open = sum(1 for hh in range(q) if hh != h and not lock_order[hh])
            nbrs = np.concatenate(([w], np.flatnonzero((lock < 0) & ~won)))
            for j in _within(V[nbrs], Vw, r_nb, nbrs).tolist():  # the others have d_j >= r: no move
                d_j = _distance(V[j], Vw)  # eq. 5: workspace distance between weights
                if d_j >= r_nb:
                    continue
                f_j = math.exp(-(d_j * d_j) / (G * G))
                if f_j <= 0.0:
                    continue
                V[j] = V[j] + gamma * f_j * (T[h] - V[j])  # eq. 6, second case
                if _distance(T[h], V[j]) <= d_f:  # eq. 6, first case: snap
                    V[j] = T[h]
                    if j != w:  # guard (c): keep enough free neurons for the targets still open
                        free_now = lock < 0
                        free_after = int(np.count_nonzero(free_now)) - 1
                        free_unwon_after = int(np.count_nonzero(free_now & ~won)) - 1
                        if free_after < others_open or free_unwon_after < later_open:
                            continue
                    lock[j] = h  # guard (b)
                    lock_order[h].append(j)
        # Stopping rule: once all targets are locked nothing is presented any more, so the next epoch
        # would change no weight (max change 0 < eps): stop now (checked at the top of the loop).

    for h in range(q):  # guard (d): forced lock at the epoch cap
        if not lock_order[h]:
            cand = np.flatnonzero(lock < 0)
            dist = np.linalg.norm(T[h] - V[cand], axis=1)
            j = int(cand[int(np.argmin(dist))])
            V[j] = T[h]
            lock[j] = h
            lock_order[h].append(j)

    group_idx = np.empty(m, dtype=np.int64)
    for i in range(m):
        if lock[i] >= 0:
            group_idx[i] = lock[i]
        else:
            group_idx[i] = int(np.argmin(np.linalg.norm(T - V[i], axis=1)))
    group_of = {rids[i]: tids[int(group_idx[i])] for i in range(m)}
    pilot_of: dict[int, int] = {}
    for h in range(q):
        members = tuple(rids[i] for i in range(m) if group_idx[i] == h)
        if params.pilot_choice == "random":
            pilot_of[tids[h]] = _pick_pilot(members, rng)
        elif params.pilot_choice == "nearest":
            pilot_of[tids[h]] = _nearest_member(members, robot_positions, T[h])
        else:
            pilot_of[tids[h]] = rids[lock_order[h][0]]
    return Grouping(
        group_of,
        pilot_of,
        epochs,
        {rids[i]: (float(V[i, 0]), float(V[i, 1])) for i in range(m)},
        {rids[i]: tids[int(lock[i])] for i in range(m) if lock[i] >= 0},
    )

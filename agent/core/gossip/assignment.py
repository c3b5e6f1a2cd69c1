"""The assignment of an epoch: the core's seeded SOM over the epoch's snapshot.

Contract. ``central_assignment`` is a pure function of (epoch, positions, parameters, run seed):
every member of a complete census computes it over the same inputs and so holds the same groups
and pilots; tests and ``shoal bench gossip`` use it as the oracle. docs/gossip.md §3 and
docs/algorithms.md §3.6.
"""

from __future__ import annotations

from agent.core.epoch import epoch_id
from agent.core.gossip.epochs import EpochRecord
from agent.core.params import BrainParams
from agent.core.robot import Assignment
from agent.core.som import som_partition, som_rng
from wire.physics import Physics


def central_assignment(epoch: EpochRecord, positions: dict[int, tuple[float, float]], params: BrainParams,
                       run_seed: int, physics: Physics = Physics()) -> Assignment:  # noqa: B008 (frozen)
    """The SOM over an epoch's snapshot ``positions`` (robot -> metres): what every member computes,
    and the oracle of tests."""
    if not epoch.targets:
        return Assignment(epoch.epoch, {}, {})
    # the SOM's seed is (counter, lowest member): the same for every member, and independent of
    # which member happened to start the census (a race in real time)
    seed = epoch_id(epoch.counter, min(positions))
    grouping = som_partition(positions, {t[0]: (t[1], t[2]) for t in epoch.targets}, params.som,
                             physics.capture_radius_m, som_rng(run_seed, seed))
    return Assignment(epoch.epoch, dict(grouping.group_of), dict(grouping.pilot_of))

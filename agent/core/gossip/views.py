"""Views: the SOM input of an assigned epoch, the base a delta census runs over.

Contract. A ``View`` is deterministic: every robot that computed the same assignment holds an
equal view under the same ``view_id``. ``ViewCache`` keeps the last few views a robot may need
as a base and never drops a view it is told to protect. docs/gossip.md §4.
"""

from __future__ import annotations

import hashlib
import struct
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cached_property
from typing import Annotated

from agent.core.gossip.schema import CM_XY, COUNT, ROBOT, ROBOT_IDS, Rows, gossip_record

Position = tuple[float, float]

VIEWS_KEPT = 4  # views of the last assigned epochs kept as bases of delta censuses


def view_id(snapshot_tick: int, lowest_member: int, base: int) -> int:
    """The id of the view an assignment computes (32 bits: a robot holds a handful of views at a
    time, so a clash is a one-in-a-billion event per census): the same for every epoch that settles
    the same census (concurrent epochs of one snapshot, whichever initiator won), since their
    members, positions and adjacency are the same; ``base`` is the view a delta census ran over
    (-1 for a full census), because positions come from it."""
    h = hashlib.blake2b(struct.pack("<qqq", snapshot_tick, lowest_member, base), digest_size=4)
    return int.from_bytes(h.digest(), "little")


@gossip_record(layout=("view_id", "born_tick", Rows("members", "positions", "nbrs")))
@dataclass(frozen=True)
class View:
    """The SOM input of an assigned epoch: ``members`` (sorted), their ``positions`` in metres and
    whom each heard at the epoch's snapshot (``nbrs``), aligned with ``members``. ``born_tick``:
    the snapshot tick of the full census its oldest positions come from. ``view_id``: see
    ``view_id``. Wire: ``[view_id, born_tick, [[robot, x_cm, y_cm, [nbrs...]]...]]``, one row a
    member (at least one)."""

    view_id: Annotated[int, COUNT]
    members: Annotated[tuple[int, ...], ROBOT]
    positions: Annotated[tuple[Position, ...], CM_XY]
    nbrs: Annotated[tuple[tuple[int, ...], ...], ROBOT_IDS]
    born_tick: Annotated[int, COUNT]

    @cached_property
    def _maps(self) -> tuple[dict[int, Position], dict[int, tuple[int, ...]]]:
        return dict(zip(self.members, self.positions)), dict(zip(self.members, self.nbrs))

    def position_of(self) -> dict[int, Position]:
        """member -> position; built once and shared: read-only by contract."""
        return self._maps[0]

    def nbrs_of(self) -> dict[int, tuple[int, ...]]:
        """member -> adjacency; built once and shared: read-only by contract."""
        return self._maps[1]


class ViewCache:
    """The views I hold, by id; the oldest beyond ``VIEWS_KEPT`` are dropped as new ones come."""

    def __init__(self) -> None:
        self._views: dict[int, View] = {}  # in the order they were first kept (oldest first)

    def __contains__(self, vid: int) -> bool:
        return vid in self._views

    def get(self, vid: int) -> View | None:
        return self._views.get(vid)

    def keep(self, view: View, protected: Iterable[int]) -> None:
        """Hold ``view``; drop the oldest beyond ``VIEWS_KEPT``, never ``view`` nor a ``protected``
        id (my grouping's view, the bases of my epoch and of the one offered to me)."""
        self._views[view.view_id] = view
        keep = {view.view_id, *protected}
        for vid in list(self._views)[:-VIEWS_KEPT]:
            if vid not in keep:
                del self._views[vid]

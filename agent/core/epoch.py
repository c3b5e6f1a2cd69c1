"""Epoch ids: ``epoch = counter << EPOCH_SHIFT | initiator`` (-1: no epoch).

The counter orders epochs (a robot's newer epoch has a higher counter); the initiator's low 16
bits keep the epochs that the two sides of a partition start with the same counter apart.
"""

from __future__ import annotations

EPOCH_SHIFT = 16
_INITIATOR_MASK = (1 << EPOCH_SHIFT) - 1


def epoch_id(counter: int, initiator: int) -> int:
    return (counter << EPOCH_SHIFT) | (initiator & _INITIATOR_MASK)


def epoch_counter(epoch: int) -> int:
    """The counter of an epoch id; -1 for no epoch (-1)."""
    return epoch >> EPOCH_SHIFT if epoch >= 0 else -1


def epoch_initiator(epoch: int) -> int:
    """The low 16 bits of the initiating robot's id; -1 for no epoch."""
    return epoch & _INITIATOR_MASK if epoch >= 0 else -1


def format_epoch(epoch: int) -> str:
    """``counter/r<initiator>`` for people; ``-`` for no epoch."""
    return f"{epoch_counter(epoch)}/r{epoch_initiator(epoch)}" if epoch >= 0 else "-"

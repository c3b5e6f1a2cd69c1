"""Latency histograms that travel in ``Report`` counts and add up across processes.

64 logarithmic bins from 10 us to ~10 s (ratio 10**(6/64) ~ 1.24 per bin); percentiles are read
at bin resolution (within ~12 %). Counts are keys ``lat_bNN`` (another histogram of the same
report: another ``prefix``, e.g. ``dlv_b`` for delivery latency).
"""

from __future__ import annotations

import math
from typing import Iterable, Mapping

BINS = 64
LO_US = 10.0
RATIO = 10 ** (6 / BINS)


def bin_of(us: float) -> int:
    if us <= LO_US:
        return 0
    return min(int(math.log(us / LO_US) / math.log(RATIO)), BINS - 1)


def bin_upper_us(b: int) -> float:
    return LO_US * RATIO ** (b + 1)


class LatencyHistogram:
    def __init__(self) -> None:
        self.counts = [0] * BINS

    def add(self, us: float) -> None:
        self.counts[bin_of(us)] += 1

    def as_counts(self, prefix: str = "lat_b") -> dict[str, int]:
        return {f"{prefix}{b:02d}": n for b, n in enumerate(self.counts) if n}


def merged(reports: Iterable[Mapping[str, int]], prefix: str = "lat_b") -> list[int]:
    total = [0] * BINS
    for r in reports:
        for k, v in r.items():
            if k.startswith(prefix):
                total[int(k[len(prefix):])] += v
    return total


def percentile_ms(counts: list[int], q: float):
    """The q-quantile (0..1) in ms at bin resolution (upper bin edge), None if empty."""
    n = sum(counts)
    if n == 0:
        return None
    rank = q * n
    acc = 0
    for b, c in enumerate(counts):
        acc += c
        if acc >= rank:
            return round(bin_upper_us(b) / 1000.0, 4)
    return round(bin_upper_us(BINS - 1) / 1000.0, 4)

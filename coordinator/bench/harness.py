"""What every ``shoal bench`` shares: its output directory and files, its console lines, its
seeded case streams, its runs and its process pool.

- ``BenchOutput(out_dir)`` creates the directory; ``write_json`` (indented, one trailing newline),
  ``write_text`` and ``write_figure`` (a figure that fails is reported on stderr and the bench
  goes on: a figure must not lose the numbers) write files in it and return their paths;
- ``progress(line)`` prints a console line at once (flushed), for benches that run for minutes;
- ``format_table(columns, rows)``: a fixed-width text table, one ``Column`` per field;
- ``case_rng(seed, *spawn_key)``: the seeded random stream of a case (numpy ``SeedSequence``);
- ``run_case`` runs one scenario quietly into a fresh run directory and returns the error as text
  instead of raising, so the other cases go on; ``run_cases`` maps a worker over jobs in order,
  on a pool of spawned processes when given more than one worker.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import shutil
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Optional, Sequence

import numpy as np

__all__ = ["BenchOutput", "Column", "case_rng", "format_table", "progress", "pyplot", "pool_size", "run_case",
           "run_cases"]


class BenchOutput:
    """A bench's output directory (created with its parents)."""

    def __init__(self, out_dir: Path) -> None:
        self.dir = Path(out_dir)
        self.dir.mkdir(parents=True, exist_ok=True)

    def path(self, name: str) -> Path:
        return self.dir / name

    def write_json(self, name: str, data: Any) -> Path:
        return self.write_text(name, json.dumps(data, indent=2) + "\n")

    def write_text(self, name: str, text: str) -> Path:
        path = self.path(name)
        path.write_text(text)
        return path

    def write_figure(self, name: str, draw: Callable[[Path], Any]) -> Optional[Path]:
        """``draw(path)`` writes the figure; None (and a line on stderr) if it raised."""
        path = self.path(name)
        try:
            draw(path)
        except Exception as exc:  # a figure must not lose the numbers
            print(f"{name} not written: {exc}", file=sys.stderr)
            return None
        return path


def progress(line: str) -> None:
    """One console line, flushed at once."""
    print(line, flush=True)


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend (files only, no display)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


@dataclass(frozen=True)
class Column:
    """A table column: ``key`` of the row, ``head`` printed above, ``spec`` a format spec whose
    alignment (``<``, ``>``, ``^``; default ``>``) and width hold for the head too, ``sep``
    printed before the column (None: the table's)."""

    key: str
    head: str
    spec: str
    sep: Optional[str] = None

    @property
    def width(self) -> int:
        return max(len(self.head), len(format(0, self.spec)))

    @property
    def align(self) -> str:
        return self.spec[0] if self.spec[:1] in ("<", ">", "^") else ">"

    def fit(self, text: str) -> str:
        return f"{text:{self.align}{self.width}}"


Cell = Callable[[dict, Column], tuple[Any, str]]  # (row, column) -> (value or None, mark after it)


def format_table(columns: Sequence[Column], rows: Iterable[dict], sep: str = " ", cell: Optional[Cell] = None) -> str:
    """The head line and one line per row (lines right-stripped): a value is formatted with its
    column's spec and aligned to the column's width; a missing value (None) prints ``-``; ``cell``
    may give a value and a mark (default: ``row.get(key)``, no mark)."""
    cell = cell or (lambda row, col: (row.get(col.key), ""))

    def line(texts: list[str]) -> str:
        parts = [(sep if c.sep is None else c.sep) * (k > 0) + c.fit(t)
                 for k, (c, t) in enumerate(zip(columns, texts, strict=True))]
        return "".join(parts).rstrip()

    out = [line([c.head for c in columns])]
    for row in rows:
        texts = []
        for c in columns:
            value, mark = cell(row, c)
            texts.append("-" if value is None else format(value, c.spec).strip() + mark)
        out.append(line(texts))
    return "\n".join(out)


def case_rng(seed: int, *spawn_key: int) -> np.random.Generator:
    """The random stream ``SeedSequence(seed, spawn_key)``: a bench names its cases' streams by
    key, so case k does not depend on how many cases run."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=tuple(int(k) for k in spawn_key)))


def run_case(scenario, run_dir: Path, argv: list[str], **run: Any) -> tuple[Path, dict, Optional[str]]:
    """``run_scenario`` (quiet) into ``run_dir``, emptied first; returns (run dir, metrics, None),
    or (run dir, {}, "Type: message") when the run raised."""
    from coordinator.runtime.run import run_scenario

    run_dir = Path(run_dir)
    if run_dir.exists():
        shutil.rmtree(run_dir)
    try:
        run_dir, metrics = run_scenario(scenario, out=run_dir, quiet=True, argv=argv, **run)
    except Exception as exc:  # keep the other cases going; report precisely
        return run_dir, {}, f"{type(exc).__name__}: {exc}"
    return run_dir, metrics, None


def pool_size(requested: Optional[int], jobs: int, most: int = 8) -> int:
    """Workers for ``jobs`` jobs: ``requested``, else the CPU count up to ``most``; at least 1,
    at most ``jobs``."""
    n = requested if requested is not None else min(os.cpu_count() or 1, most)
    return max(1, min(int(n), jobs))


def run_cases(worker: Callable[[Any], Any], jobs: Sequence[Any], workers: int = 1) -> Iterator[Any]:
    """``worker(job)`` for every job, yielded in the jobs' order as they finish; with more than
    one worker on a pool of spawned processes (``worker`` and the jobs must pickle)."""
    if workers <= 1:
        yield from map(worker, jobs)
        return
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        yield from pool.map(worker, jobs)

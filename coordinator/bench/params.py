"""``shoal bench params``: the paper's figure 7 study of the field parameters A and μ (§5).

Set-up: one 40×40 network of eq. 8 neurons (``agent.core.binn.ShuntingField``, no obstacles), an
excitatory source (+E, eq. 11) that first sits at the start of its path for ``warmup_substeps``
sub-steps (as a robot's first tick does) and then moves along a straight line, one cell per
control tick, for ``PATH_TICKS`` ticks (3 s of robot time at dt = 0.1 s) with the default
sub-stepping (``substeps_per_tick`` sub-steps of ``step_h`` neural time per tick). Six cases vary one
parameter from the defaults: A = 10, 50, 0.2 and μ = 0.1, 5, 10 (fig. 7a-f); the defaults
(A = 15, μ = 1) are reported as a reference row.

Numbers per case (``params.json``; a table is printed):

- ``max``: the largest activity on the network at the end;
- ``saturation``: the fraction of the network's cells above 0.5·max (a plateau: the robot cannot
  tell its cell from its neighbours, §5 on fig. 7c and 7f);
- ``trail``: the mean activity at the source's past cells at least ``TRAIL_GAP_CELLS`` cells
  (Chebyshev) from its current cell, and ``trail_rel`` = trail / max (the lasting influence of the
  past trajectory, §5 on fig. 7a and 7e).

Reading (``reading``): "saturated" when saturation > 0.5, else "trail" when trail_rel > 0.01, else
"local" (activity only around the current source). The paper (§5): small A leaves a trail (A = 10)
and saturates (A = 0.2), large A forgets (A = 50); small μ weakens propagation (μ = 0.1), large μ
widens the trail (μ = 5) and saturates (μ = 10). Figure: ``params.png``, six 3-D landscapes.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from agent.core.binn import ShuntingField, external_input
from agent.core.params import FieldParams
from coordinator.bench.harness import BenchOutput, Column, format_table, pyplot

__all__ = ["run_params_bench", "field_after_path", "CASES"]

GRID = 40
PATH_TICKS = 30  # 3 s of robot time at dt_s = 0.1
PATH_START = (6.0, 8.0)
PATH_END = (32.0, 30.0)
TRAIL_GAP_CELLS = 3
SATURATED = 0.5
TRAIL = 0.01

CASES = [  # (label, overrides, the paper's words in §5)
    ("(a) A = 10", {"A": 10.0}, "past trajectory has a more lasting influence (small passive decay)"),
    ("(b) A = 50", {"A": 50.0}, "influence of past positions decreases as A increases"),
    ("(c) A = 0.2", {"A": 0.2}, "network saturated"),
    ("(d) μ = 0.1", {"mu": 0.1}, "propagation from the source weakened; similar to (b)"),
    ("(e) μ = 5", {"mu": 5.0}, "past trajectory has a much wider influence"),
    ("(f) μ = 10", {"mu": 10.0}, "network saturated (propagated activity amplified)"),
]
REFERENCE = ("default A = 15, μ = 1", {}, "the defaults used by the robots")
COLUMNS = [Column("case", "case", "<24"), Column("A", "A", ">6g"), Column("mu", "mu", ">6g"),
           Column("max", "max", ">8.3f"), Column("saturation", "satur.", ">8.3f"), Column("trail", "trail", ">9.4f"),
           Column("trail_rel", "trail/max", ">11.4f"), Column("reading", "reading", "<", sep="  ")]


def source_path() -> list[tuple[int, int]]:
    """The source's cell at each control tick 0..PATH_TICKS (a straight line)."""
    out = []
    for k in range(PATH_TICKS + 1):
        f = k / PATH_TICKS
        x = PATH_START[0] + f * (PATH_END[0] - PATH_START[0])
        y = PATH_START[1] + f * (PATH_END[1] - PATH_START[1])
        out.append((int(round(x)), int(round(y))))
    return out


def field_after_path(params: FieldParams, path: list[tuple[int, int]]) -> np.ndarray:
    """Activity (GRID, GRID) indexed [x, y] after the warm-up at ``path[0]`` and one tick of
    ``substeps_per_tick`` sub-steps at each later cell of ``path``."""
    f = ShuntingField(params, (GRID, GRID))
    f.step(external_input((GRID, GRID), [path[0]], None, params.E), max(params.warmup_substeps, 1))
    for cell in path[1:]:
        f.step(external_input((GRID, GRID), [cell], None, params.E), params.substeps_per_tick)
    return f.activity.copy()


def measure(activity: np.ndarray, path: list[tuple[int, int]]) -> dict:
    peak = float(activity.max())
    saturation = float((activity > 0.5 * peak).mean()) if peak > 0 else 0.0
    end = path[-1]
    past = sorted({c for c in path if max(abs(c[0] - end[0]), abs(c[1] - end[1])) >= TRAIL_GAP_CELLS})
    trail = float(np.mean([activity[c] for c in past])) if past else 0.0
    trail_rel = trail / peak if peak > 0 else 0.0
    reading = "saturated" if saturation > SATURATED else "trail" if trail_rel > TRAIL else "local"
    return {"max": peak, "saturation": saturation, "trail": trail, "trail_rel": trail_rel,
            "reading": reading}


def run_params_bench(out_dir: Path) -> dict:
    """Run the six cases and the reference; write ``params.json`` and ``params.png``; print a
    table; return {"grid", "path", "ticks", "substeps_per_tick", "step_h", "cases": [...]}."""
    out = BenchOutput(out_dir)
    base = FieldParams()
    path = source_path()
    rows, landscapes = [], []
    for label, overrides, paper in CASES + [REFERENCE]:
        p = dataclasses.replace(base, **overrides)
        act = field_after_path(p, path)
        row = {"case": label, "A": p.A, "mu": p.mu, **measure(act, path), "paper": paper}
        rows.append(row)
        landscapes.append(act)
    result = {"grid": [GRID, GRID], "path": [list(c) for c in path], "ticks": PATH_TICKS,
              "substeps_per_tick": base.substeps_per_tick, "step_h": base.step_h,
              "warmup_substeps": base.warmup_substeps, "cases": rows}
    out.write_json("params.json", result)
    out.write_figure("params.png", lambda png: _plot(landscapes[: len(CASES)], rows[: len(CASES)], path, png))
    print(f"fig. 7 study: {GRID}x{GRID} network, source moving {len(path) - 1} cells in {PATH_TICKS} ticks "
          f"({base.substeps_per_tick} sub-steps of h={base.step_h} each)")
    print(format_table(COLUMNS, rows, sep=""))
    print(f"wrote {out.path('params.png')} and {out.path('params.json')}")
    return result


def _plot(landscapes: list[np.ndarray], rows: list[dict], path: list[tuple[int, int]], out: Path) -> None:
    plt = pyplot()
    xs, ys = np.meshgrid(np.arange(GRID), np.arange(GRID), indexing="ij")
    px = [c[0] for c in path]
    py = [c[1] for c in path]
    fig = plt.figure(figsize=(15, 9.5), dpi=100)
    for k, (act, row) in enumerate(zip(landscapes, rows)):
        ax = fig.add_subplot(2, 3, k + 1, projection="3d")
        ax.plot_surface(xs, ys, act, cmap="viridis", linewidth=0, antialiased=True)
        ax.plot(px, py, [act[c] for c in path], "r-", lw=1.2, zorder=10)
        ax.set_title(f"{row['case']}: {row['reading']}\nmax {row['max']:.2f}, sat. {row['saturation']:.2f}, "
                     f"trail/max {row['trail_rel']:.3f}", fontsize=10)
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.set_zlabel("ζ")
        ax.set_zlim(0, 1)
    fig.suptitle("Neural activity after a source moved along the red line (Li & Yang 2024, fig. 7)")
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)

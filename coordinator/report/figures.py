"""Figures a person looks at, drawn from the tick log (matplotlib, Agg backend).

- ``trajectories.png``: as the paper's figures 4-6 — obstacles black squares, targets, every
  robot's path as a blue line, start positions, final pilots yellow and foragers red.
- ``plot_field``: one robot's neural activity landscape as in figure 3b.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from wire.ticklog import TickRecord


def obstacle_mask_from_header(header: dict, phase_at_most: int) -> np.ndarray:
    from simworld.scenario import ObstacleSpec

    w, h = header["world"]
    mask = np.zeros((w, h), dtype=bool)
    for phase, kind, *vals in header["obstacles"]:
        if phase <= phase_at_most:
            spec = ObstacleSpec(rect=tuple(int(v) for v in vals)) if kind == "rect" else ObstacleSpec(disc=tuple(vals))
            mask |= spec.cells(w, h)
    return mask


def plot_trajectories(header: dict, ticks: list[dict], out_path: Path, title: Optional[str] = None) -> Path:
    w, h = header["world"]
    phases = max([phase for _tid, _x, _y, phase, _d in header["targets"]] + [o[0] for o in header["obstacles"]] + [0])
    fig, ax = plt.subplots(figsize=(6.4, 6.4), dpi=110)
    for phase in range(phases + 1):
        mask = obstacle_mask_from_header(header, phase) & ~(obstacle_mask_from_header(header, phase - 1)
                                                             if phase else np.zeros((w, h), bool))
        xs, ys = np.nonzero(mask)
        ax.scatter(xs, ys, marker="s", s=18, c="black" if phase == 0 else "dimgray",
                   label="obstacle" if phase == 0 else f"obstacle (phase {phase})")
    recs = [TickRecord.of(rec) for rec in ticks]
    paths: dict[int, list[tuple[float, float]]] = {}
    for rec in recs:
        for p in rec.poses:
            paths.setdefault(p.robot, []).append((p.x_m, p.y_m))
    for pts in paths.values():
        arr = np.array(pts)
        ax.plot(arr[:, 0], arr[:, 1], "-", color="tab:blue", lw=1.0, alpha=0.85)
        ax.plot(arr[0, 0], arr[0, 1], "o", mfc="none", mec="gray", ms=5)
    pilot_at_end = {c.robot: bool(c.is_pilot) for rec in recs for c in rec.cmds}  # its last command's
    for rid, pts in paths.items():
        is_pilot = pilot_at_end.get(rid, False)
        ax.plot(pts[-1][0], pts[-1][1], "o", color="gold" if is_pilot else "red", mec="k", ms=7, zorder=5)
    for tid, x, y, phase, _d in header["targets"]:
        ax.plot(x, y, "*", color="green", ms=16, mec="k", zorder=6)
        ax.annotate(f"T{tid}" + (f" (phase {phase})" if phase else ""), (x, y), xytext=(4, 6),
                    textcoords="offset points", fontsize=8)
    ax.plot([], [], "o", color="gold", mec="k", label="pilot (final)")
    ax.plot([], [], "o", color="red", mec="k", label="forager (final)")
    ax.plot([], [], "-", color="tab:blue", label="trajectory")
    world_axes(ax, w, h)
    ax.legend(loc="lower left", fontsize=7, framealpha=0.8)
    ax.set_title(title or f"{header['scenario']} — {header.get('method')} / {header.get('runtime')}")
    fig.tight_layout()
    fig.savefig(out_path)
    plt.close(fig)
    return out_path


def plot_field(activity: np.ndarray, origin_cell: tuple[int, int], out_path: Path, title: str) -> Path:
    """3-D surface of a field patch (``activity`` indexed [x, y], origin = cell of index 0,0)."""
    nx, ny = activity.shape
    xs, ys = np.meshgrid(np.arange(nx) + origin_cell[0], np.arange(ny) + origin_cell[1], indexing="ij")
    fig = plt.figure(figsize=(7, 5.5), dpi=110)
    ax = fig.add_subplot(111, projection="3d")
    ax.plot_surface(xs, ys, activity, cmap="viridis", linewidth=0, antialiased=True)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("activity ζ")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(out_path)
    plt.close(fig)
    return out_path


def world_axes(ax, w: float, h: float) -> None:
    """Axes over a W x H m world: limits, equal aspect, labels in metres, a light grid."""
    ax.set_xlim(-1, w)
    ax.set_ylim(-1, h)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(alpha=0.2)

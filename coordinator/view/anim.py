"""``shoal plot anim``: an animation of a run (matplotlib, Agg), drawn from the replay model.

One frame per ``every`` ticks (the last tick always included): obstacles (later phases dashed
until their phase begins), targets (pending in their group colour, captured grey, hidden
dashed), each robot as an arrow along its heading in its group's colour, pilots ringed gold, dead
robots as a grey cross, and each robot's trail over the last ``trail_s`` seconds.

Output by suffix: ``.gif`` (Pillow writer, always available) or ``.mp4`` (ffmpeg writer; a
``ValueError`` if ffmpeg is not installed). Default ``RUN_DIR/anim.gif``.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path
from typing import Optional

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib import animation  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from coordinator.report.figures import world_axes  # noqa: E402

from coordinator.view.replay import (CAPTURED, HIDDEN, GROUP_COLOURS, NO_GROUP_COLOUR, PILOT_COLOUR,  # noqa: E402
                                     group_colour, load_run)

MAX_FRAMES = 200


def frame_indices(n: int, every: int) -> list[int]:
    """Indices 0, every, 2*every, ... and always the last one."""
    idx = list(range(0, n, every))
    if idx[-1] != n - 1:
        idx.append(n - 1)
    return idx


def write_animation(run_dir: Path, out: Optional[Path] = None, every: Optional[int] = None, fps: float = 20.0,
                    dpi: int = 80, trail_s: float = 15.0) -> Path:
    """Write the animation of ``RUN_DIR`` and return its path (see the module doc)."""
    replay = load_run(run_dir)
    out = Path(out) if out is not None else Path(run_dir) / "anim.gif"
    suffix = out.suffix.lower()
    if suffix == ".gif":
        writer = animation.PillowWriter(fps=fps)
    elif suffix == ".mp4":
        if shutil.which("ffmpeg") is None:
            raise ValueError("an .mp4 needs ffmpeg (not found): install it or write a .gif")
        writer = animation.FFMpegWriter(fps=fps)
    else:
        raise ValueError(f"{out}: the animation is a .gif or an .mp4")
    if every is not None and every < 1:
        raise ValueError("--every must be at least 1")
    frames = replay.frames
    every = every or max(1, math.ceil(len(frames) / MAX_FRAMES))
    indices = frame_indices(len(frames), every)
    info = replay.info
    trail_ticks = max(1, int(round(trail_s / info.dt_s)))

    history: dict[int, list[tuple[int, float, float]]] = {}
    for f in frames:
        for rid, x, y, _h in f.poses:
            if x is not None and y is not None:
                history.setdefault(rid, []).append((f.t, x, y))

    fig, ax = plt.subplots(figsize=(6.0, 6.4), dpi=dpi)
    w, h = info.width_m, info.height_m
    world_axes(ax, w, h)
    obstacle_patches = []
    for o in info.obstacles:
        for x0, y0, x1, y1 in o.rects:
            p = Rectangle((x0, y0), x1 - x0, y1 - y0)
            ax.add_patch(p)
            obstacle_patches.append((o.phase, p))
    title = ax.set_title("")
    dynamic: list = []

    def draw(i: int):
        for a in dynamic:
            a.remove()
        dynamic.clear()
        f = frames[i]
        for phase, p in obstacle_patches:
            active = phase <= f.phase
            p.set_facecolor("#2b2f33" if active else "#e3e6e9")
            p.set_edgecolor("#2b2f33" if active else "#9aa0a6")
            p.set_linestyle("-" if active else "--")
        groups = dict(zip((p[0] for p in f.poses), f.groups))
        segs, cols = [], []
        for rid, pts in history.items():
            seg = [(x, y) for t, x, y in pts if f.t - trail_ticks <= t <= f.t]
            if len(seg) > 1:
                segs.append(seg)
                cols.append(group_colour(groups.get(rid, -1)) if rid in groups else NO_GROUP_COLOUR)
        if segs:
            dynamic.append(ax.add_collection(LineCollection(segs, colors=cols, linewidths=1.0, alpha=0.5)))
        by_id = {t.id: t for t in info.targets}
        for tid, state, by, _at in f.targets:
            t = by_id[tid]
            colour = GROUP_COLOURS[tid % len(GROUP_COLOURS)]
            if state == HIDDEN:
                dynamic.extend(ax.plot(t.x, t.y, "*", ms=14, mfc="none", mec="#9aa0a6", ls="none"))
            else:
                dynamic.extend(ax.plot(t.x, t.y, "*", ms=14, mfc="#c9ced3" if state == CAPTURED else colour,
                                       mec=colour if state == CAPTURED else "k", ls="none", zorder=4))
            dynamic.append(ax.annotate(f"T{tid}" + (f" r{by}" if state == CAPTURED else ""), (t.x, t.y),
                                       xytext=(5, 5), textcoords="offset points", fontsize=7))
        live = [p for p in f.poses if p[1] is not None and p[2] is not None]
        if live:
            xs, ys = [p[1] for p in live], [p[2] for p in live]
            us = [math.cos(p[3] or 0.0) for p in live]
            vs = [math.sin(p[3] or 0.0) for p in live]
            colours = [group_colour(g) for p, g in zip(f.poses, f.groups) if p[1] is not None and p[2] is not None]
            dynamic.append(ax.quiver(xs, ys, us, vs, color=colours, scale=28, width=0.012, headwidth=3,
                                     headlength=3.5, headaxislength=3, pivot="middle", zorder=5,
                                     edgecolor="k", linewidth=0.4))
            pilots = [p for p in live if p[0] in set(f.pilots)]
            if pilots:
                dynamic.append(ax.scatter([p[1] for p in pilots], [p[2] for p in pilots], s=140, facecolors="none",
                                          edgecolors=PILOT_COLOUR, linewidths=2.0, zorder=6))
        if f.ghosts:
            dynamic.append(ax.scatter([g[1] for g in f.ghosts], [g[2] for g in f.ghosts], marker="x", s=40,
                                      c="#5c6670", zorder=5))
        title.set_text(f"{info.scenario}  t = {f.s:.1f} s  (tick {f.t}, epoch {f.epoch}, phase {f.phase})")
        return dynamic

    fig.tight_layout()
    anim = animation.FuncAnimation(fig, draw, frames=indices, blit=False, repeat=False, cache_frame_data=False)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        anim.save(str(out), writer=writer, dpi=dpi)
    finally:
        plt.close(fig)
    return out

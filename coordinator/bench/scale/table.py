"""The console table, its legend and ``scale.png`` of ``shoal bench scale``."""

from __future__ import annotations

from pathlib import Path

from coordinator.bench.harness import Column, pyplot
from coordinator.bench.harness import format_table as harness_table
from coordinator.bench.scale.summary import steady_or_run

COLUMNS = [Column("robots", "N", ">4"), Column("ticks", "ticks", ">5"), Column("ticks_per_s", "tick/s", ">6.2f"),
           Column("late_tick_fraction", "late", ">6.3f"), Column("robot_cpu_pct_mean", "rCPU%", ">6.1f"),
           Column("robot_cpu_pct_max", "rMax%", ">6.1f"), Column("robot_rss_mb", "rRSS", ">5.1f"),
           Column("robot_pss_mb", "rPSS", ">5.1f"), Column("router_cpu_pct", "rtr%", ">5.1f"),
           Column("simworld_cpu_pct", "sim%", ">5.1f"), Column("steady_msgs_out_per_robot_tick", "mOut", ">5.2f"),
           Column("steady_bytes_out_per_robot_tick", "bOut", ">6.0f"),
           Column("steady_bytes_in_per_robot_tick", "bIn", ">6.0f"), Column("pose_latency_p50_ms", "p50ms", ">6.2f"),
           Column("pose_latency_p99_ms", "p99ms", ">6.2f"), Column("pose_received_per_robot_tick", "rxPose", ">6.2f"),
           Column("in_range_per_robot_tick", "inRng", ">6.2f"),
           Column("steady_gossip_bytes_per_robot_tick", "gosB", ">6.0f"),
           Column("steady_gossip_quiet_bytes_per_beacon", "gosQ", ">5.1f"),
           Column("steady_gossip_quiet_fraction", "quiet", ">5.2f"),
           Column("steady_epochs_started_per_robot_s", "ep/s", ">5.2f"),
           Column("robot_runqueue_wait_ms_per_tick", "rqWms", ">6.1f"), Column("deaths", "dead", ">4"),
           Column("machine_steal_pct", "steal", ">5.1f")]


def format_table(rows: list[dict]) -> str:
    """One line per size; a steady-window rate the run never reached is its whole-run value,
    marked ``*`` (explained below the table)."""
    def cell(row: dict, col: Column) -> tuple:
        v, whole = steady_or_run(row, col.key)
        return v, "*" if whole else ""

    table = harness_table(COLUMNS, rows, cell=cell)
    if any(cell(r, c)[1] and cell(r, c)[0] is not None for r in rows for c in COLUMNS):
        table += "\n* whole run: this run never reached the steady window"
    return table


LEGEND = """\
N robots; tick/s = simulated ticks per wall second after startup; late = ticks with any late command / ticks;
rCPU%/rMax% = robot process CPU (mean/max, % of one core, steady window); rRSS = mean peak RSS (MiB),
  rPSS = mean peak PSS (shared pages split: zenoh's shm pools inflate RSS once messages exceed 3 KB);
rtr%/sim% = router/simworld CPU; mOut/bOut/bIn = messages out, bytes out/in per robot per tick (steady window);
p50ms/p99ms = beacon age when taken by the receiver; rxPose/inRng = beacons received / robots in range per robot tick;
gosB = gossip bytes per robot per tick (steady); gosQ = bytes of a steady-state gossip payload (nothing in
  flight: digest + heartbeats); quiet = fraction of beacons that were steady-state; ep/s = census epochs
  started per robot per second (each is a membership event: split, merge, death, new target);
rqWms = ms per tick a robot's main thread was runnable but waiting for a CPU (/proc/<pid>/schedstat);
dead = robots simworld dropped on lost liveliness (each came back unless killed); steal = % of the
  machine's CPU time the hypervisor took (/proc/stat)."""


def plot_scale(rows: list[dict], path: Path, clock: str) -> None:
    plt = pyplot()
    ns = [r["robots"] for r in rows]

    def col(k):
        vals = [steady_or_run(r, k)[0] for r in rows]
        return [v if v is not None else float("nan") for v in vals]

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    a1.plot(ns, col("ticks_per_s"), "o-", color="C0", label="ticks/s (wall)")
    a1.axhline(10, color="C0", ls=":", lw=1)
    a1.set_xlabel("robots N")
    a1.set_ylabel("simulated ticks per wall second", color="C0")
    a1.set_ylim(bottom=0)
    b = a1.twinx()
    b.plot(ns, col("robot_cpu_pct_mean"), "s--", color="C1", label="robot CPU % (mean)")
    b.plot(ns, col("robot_cpu_pct_max"), "^:", color="C1", alpha=0.6, label="robot CPU % (max)")
    b.plot(ns, col("router_cpu_pct"), "d--", color="C2", label="router CPU %")
    b.plot(ns, col("simworld_cpu_pct"), "v--", color="C3", label="simworld CPU %")
    b.set_ylabel("CPU % of one core")
    b.set_ylim(bottom=0)
    h1, l1 = a1.get_legend_handles_labels()
    h2, l2 = b.get_legend_handles_labels()
    a1.legend(h1 + h2, l1 + l2, fontsize=7, loc="upper right")
    a1.set_title(f"throughput and CPU ({clock}, 2 cores)")
    a2.plot(ns, col("steady_bytes_out_per_robot_tick"), "o-", label="bytes out")
    a2.plot(ns, col("steady_bytes_in_per_robot_tick"), "s-", label="bytes in")
    a2.plot(ns, col("steady_gossip_bytes_per_robot_tick"), "^--", label="gossip bytes (in beacons out)")
    a2.set_xlabel("robots N")
    a2.set_ylabel("bytes per robot per tick (steady)")
    a2.set_ylim(bottom=0)
    a2.legend(fontsize=7)
    a2.set_title("traffic per robot")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

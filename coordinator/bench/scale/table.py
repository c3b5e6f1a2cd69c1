"""The console table of ``shoal bench scale`` and its legend (``figure`` draws ``scale.png``)."""

from __future__ import annotations

from coordinator.bench.harness import Column
from coordinator.bench.harness import format_table as harness_table
from coordinator.bench.scale.figure import series_label
from coordinator.bench.scale.summary import steady_or_run

COLUMNS = [Column("robots", "N", ">4"), Column("series", "series", "<18"), Column("ticks", "ticks", ">5"), Column("ticks_per_s", "tick/s", ">6.2f"),
           Column("late_tick_fraction", "late", ">6.3f"), Column("robot_cpu_pct_mean", "rCPU%", ">6.1f"),
           Column("robot_cpu_pct_max", "rMax%", ">6.1f"), Column("robot_rss_mb", "rRSS", ">5.1f"),
           Column("robot_pss_mb", "rPSS", ">5.1f"), Column("router_cpu_pct", "rtr%", ">5.1f"),
           Column("simworld_cpu_pct", "sim%", ">5.1f"), Column("steady_msgs_out_per_robot_tick", "mOut", ">5.2f"),
           Column("steady_bytes_out_per_robot_tick", "bOut", ">6.0f"),
           Column("steady_bytes_in_per_robot_tick", "bIn", ">6.0f"), Column("steady_pose_delivery_p50_ms", "dlv50", ">6.2f"),
           Column("steady_pose_delivery_p99_ms", "dlv99", ">6.2f"), Column("pose_latency_p50_ms", "age50", ">6.1f"),
           Column("pose_latency_p99_ms", "age99", ">6.1f"), Column("launch_to_first_tick_s", "start", ">5.1f"), Column("pose_received_per_robot_tick", "rxPose", ">6.2f"),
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
        if col.key == "series":
            return series_label(row), ""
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
dlv50/dlv99 = pose delivery latency (publish -> the receiving process's zenoh callback, ms, steady);
age50/age99 = beacon age when the receiver takes it (ms, whole run); start = launch to tick 0 (s); rxPose/inRng = beacons received / robots in range per robot tick;
gosB = gossip bytes per robot per tick (steady); gosQ = bytes of a steady-state gossip payload (nothing in
  flight: digest + heartbeats); quiet = fraction of beacons that were steady-state; ep/s = census epochs
  started per robot per second (each is a membership event: split, merge, death, new target);
rqWms = ms per tick a robot's main thread was runnable but waiting for a CPU (/proc/<pid>/schedstat);
dead = robots simworld dropped on lost liveliness (each came back unless killed); steal = % of the
  machine's CPU time the hypervisor took (/proc/stat)."""

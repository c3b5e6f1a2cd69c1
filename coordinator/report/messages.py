"""The ``messages`` section of a processes run's ``metrics.json``: the robots' own counters (their
last ``Report``) and simworld's end record, per robot tick (what the tick log alone cannot hold,
so ``shoal report`` keeps this section from the metrics it replaces)."""

from __future__ import annotations

from pathlib import Path

from wire.latency import merged, percentile_ms


def message_metrics(run_dir: Path, reports: dict[int, dict]) -> dict:
    from wire.ticklog import load_run

    _h, _t, end = load_run(run_dir)
    end = end or {}
    robot_ticks = max(sum(r.get("ticks", 0) for r in reports.values()), 1)
    sim_robot_ticks = max(end.get("robot_ticks", 0), 1)

    def total(k):
        return sum(r.get(k, 0) for r in reports.values())

    return {
        "pose_received_per_robot_tick": total("rx_pose") / robot_ticks,
        "in_range_per_robot_tick": end.get("in_range_total", 0) / sim_robot_ticks,
        "pose_from_outside_cells": total("rx_pose_outside_cells"),
        "rejected_total": total("rx_rejected") + total("gossip_rejected") + end.get("simworld_rejected", 0),
        "rejected_by_reason": _merge_rejects(reports, end.get("simworld_rejects", {})),
        "bytes_out_per_robot_tick": total("tx_bytes") / robot_ticks,
        "msgs_out_per_robot_tick": total("tx_msgs") / robot_ticks,
        "bytes_in_per_robot_tick": total("rx_bytes") / robot_ticks,
        "msgs_in_per_robot_tick": total("rx_msgs") / robot_ticks,
        "gossip_bytes_per_robot_tick": total("gossip_tx_bytes") / robot_ticks,
        "gossip_quiet_beacon_fraction": total("gossip_quiet_beacons") / robot_ticks,
        "gossip_quiet_bytes_per_beacon": total("gossip_quiet_bytes") / max(total("gossip_quiet_beacons"), 1),
        "gossip_epochs_started": total("gossip_epochs_started"),
        "gossip_epochs_started_by_cause": {k[len("gossip_ev_"):]: total(k) for k in sorted(
            {k for r in reports.values() for k in r if k.startswith("gossip_ev_")})},
        "beacon_timeouts": total("beacon_timeouts"),
        "waits_cut_by_liveliness": total("waits_cut_by_liveliness"),
        "gossip_backlog_used": total("gossip_backlog_used"),
        "late_beacons": total("rx_pose_late"),
        "late_commands": end.get("late_commands", 0),
        "robots_reporting": len(reports),
        "pose_latency_p50_ms": percentile_ms(merged(reports.values()), 0.5),
        "pose_latency_p99_ms": percentile_ms(merged(reports.values()), 0.99),
    }


def _merge_rejects(reports: dict[int, dict], simworld: dict) -> dict:
    out: dict[str, int] = {}
    for r in reports.values():
        for k, v in r.items():
            if k.startswith("rx_reject_"):
                out[k[10:]] = out.get(k[10:], 0) + v
    for k, v in simworld.items():
        out[k] = out.get(k, 0) + v
    return out

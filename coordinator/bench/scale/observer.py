"""A passive zenoh client on a scale run's router, watching from the side.

It is found from the children's command lines (``proc_stats.ChildSampler.on_discover``) and
hears ``tick`` events (so every CPU sample knows its tick) and every robot ``report``
(cumulative counters, every ``agent.node.REPORT_EVERY_TICKS`` ticks), so message rates can be cut
to the steady window (``steady_rates``). With ``timeline`` it also hears every sense, beacon and
command of the run, for ``timeline.tick_timeline``: one more subscriber of every message, so it
perturbs the run a little.
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from pathlib import Path
from typing import Optional

from coordinator.bench.scale import proc_stats
from wire.bus import Inbox
from wire.latency import BINS, percentile_ms


class TimedInbox(Inbox):
    """An ``Inbox`` (so ``ZenohBus`` runs its callback on zenoh's rx thread, indirect=False)
    that records ``(arrival monotonic, key, payload)`` and nothing else."""

    def __init__(self) -> None:
        super().__init__()
        self.items: list[tuple[float, str, bytes]] = []

    def put(self, key: str, payload: bytes) -> None:
        self.items.append((time.monotonic(), key, payload))


class RunObserver:
    """The latest tick and every report, with arrival time (module doc); ``error`` says why it
    could not attach (the bench goes on without steady-state rates)."""

    def __init__(self, timeline: bool = False) -> None:
        self.timeline = TimedInbox() if timeline else None
        self.tick: Optional[int] = None
        self.reports: dict[int, list[tuple[float, int, dict]]] = {}
        self._bus = None
        self._subs = []
        self._lock = threading.Lock()
        self.error: Optional[str] = None

    def attach(self, sampler: proc_stats.ChildSampler) -> None:
        from wire import codec
        from wire.keys import Keys
        from wire.messages import Report, TickEvent
        from wire.zenoh_bus import ZenohBus

        keys = Keys(sampler.run_id)
        guard = codec.RejectCounter("bench-observer")

        def on_tick(key: str, payload: bytes) -> None:
            msg = guard.decode(payload, key, expect=TickEvent)
            if msg is not None and (self.tick is None or msg.tick > self.tick):
                self.tick = msg.tick

        def on_report(key: str, payload: bytes) -> None:
            msg = guard.decode(payload, key, expect=Report)
            if msg is not None:
                with self._lock:
                    self.reports.setdefault(msg.sender, []).append((time.monotonic(), msg.tick, dict(msg.counts)))

        try:
            observer = Path(sampler.run_dir) / "secrets" / "observer.json5"  # the run's read-only identity
            self._bus = ZenohBus(sampler.endpoint, name="bench-observer",
                                 config_path=observer if observer.exists() else None)
            self._subs = [self._bus.subscribe(keys.tick(), on_tick),
                          self._bus.subscribe(keys.report_all(), on_report)]
            if self.timeline is not None:
                for expr in (keys.sense_all(), keys.pose_all(), keys.cmd_all()):
                    self._subs.append(self._bus.subscribe(expr, self.timeline))
        except Exception as exc:  # the bench goes on without steady-state rates
            self.error = f"{type(exc).__name__}: {exc}"

    def close(self) -> None:
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass
        if self._bus is not None:
            self._bus.close()

    def steady_rates(self, warm_tick: int) -> Optional[dict]:
        """Per robot tick over the steady window: the summed counter deltas between each robot's
        first report at >= ``warm_tick`` and its last; None without a robot with two reports."""
        with self._lock:
            reports = {r: list(v) for r, v in self.reports.items()}
        delta: Counter = Counter()
        robots = 0
        for rs in reports.values():
            first = next((r for r in rs if r[1] >= warm_tick), None)
            last = rs[-1]
            if first is None or last[2].get("ticks", 0) <= first[2].get("ticks", 0):
                continue
            robots += 1
            for k, v in last[2].items():
                if isinstance(v, int):
                    delta[k] += v - first[2].get(k, 0)
        if robots == 0 or delta["ticks"] <= 0:
            return None
        return _rates(robots, delta)


PHASES = ("sense", "begin", "intake", "decide", "publish")  # agent.process: main-thread CPU per phase


def _rates(robots: int, delta: Counter) -> dict:
    t = delta["ticks"]
    quiet = delta["gossip_quiet_beacons"]
    age = [delta.get(f"lat_b{b:02d}", 0) for b in range(BINS)]
    delivery = [delta.get(f"dlv_b{b:02d}", 0) for b in range(BINS)]
    return {"robots": robots, "robot_ticks": t,
            **{f"cpu_ms_{p}": delta[f"cpu_us_{p}"] / t / 1e3 for p in PHASES},
            "driver_wakeups": (delta["wakeups"] + delta["wait_timeouts"]) / t,
            "pose_delivery_p50_ms": percentile_ms(delivery, 0.5), "pose_delivery_p99_ms": percentile_ms(delivery, 0.99),
            "beacon_age_p50_ms": percentile_ms(age, 0.5), "beacon_age_p99_ms": percentile_ms(age, 0.99),
            "msgs_out": delta["tx_msgs"] / t, "bytes_out": delta["tx_bytes"] / t,
            "msgs_in": delta["rx_msgs"] / t, "bytes_in": delta["rx_bytes"] / t,
            "pose_received": delta["rx_pose"] / t, "gossip_bytes": delta["gossip_tx_bytes"] / t,
            "beacons_used": delta["beacons_used"] / t, "beacon_timeouts": delta["beacon_timeouts"] / t,
            "gossip_quiet_fraction": quiet / t,
            "gossip_quiet_bytes_per_beacon": delta["gossip_quiet_bytes"] / quiet if quiet else None,
            "gossip_census_bytes": (delta["gossip_tx_bytes"] - delta["gossip_quiet_bytes"]) / t,
            "epochs_started_per_robot_s": delta["gossip_epochs_started"] / t * 10.0}

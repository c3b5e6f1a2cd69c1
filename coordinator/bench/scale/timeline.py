"""Where a scale run's tick goes, from every sense, beacon and command as the side observer
heard them (``observer.RunObserver(timeline=True)``); summarised in ``profile.txt``."""

from __future__ import annotations

from typing import Optional


def quantile(xs: list[float], q: float) -> Optional[float]:
    """The element at rank ``int(q * len)`` of the sorted ``xs`` (None if empty)."""
    if not xs:
        return None
    xs = sorted(xs)
    return xs[min(int(q * len(xs)), len(xs) - 1)]


def tick_timeline(items: list[tuple[float, str, bytes]], warm_tick: int) -> Optional[dict]:
    """Where a tick's wall time goes, from every sense/beacon/cmd as the observer heard it
    (beacons carry their publisher's CLOCK_MONOTONIC, so ``sense->beacon`` is exact at the
    robot end). Medians and p90 in ms over the ticks >= ``warm_tick``:

    - ``period``: first Sense(t) to first Sense(t+1);
    - ``sense_span``: first to last Sense(t) (simworld publishes them one by one);
    - ``sense_to_beacon``: a robot's Sense(t) arrival to its beacon's publication (wake-up,
      subscription moves, ``agent.beacon``);
    - ``beacon_to_cmd``: its beacon's publication to its Cmd(t) arrival (waiting for the
      neighbours' beacons, ``decide``, publish);
    - ``sense_to_cmd``: per robot, the sum of the two; ``last_cmd``: first Sense(t) to the last
      Cmd(t) (what lockstep waits for);
    - ``turnaround``: last Cmd(t) to first Sense(t+1) (simworld: integrate, log, sense_all, encode).
    """
    sense, beacon, cmd = _stamps(items)
    ticks = sorted(t for t in sense if t >= warm_tick and t + 1 in sense and t in cmd)
    if not ticks:
        return None
    ph = _phases(ticks, sense, beacon, cmd)
    out = {"ticks": len(ticks)}
    # Sense and Cmd are stamped on arrival at the observer, beacons at their robot: if the
    # observer's own process is starved its stamps lag, and sense->beacon goes negative
    s2b = ph["sense_to_beacon"]
    out["observer_lagged"] = bool(s2b) and quantile(s2b, 0.5) < -0.002
    for k, v in ph.items():
        out[f"{k}_p50_ms"] = None if not v else round(1e3 * quantile(v, 0.5), 2)
        out[f"{k}_p90_ms"] = None if not v else round(1e3 * quantile(v, 0.9), 2)
    return out


Stamps = dict[int, dict[int, float]]  # tick -> robot -> seconds (CLOCK_MONOTONIC)


def _stamps(items: list[tuple[float, str, bytes]]) -> tuple[Stamps, Stamps, Stamps]:
    """The first Sense arrival, beacon publication and Cmd arrival of every (tick, robot); an
    item that does not decode is skipped."""
    from wire import codec
    from wire.messages import Beacon, Cmd, Sense

    sense: Stamps = {}
    beacon: Stamps = {}
    cmd: Stamps = {}
    for at, key, payload in items:
        ch = key.split("/")[3] if key.count("/") >= 3 else ""
        try:
            if ch == "sense":
                m = codec.decode(payload, key, expect=Sense)
                sense.setdefault(m.tick, {}).setdefault(m.robot, at)
            elif ch == "pose":
                b = codec.decode(payload, key, expect=Beacon)
                beacon.setdefault(b.tick, {}).setdefault(b.sender, b.sent_ns / 1e9 if b.sent_ns else at)
            elif ch == "cmd":
                m = codec.decode(payload, key, expect=Cmd)
                cmd.setdefault(m.tick, {}).setdefault(m.sender, at)
        except Exception:
            continue
    return sense, beacon, cmd


def _phases(ticks: list[int], sense: Stamps, beacon: Stamps, cmd: Stamps) -> dict[str, list[float]]:
    """The durations (s) of ``tick_timeline``'s phases over ``ticks``."""
    ph: dict[str, list[float]] = {k: [] for k in ("period", "sense_span", "sense_to_beacon", "beacon_to_cmd",
                                                   "sense_to_cmd", "last_cmd", "turnaround")}
    for t in ticks:
        s0 = min(sense[t].values())
        ph["period"].append(min(sense[t + 1].values()) - s0)
        ph["sense_span"].append(max(sense[t].values()) - s0)
        for r, sa in sense[t].items():
            ba = beacon.get(t, {}).get(r)
            ca = cmd[t].get(r)
            if ba is not None:
                ph["sense_to_beacon"].append(ba - sa)
                if ca is not None:
                    ph["beacon_to_cmd"].append(ca - ba)
            if ca is not None:
                ph["sense_to_cmd"].append(ca - sa)
        last = max(cmd[t].values())
        ph["last_cmd"].append(last - s0)
        ph["turnaround"].append(min(sense[t + 1].values()) - last)
    return ph

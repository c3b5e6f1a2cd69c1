"""``shoal bench gossip``: does the gossip-replicated SOM agree with the central SOM, how many
rounds does it take against the communication graph's diameter, and what does it cost?

Each case (seeded): 9-50 static robots, 1-4 targets, random bar obstacles (they only shape where
robots and targets may stand: the SOM of eq. 4 uses Euclidean distances), a communication radius
chosen so the graph is connected with hop diameter D in 1..6. Every robot runs
``agent.core.gossip.GossipGrouping`` exactly as in a run; a round is one tick: every robot
beacons, hears the beacons of the robots within range, updates. Agreement = every robot holds the
same assignment; steady-state bytes are measured over 10 rounds starting D + 2 rounds after
agreement (the last record forwards still flood until then). The agreed grouping is compared with
``central_assignment`` (the oracle) on the agreed epoch's snapshot. Writes ``gossip.json`` and ``gossip.png``.
"""

from __future__ import annotations

from collections import deque
from pathlib import Path
from typing import Optional

import numpy as np

from agent.core.gossip import GossipGrouping, central_assignment
from agent.core.params import BrainParams
from coordinator.bench.harness import BenchOutput, case_rng, progress, pyplot
from simworld import radio
from wire.messages import Beacon, Sense, Target
from wire.physics import Physics


def hop_diameter(adj: dict[int, list[int]]) -> Optional[int]:
    """Hop diameter of an undirected graph, None if disconnected."""
    nodes = list(adj)
    best = 0
    for s in nodes:
        dist = {s: 0}
        q = deque([s])
        while q:
            a = q.popleft()
            for b in adj[a]:
                if b not in dist:
                    dist[b] = dist[a] + 1
                    q.append(b)
        if len(dist) < len(nodes):
            return None
        best = max(best, max(dist.values()))
    return best


def graph_of(points: np.ndarray, radius_m: float) -> dict[int, list[int]]:
    """{robot index: the sorted indices it hears} with simworld's radio model (no partition)."""
    return radio.neighbour_table(list(range(len(points))), points, radius_m)


def make_case(rng: np.random.Generator, world_m: float = 70.0) -> dict:
    n = int(rng.integers(9, 51))
    q = int(rng.integers(1, 5))
    want_d = int(rng.integers(1, 7))
    obstacles = []
    for _ in range(int(rng.integers(0, 3))):
        x0, y0 = rng.integers(5, int(world_m) - 35, size=2)
        obstacles.append([int(x0), int(y0), int(x0 + 30), int(y0 + 1)] if rng.random() < 0.5
                         else [int(x0), int(y0), int(x0 + 1), int(y0 + 30)])

    def free(x, y):
        return not any(o[0] - 1 <= x <= o[2] + 1 and o[1] - 1 <= y <= o[3] + 1 for o in obstacles)

    while True:
        pts = []
        while len(pts) < n:
            x, y = rng.uniform(0, world_m - 1, size=2)
            if free(x, y) and all((x - a) ** 2 + (y - b) ** 2 >= 1.0 for a, b in pts):
                pts.append((float(x), float(y)))
        points = np.array(pts)
        # the radius whose graph has diameter closest to the wanted one (connected)
        lo, hi = 1.0, world_m * 1.5
        for _ in range(40):
            mid = (lo + hi) / 2
            d = hop_diameter(graph_of(points, mid))
            if d is None or d > want_d:
                lo = mid
            else:
                hi = mid
        adj = graph_of(points, hi)
        d = hop_diameter(adj)
        if d is not None:
            break
    targets = []
    while len(targets) < q:
        x, y = rng.uniform(0, world_m - 1, size=2)
        if free(x, y):
            targets.append((len(targets), float(x), float(y)))
    return {"robots": pts, "targets": targets, "obstacles": obstacles, "radius_m": hi, "diameter": d}


def run_case(case: dict, seed: int, params: BrainParams, max_rounds: int = 60, steady_rounds: int = 10) -> dict:
    pts = case["robots"]
    n = len(pts)
    physics = Physics(comm_radius_m=float(case["radius_m"]))  # the robots' radio model
    adj = graph_of(np.array(pts), case["radius_m"])
    nodes = [GossipGrouping(i, params, seed, 0.1, physics) for i in range(n)]
    targets = tuple(Target(id=t[0], x_m=t[1], y_m=t[2], open=True) for t in case["targets"])
    agreed_round = None
    bytes_conv = 0
    bytes_steady = 0
    steady_left = steady_rounds
    settle = case["diameter"] + 2  # after agreement the last forwards still flood for ~D rounds
    for rnd in range(max_rounds + settle + steady_rounds):
        sensed = [Sense(robot=i, tick=rnd, time_s=rnd * 0.1, x_m=x, y_m=y, heading_rad=0.0, obstacle_cells=(),
                        targets=targets, in_range=tuple(adj[i]), alive=True) for i, (x, y) in enumerate(pts)]
        blobs = [nodes[i].outgoing(sensed[i]) for i in range(n)]
        size = sum(len(b) for b in blobs)
        if agreed_round is None:
            bytes_conv += size
        elif rnd >= agreed_round + settle:
            bytes_steady += size
            steady_left -= 1
        beacons = [Beacon(sender=i, tick=rnd, x_m=pts[i][0], y_m=pts[i][1], heading_rad=0.0, epoch=-1, group=-1,
                          is_pilot=False, gossip=blobs[i]) for i in range(n)]
        for i in range(n):
            nodes[i].incoming(sensed[i], [beacons[j] for j in adj[i]])
        if agreed_round is None and rnd < max_rounds:
            a = [node.assignment() for node in nodes]
            if all(x is not None for x in a) and all(
                    (x.epoch, x.group_of, x.pilot_of) == (a[0].epoch, a[0].group_of, a[0].pilot_of) for x in a):
                agreed_round = rnd + 1  # rounds are counted from 1
        elif agreed_round is not None and steady_left == 0:
            break
    result = {"robots": n, "targets": len(case["targets"]), "diameter": case["diameter"],
              "radius_m": round(case["radius_m"], 3), "agreed_round": agreed_round,
              "bytes_per_robot_round_converging": bytes_conv / n / max(agreed_round or max_rounds, 1),
              "bytes_per_robot_round_steady": bytes_steady / n / max(steady_rounds - steady_left, 1),
              "agrees_with_central": False}
    if agreed_round is not None:
        e = nodes[0].epoch
        oracle = central_assignment(e, {m: tuple(pts[m]) for m in nodes[0].members()}, params, seed, physics)
        mine = nodes[0].assignment()
        result["agrees_with_central"] = (oracle.group_of, oracle.pilot_of) == (mine.group_of, mine.pilot_of)
        result["rounds_minus_diameter"] = agreed_round - case["diameter"]
    return result


def run_gossip_bench(out_dir: Path, cases: int = 200, seed: int = 1) -> dict:
    """Run ``cases`` cases (drawn one after the other from the stream (seed, 0x60)); writes
    ``gossip.json`` and ``gossip.png`` and returns the json's content."""
    out = BenchOutput(out_dir)
    rng = case_rng(seed, 0x60)
    params = BrainParams()
    rows = []
    for k in range(cases):
        case = make_case(rng)
        row = run_case(case, seed + k, params)
        row["case"] = k
        rows.append(row)
        if (k + 1) % 20 == 0 or k + 1 == cases:
            ok = sum(r["agrees_with_central"] for r in rows)
            progress(f"  gossip cases {k + 1}/{cases}: agreement {ok}/{len(rows)}")
    rmd = [r["rounds_minus_diameter"] for r in rows if "rounds_minus_diameter" in r]
    by_n: dict[int, list[float]] = {}
    for r in rows:
        by_n.setdefault(r["robots"], []).append(r["bytes_per_robot_round_steady"])
    result = {
        "cases": rows,
        "agreement_with_central": sum(r["agrees_with_central"] for r in rows) / max(len(rows), 1),
        "rounds_minus_diameter": {"p50": float(np.median(rmd)) if rmd else None,
                                  "max": int(max(rmd)) if rmd else None},
        "bytes_per_robot_round_steady_by_n": {str(n): float(np.mean(v)) for n, v in sorted(by_n.items())},
        "seed": seed,
        "command": f"shoal bench gossip --cases {cases} --seed {seed}",
    }
    out.write_json("gossip.json", result)
    out.write_figure("gossip.png", lambda path: _plot(rows, path))
    print(f"agreement_with_central {result['agreement_with_central']:.3f}  rounds-D p50 "
          f"{result['rounds_minus_diameter']['p50']} max {result['rounds_minus_diameter']['max']}")
    print(f"wrote {out.path('gossip.json')} and {out.path('gossip.png')}")
    return result


def _plot(rows: list[dict], path: Path) -> None:
    plt = pyplot()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2), dpi=110)
    d = [r["diameter"] for r in rows if r["agreed_round"]]
    rr = [r["agreed_round"] for r in rows if r["agreed_round"]]
    a1.scatter(d, rr, s=12, alpha=0.6)
    xs = np.arange(0, 8)
    a1.plot(xs, xs, "k--", lw=1, label="rounds = D")
    a1.plot(xs, xs + 2, "r:", lw=1, label="rounds = D + 2")
    a1.set_xlabel("hop diameter D")
    a1.set_ylabel("rounds to agreement")
    a1.legend()
    n = [r["robots"] for r in rows]
    a2.scatter(n, [r["bytes_per_robot_round_converging"] for r in rows], s=12, alpha=0.6, label="converging")
    a2.scatter(n, [r["bytes_per_robot_round_steady"] for r in rows], s=12, alpha=0.6, label="steady state")
    a2.set_xlabel("robots N")
    a2.set_ylabel("gossip bytes per robot per round")
    a2.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)

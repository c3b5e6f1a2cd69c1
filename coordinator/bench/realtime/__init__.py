"""``shoal bench realtime``: is the real-time clock as safe and as consistent as lockstep?

For each scenario (the paper's three, and dense swarms of 25 and 50 robots generated from a seed,
``scenarios.dense_scenario``): one lockstep reference run (in-process: the same trajectory as
robot processes, bit for bit), then ``runs`` real-time runs with robot processes (``shoal run
SCENARIO --clock realtime``), optionally with a CPU hog (``hog=True``: one busy-loop process
started before each real-time run and killed after it, taking one core).

Per real-time run (``realtime.json`` ``scenarios.<name>.runs``, ``runs.run_one``):

- ``success``: every target foraged, no robot or obstacle collision, ``shoal check`` clean;
- ``robot_collisions`` / ``obstacle_collisions`` / ``min_separation_m``, ``violations``
  (``coordinator.check.invariants.check_run``, their count and the first few);
- ``late_tick_fraction`` (ticks at which at least one robot's command missed the tick) and
  ``late_command_fraction`` (missed robot ticks), from the tick log;
- ``mission_time_s`` and ``mission_ratio`` (over the lockstep reference's), ``epochs``,
  ``epochs_by_cause``;
- what the robots report (``watch.ReportWatch``, a passive zenoh observer on the run's router
  with the read-only observer identity of ``live.json``): ``beacon_age`` (how many ticks older
  than the decision the beacons a decision used were: a histogram over bins 0, 1, 2, 3-4, 5+ and
  a "newer" bin for beacons newer than the robot's own sensing), ``held_fraction`` (decisions
  whose command was expected to stay in force more than one tick: the robot's loop skipped
  ticks), ``capped_fraction`` (decisions whose speed the staleness limit capped),
  ``skipped_ticks``.

Per scenario, ``summary`` (``summary.summarise``): successes / runs, collision and violation
totals, late ticks (mean and max), mission time (mean, max) and its ratio to lockstep, the
beacon-age histogram summed over runs. Writes ``realtime.json``, ``realtime.md`` (the table,
``summary.format_table``) and ``realtime.png`` (``figure.plot``); run dirs are
``<out>/<scenario>/lockstep`` and ``<out>/<scenario>/rt-<i>`` (``bench.run_realtime_bench``).

Modules: ``scenarios`` (the scenario names and the dense swarms), ``watch`` (the robots' reports,
the CPU hog), ``runs`` (one run and its row), ``summary`` (per scenario, the table), ``figure``,
``bench`` (the bench itself, on ``coordinator.bench.harness``).
"""

from coordinator.bench.realtime.bench import render, run_realtime_bench
from coordinator.bench.realtime.figure import plot
from coordinator.bench.realtime.runs import AGE_KEYS, AGE_LABELS, robot_counters, run_one
from coordinator.bench.realtime.scenarios import DEFAULT_SCENARIOS, DENSE, PAPER, dense_scenario, scenario_by_name
from coordinator.bench.realtime.summary import format_table, summarise

__all__ = ["AGE_KEYS", "AGE_LABELS", "DEFAULT_SCENARIOS", "DENSE", "PAPER", "dense_scenario", "format_table", "plot",
           "render", "robot_counters", "run_one", "run_realtime_bench", "scenario_by_name", "summarise"]

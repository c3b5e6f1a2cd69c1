"""Watching a run: the replay model, the page and its server, the animation, the rosbag2 export.

- ``replay``: tick-log records -> per-tick display state (the one place that knows what a
  target, a group or a pilot is at tick t); shared by the page, the animation and the export.
- ``store``: the run's frames as the page receives them, filled once (replay) or as records
  arrive (live), with change notification.
- ``server``: the aiohttp server (loopback only): the page, its assets, ``run.json`` and the
  ``events`` stream; ``serve_replay`` and ``start_live_view``.
- ``live``: the zenoh subscriber that feeds a store from ``Keys(run_id).log()``.
- ``anim``: ``shoal plot anim`` (matplotlib animation).
- ``export``: ``shoal export --format rosbag2`` (MCAP, standard ROS 2 messages).
- ``headless``: drives the page in headless Chromium (tests, fps, screenshots).
- ``synthetic``: a synthetic tick log of many robots (fps bench, tests).
"""

from coordinator.view.replay import RunDirError

__all__ = ["RunDirError"]

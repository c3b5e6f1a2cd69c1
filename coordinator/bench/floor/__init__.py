"""``shoal bench floor``: what zenoh alone costs with Shoal's lockstep message pattern.

- ``bench``: ``run_floor``, the sweep over cell divisions and N, its outputs; ``plan``: who stands
  where, what each robot subscribes to, waits for and sends; ``measure``: one run (router, robots,
  world) read from ``/proc`` at the world's pauses; ``robot``: the floor robot on Shoal's bus
  adapter and wake-up; ``bare``: the same on plain zenoh-python; ``world``: the floor world;
  ``tally``: a robot's counters; ``report``: the table, ``floor.csv`` and ``floor.png``.
"""

"""``shoal bench``: each bench prints its numbers and writes its files through ``harness``.

- ``harness``: output directory and files, progress lines, tables, seeded case streams, runs,
  the process pool;
- ``compare`` (Table 1, with the lower bounds of ``bounds``), ``brain``, ``params`` (fig. 7),
  ``gossip``, ``reelect``; ``chaos`` (real-time runs under loss x delay), ``soak`` (do long runs
  grow?); ``scale/``: the processes runtime at N robots; ``floor/``: what zenoh alone costs in
  Shoal's lockstep pattern (no brain); ``realtime/``: the real-time clock against lockstep
  (safety, consistency, mission time, beacon age at use).
"""

"""``shoal bench scale``: the processes runtime at N robots, watched from the side.

- ``bench``: ``run_scale``, the sizes, the outputs; ``scenario``: the world at N and the steady
  window; ``measure``: one size's run and its watchers; ``row``: the row's fields;
- ``proc_stats``: ``/proc`` sampling; ``observer``: the passive zenoh client; ``timeline``: where a
  tick's time goes; ``profiler`` and ``profile_text``: py-spy stacks and ``profile.txt``;
- ``summary``: the targets; ``table``: the console table, its legend and ``scale.png``.
"""

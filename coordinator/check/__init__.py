"""``shoal check``: the invariants of a run, from its tick log only.

- ``invariants``: ``check_run(run_dir)`` (the log itself first, ``wire.logcheck``: its first
  damage is a ``[log]`` violation and the invariants run on the intact ticks only) /
  ``check_log(header, ticks)``: one pilot per group and epoch, epoch fencing, agreement within
  ``agreement_bound_ticks``;
- ``comm_graph``: the communication graph of every logged tick (simworld's radio model, the
  faults replayed), shared with the field plot.
"""

"""What a run directory holds besides its tick log, computed from the tick log only.

- ``metrics``: ``metrics.json`` (travel, mission and arrival times, collisions, groups per epoch,
  ``trajectory_sha256``);
- ``fault_metrics``: ``metrics.json`` ``faults`` (what each injected fault did, when it was noticed
  and recovered from);
- ``figures``: ``trajectories.png`` (the paper's figs. 4-6) and the 3-D field surface;
- ``field_plot``: ``shoal plot field``, one robot's neural landscape at one tick (fig. 3b).
"""

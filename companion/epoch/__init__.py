"""One planning epoch, composed from the paper's blocks (pure: no I/O, no clock).

- :mod:`companion.epoch.plan`: the blocks' glue for one vehicle and one team (k-best
  candidates, boundary cuts checked as flown, member limits, TOT*, the TG's trajectory);
- :mod:`companion.epoch.pipeline`: the epoch's five stages on plain data
  (:class:`~companion.epoch.pipeline.EpochPlanner`), the tables and messages that cross
  between vehicles, and :func:`~companion.epoch.pipeline.plan_epoch` (every vehicle at once,
  what ``companion plan`` runs).
"""

"""The break-even regret study of the thesis's Ch. 3.6 as a benchmark suite (``ocrl regret``).

Modules: :mod:`.methods` (method registry), :mod:`.profiles` (smoke / quick / paper),
:mod:`.store` (append-only cell store), :mod:`.runner` (process pool or Dask),
:mod:`.summary` (statistics), :mod:`.plots`, :mod:`.report`, :mod:`.study` (end to end),
:mod:`.cli` (the sub-command). Only light modules are imported here: workers import this package.
"""

from ocrl.benchmarks.studies.swingup.methods import FROZEN, METHODS, STOCHASTIC

__all__ = ["METHODS", "FROZEN", "STOCHASTIC"]

"""The cart-pendulum swing-up study (the thesis's Ch. 3): OC, NMPC closed loops, the RL baseline
and the break-even regret study (``ocrl regret``, the main job).

Modules: :mod:`.nmpc` (iNMPC / RTI closed loops, frozen or adaptive), :mod:`.rl` (the SAC
baseline and RL-adapt), :mod:`.methods` (the regret study's method registry), :mod:`.profiles`
(smoke / quick / paper), :mod:`.store` (its cell store), :mod:`.runner` (its scheduling on the
engine's backends), :mod:`.summary` (statistics), :mod:`.plots`, :mod:`.report`, :mod:`.study`
(end to end), :mod:`.cli`, :mod:`.rl_cli`, :mod:`.regret_cli` (the commands). Only light modules
are imported here: workers import this package.
"""

from ocrl.benchmarks.studies.swingup.methods import FROZEN, METHODS, STOCHASTIC

__all__ = ["METHODS", "FROZEN", "STOCHASTIC"]

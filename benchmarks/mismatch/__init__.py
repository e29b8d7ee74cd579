"""Mismatch studies over any system: regret of OC, NMPC, adaptive NMPC and RL against a plant knob.

The thesis's regret study (:mod:`ocrl.benchmarks.studies.swingup`) for any
:class:`~ocrl.models.System` and task: the plant differs from the controllers' model in one
*knob*, a declared parameter (``"damping:joint2"``, ``"payload"``) or a plant option
(``"plant.coulomb"``, ``"plant.delay"``); every method runs a closed loop on the plant at every
value and is scored against OC with the plant's value. Cells run on the study engine (local pool
or Dask), are saved as they finish and resume.

>>> from ocrl.benchmarks.mismatch import get_problem, run_mismatch   # doctest: +SKIP
>>> run_mismatch(get_problem("acrobot"), "damping:joint2", [0.0, 0.05], "results/mismatch")  # doctest: +SKIP
"""

from ocrl.benchmarks.mismatch.methods import ADAPTIVE, METHODS, STOCHASTIC, StudySettings, run_cell
from ocrl.benchmarks.mismatch.problem import PROBLEMS, Knob, MismatchProblem, get_problem
from ocrl.benchmarks.mismatch.study import load_summary, parse_values, run_mismatch, summarise

__all__ = [
    "MismatchProblem",
    "Knob",
    "PROBLEMS",
    "get_problem",
    "StudySettings",
    "METHODS",
    "ADAPTIVE",
    "STOCHASTIC",
    "run_mismatch",
    "run_cell",
    "summarise",
    "load_summary",
    "parse_values",
]

"""Curriculum learning: task families, switching strategies and the curriculum learner.

* :mod:`~ocrl.learning.curriculum.tasks`: task families per system (:func:`make_task`; Leo
  walking on the boom and MuJoCo's Hopper, HalfCheetah, Walker2d), all tasks of a system with the
  same observation and action spaces so that policy, value function and replay buffer carry over;
* :mod:`~ocrl.learning.curriculum.switching`: when to move on (fixed time, balance, a GRU);
* :mod:`~ocrl.learning.curriculum.runner`: the learner (:class:`CurriculumConfig`,
  :func:`run_curriculum`: SB3 DDPG/TD3 with transfer options at each task change, checkpoints);
* :mod:`~ocrl.learning.curriculum.indicators`, :mod:`~ocrl.learning.curriculum.cem`,
  :mod:`~ocrl.learning.curriculum.checkpoint`: learning indicators, cross-entropy search over
  task durations, whole-state checkpoints.
"""

from ocrl.learning.curriculum.runner import CurriculumConfig, parse_options, run_curriculum
from ocrl.learning.curriculum.tasks import CURRICULA, SYSTEMS, make_task

__all__ = ["CurriculumConfig", "run_curriculum", "parse_options", "make_task", "CURRICULA", "SYSTEMS"]

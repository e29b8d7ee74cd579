"""ocrl: optimal control first, reinforcement learning where the model falls short.

One installed name with five subpackages, each importable on its own and layered in one
direction (a lower layer never imports a higher one):

``ocrl.models``
    Robot models: Pinocchio models, their CasADi twins, numeric plants.
``ocrl.ocp``
    Optimal control problems as data, multiple shooting, IPOPT and SQP, RTI and ideal NMPC, LQR,
    the controller protocol and closed loops.
``ocrl.estimation``
    Moving horizon estimation, EKF/UKF baselines, adaptive control.
``ocrl.learning``
    gymnasium environments, the Stable-Baselines3 layer, RL compensators beside a controller.
``ocrl.benchmarks``
    The study engine, the benchmark studies and the ``ocrl`` command line.

Importing ``ocrl`` imports none of them (``import ocrl.ocp`` loads what it needs).
"""

__version__ = "0.2.0"

__all__ = ["__version__"]

"""Learned residual dynamics inside the NMPC against structural mismatch: the comparison of
``ocrl mismatch`` runs with the learning methods (NMPC-learned, RL-adapt, MPML) on the
cart-pendulum and the acrobot, and :mod:`.collect`, which gathers their study folders into the
record ``benchmarks/records/residual_mismatch/``. The findings are in this folder's README.md."""

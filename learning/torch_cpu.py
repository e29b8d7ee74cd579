"""Torch settings for CPU training: thread count and flushing of denormal floats.

Adam's moment estimates of parameters whose gradient is exactly zero (dead ReLU units, a
saturated actor) decay geometrically into the denormal range (|x| < 1.2e-38 in float32), where
x86 arithmetic is ~100x slower. Over a 300k-step DDPG run this made the updates several times
slower (``benchmarks/denormal_train.py`` measures it). Flushing denormals to zero changes values
only below 1.2e-38.
"""

from __future__ import annotations


def configure_torch_cpu(threads: int = 1, flush_denormal: bool = True) -> bool:
    """Set torch's intra-op threads and (by default) flush denormal floats to zero.

    Parameters
    ----------
    threads : int
        Intra-op threads (>= 1; one per process when several trainings share the machine).
    flush_denormal : bool
        Flush denormals to zero (needs SSE3; ignored where unsupported).

    Returns
    -------
    bool
        Whether denormals are now flushed.
    """
    import torch

    if int(threads) < 1:
        raise ValueError(f"threads must be >= 1, got {threads!r}")
    torch.set_num_threads(int(threads))
    return bool(torch.set_flush_denormal(bool(flush_denormal)))

"""What denormal floats cost a CPU training step, and what flushing them to zero saves.

Measures, in this process, with torch on one thread:

* ``matmul_us`` - one DDPG-sized layer (minibatch 64 x 400 inputs times a 400 x 300 weight) with
  normal operands, with half of the weight's rows denormal (1e-40), and the same with
  ``torch.set_flush_denormal(True)``; ratios to the normal case;
* ``adam_us`` - one Adam step of that 400 x 300 weight whose gradient is zero and whose moment
  estimates have decayed into the denormal range (what dead units' moments do after a few
  hundred / tens of thousands of steps), flush off and on, against normal moments.

``learning.torch_cpu.configure_torch_cpu`` turns flushing on for every training of the toolbox.

Usage: ``python -m ocrl.benchmarks.perf_denormal [--repeats 500] [--out FILE]``
"""

from __future__ import annotations

import argparse
import sys
import time

from ocrl.io import emit_json, provenance


def _time_us(fn, repeats: int) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t0) / repeats * 1e6


def main(argv: list[str] | None = None) -> int:
    import torch

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=500)
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    if args.repeats < 1:
        p.error("--repeats must be >= 1")
    torch.set_num_threads(1)
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(64, 400, generator=gen)
    w = torch.randn(400, 300, generator=gen)
    w_den = w.clone()
    w_den[:200] *= 1e-40  # denormal in float32 (< 1.2e-38)

    def adam_step(scale: float):
        p_ = torch.nn.Parameter(torch.randn(400, 300, generator=gen))
        opt = torch.optim.Adam([p_], lr=1e-4)
        p_.grad = torch.zeros_like(p_)
        opt.step()  # creates the state
        st = opt.state[p_]
        st["exp_avg"].fill_(1e-3 * scale)
        st["exp_avg_sq"].fill_(1e-6 * scale)
        return lambda: opt.step()

    res: dict[str, dict[str, float]] = {"matmul_us": {}, "adam_us": {}}
    for flush in (False, True):
        torch.set_flush_denormal(flush)
        tag = "flush" if flush else "no_flush"
        res["matmul_us"][f"normal_{tag}"] = _time_us(lambda: x @ w, args.repeats)
        res["matmul_us"][f"denormal_{tag}"] = _time_us(lambda: x @ w_den, args.repeats)
        res["adam_us"][f"normal_{tag}"] = _time_us(adam_step(1.0), args.repeats)
        # moments 1e-41 / 1e-44: denormal without flushing (flushing zeroes them as they are read)
        res["adam_us"][f"denormal_{tag}"] = _time_us(adam_step(1e-38), args.repeats)
    torch.set_flush_denormal(False)
    for k in ("matmul_us", "adam_us"):
        r = res[k]
        r["ratio_denormal_to_normal_no_flush"] = r["denormal_no_flush"] / r["normal_no_flush"]
        r["ratio_denormal_to_normal_flush"] = r["denormal_flush"] / r["normal_no_flush"]
    out = {"benchmark": "perf_denormal", **res, "provenance": provenance(vars(args))}
    emit_json(out, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

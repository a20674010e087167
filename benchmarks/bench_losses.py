"""SSIM of L_p: `dacsac_lite.losses.ssim` against `kornia.metrics.ssim` (the same map), forward and forward+backward.

Cases: the images L_p compares in one training step of the CPU preset (4 pairs of batch 4: [16,3,64,208]) and of
the paper preset ([16,3,256,832]), window 3, one gradient-carrying image (the warped one), as in training.
Also the whole per-pixel L_p error (`photometric_error`: L1 + SSIM) at the CPU preset's size.

Prints a table and writes benchmarks/results/losses.json.
Usage: python benchmarks/bench_losses.py [--repeats N] [--threads N] [--quick]   (--quick: the CPU preset only)
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import kornia
import torch

from dacsac_lite.losses import photometric_error, ssim

RESULTS = Path(__file__).resolve().parent / "results" / "losses.json"
SIZES = {"lite 208x64": (64, 208), "paper 832x256": (256, 832)}


def median_ms(fn: Callable[[], object], repeats: int) -> float:
    """Median milliseconds per call of `fn` over `repeats` calls, after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1000.0 * statistics.median(times)


def case(height: int, width: int, repeats: int) -> dict[str, float]:
    """Forward and forward+backward ms of both SSIMs (and L_p's error with ours) on [16,3,height,width]."""
    g = torch.Generator().manual_seed(0)
    target = torch.rand(16, 3, height, width, generator=g)
    warped = (target + 0.05 * torch.randn(target.shape, generator=g)).clamp(0, 1).requires_grad_()
    row = {}
    for name, fn in (("ours", lambda: ssim(target, warped, 3)), ("kornia", lambda: kornia.metrics.ssim(target, warped, 3))):
        row[f"{name}_forward_ms"] = median_ms(fn, repeats)
        row[f"{name}_forward_backward_ms"] = median_ms(lambda: fn().mean().backward(), repeats)
    row["speedup_forward_backward"] = row["kornia_forward_backward_ms"] / row["ours_forward_backward_ms"]
    row["max_abs_difference"] = float((ssim(target, warped) - kornia.metrics.ssim(target, warped, 3)).abs().max().detach())
    row["photometric_error_forward_backward_ms"] = median_ms(lambda: photometric_error(target, warped).mean().backward(), repeats)
    return row


def main() -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--quick", action="store_true", help="the CPU preset's size only")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    sizes = {k: v for k, v in SIZES.items() if not args.quick or k.startswith("lite")}
    results = {"machine": platform.processor() or platform.machine(), "threads": args.threads, "cases": {}}
    print(f"{'case':16s} {'ours fwd':>9s} {'kornia fwd':>11s} {'ours f+b':>9s} {'kornia f+b':>11s} {'speed-up':>9s} {'max diff':>9s}")
    for name, (height, width) in sizes.items():
        r = case(height, width, args.repeats)
        results["cases"][name] = r
        print(f"{name:16s} {r['ours_forward_ms']:9.1f} {r['kornia_forward_ms']:11.1f} {r['ours_forward_backward_ms']:9.1f} "
              f"{r['kornia_forward_backward_ms']:11.1f} {r['speedup_forward_backward']:8.1f}x {r['max_abs_difference']:9.1e}  (ms)")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(results, indent=1))
    print(f"wrote {RESULTS}")
    return results


if __name__ == "__main__":
    main()

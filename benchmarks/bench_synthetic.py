"""Synthetic world generation speed: frames per second of `render_sequence` (all ground truth included),
and how much of their 2D boxes the moving cars fill.

Target: 20 frames/s or more at 416x128 on 2 CPU cores. Measured for 1 and 2 torch threads (on a
loaded machine a second thread can cost more than it gives), at 416x128 and 832x256.

Box fill: the "box alone" baseline of moving-object segmentation (every pixel of a moving car's box is
called moving) scored against the car's mask, as the mean IoU over the moving cars' boxes of every frame
(`synthetic.box_fill`), for the tight boxes and for boxes widened by the paper's random margin of up to
10 %, over 10 seeds of 20 frames at 208x64 and 416x128. Target: at most 0.7 with the margin.

    python benchmarks/bench_synthetic.py [--quick]

Prints tables and writes benchmarks/results/synthetic.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import torch

from dacsac_lite.data.synthetic import box_fill, render_sequence

SIZES = [(128, 416), (256, 832)]
FILL_SIZES = [(64, 208), (128, 416)]


def frames_per_second(height: int, width: int, frames: int, repeats: int, seed: int = 0) -> tuple[float, float]:
    """Best of `repeats` renders of a `frames`-frame sequence (after a warm-up): (frames per wall-clock
    second, frames per CPU second of this process; the second is what an idle machine would give)."""
    render_sequence(2, height, width, seed)
    wall, cpu = float("inf"), float("inf")
    for r in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        render_sequence(frames, height, width, seed + r)
        wall = min(wall, time.perf_counter() - start)
        cpu = min(cpu, time.process_time() - start_cpu)
    return frames / wall, frames / cpu


def mean_box_fill(height: int, width: int, frames: int, seeds: int) -> dict:
    """`box_fill` pooled over the moving cars' boxes of `seeds` sequences (seed k, margins drawn with seed k)."""
    fills = [box_fill(render_sequence(frames, height, width, seed), seed=seed) for seed in range(seeds)]
    boxes = sum(f["boxes"] for f in fills)
    pooled = {key: sum(f[key] * f["boxes"] for f in fills if f["boxes"]) / boxes for key in ("tight", "margin")}
    return {"height": height, "width": width, "seeds": seeds, "frames": frames, "moving_boxes": boxes,
            "box_alone_iou_tight": round(pooled["tight"], 4), "box_alone_iou_margin_10pct": round(pooled["margin"], 4)}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short smoke run (5 frames, one repeat)")
    args = parser.parse_args(argv)
    frames, repeats = (5, 1) if args.quick else (20, 3)
    default_threads = torch.get_num_threads()
    rows = []
    for threads in (1, 2):
        torch.set_num_threads(threads)
        for height, width in SIZES:
            fps, cpu_fps = frames_per_second(height, width, frames, repeats)
            rows.append(
                {
                    "height": height,
                    "width": width,
                    "threads": threads,
                    "frames_per_second": round(fps, 2),
                    "frames_per_cpu_second": round(cpu_fps, 2),
                }
            )
            print(f"{width}x{height}  threads={threads}  {fps:6.1f} frames/s  ({cpu_fps:6.1f} frames per CPU second)")
    torch.set_num_threads(default_threads)
    seeds, fill_frames = (2, 5) if args.quick else (10, 20)
    fill = [mean_box_fill(height, width, fill_frames, seeds) for height, width in FILL_SIZES]
    for row in fill:
        print(
            f"{row['width']}x{row['height']}  box alone IoU over {row['moving_boxes']} moving-car boxes: "
            f"tight {row['box_alone_iou_tight']:.3f}, 10 % margin {row['box_alone_iou_margin_10pct']:.3f}"
        )
    result = {
        "benchmark": "synthetic world generation (render_sequence, all ground truth)",
        "frames_per_sequence": frames,
        "repeats_best_of": repeats,
        "quick": args.quick,
        "cpu_count": os.cpu_count(),
        "load_average_1min": os.getloadavg()[0],
        "machine": platform.processor() or platform.machine(),
        "torch": torch.__version__,
        "results": rows,
        "box_fill": fill,
    }
    out = Path(__file__).parent / "results" / "synthetic.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print(f"wrote {out}")
    return result


if __name__ == "__main__":
    main()

"""Time of one pipeline forward + objective + backward (`DacsacModel`, phase-3 weights, all losses on).

Cases (`CASES`): the CPU preset ("lite") at its resolution 208x64 with batch 4 (the paper's mini-batch) and 1,
and 832x256 (the paper's KITTI resolution) with the "lite" and the "paper" preset, batch 1 (batch 4 of the
paper preset takes minutes per step on two CPU cores; `--batch` sets one batch size for every case), and the
CPU preset with the motion options of the ladder's rung 3 (`RUNG3`: rigid boxes and the box search, "rung3").
A batch is one 3-frame snippet of the synthetic world (so CSAC sees real boxes) repeated; 4 pairs per
snippet (both directions). Times are after one warm-up call; `forward_s` is the forward pass and the
objective, `forward_backward_s` adds `backward()`.

Prints a table and writes benchmarks/results/pipeline.json. `--quick`: lite at 208x64, batch 1, 1 repeat.
Usage: python benchmarks/bench_pipeline.py [--quick] [--repeats N] [--batch B] [--device cpu|cuda]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import torch

from dacsac_lite.data.synthetic import render_sequence
from dacsac_lite.nets import PRESETS
from dacsac_lite.objective import objective
from dacsac_lite.pipeline import DacsacModel
from dacsac_lite.train.config import load_config
from dacsac_lite.train.phases import get_phase
from dacsac_lite.train.trainer import build_model

RESULTS = Path(__file__).resolve().parent / "results" / "pipeline.json"
# the motion options of the ladder's rung 3 (benchmarks/bench_motion_ladder.py): one box motion, found by the search
RUNG3 = ["model.residual_in_boxes=true", "model.rigid_boxes=true", "model.motion_mask=true", "model.box_search=true",
         "model.box_owner=depth", "model.search_mask=true", "model.search_weight=3", "model.search_margin=0.01"]
CASES = [("lite", 64, 208, 4, []), ("lite", 64, 208, 4, RUNG3), ("lite", 64, 208, 1, []), ("lite", 256, 832, 1, []),
         ("paper", 256, 832, 1, [])]  # preset, height, width, batch, config overrides of the model


def snippet_batch(height: int, width: int, device: torch.device) -> dict:
    """One rendered 3-frame snippet in the collated batch format (batch 1)."""
    seq = render_sequence(3, height, width, seed=0)
    boxes = [[b.to(device) for b in seq.boxes]]
    return {"images": seq.images[None].to(device), "K": seq.K[None].to(device), "boxes": boxes}


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def time_case(model: DacsacModel, batch: dict, repeats: int, device: torch.device) -> dict[str, list[float]]:
    """Seconds of forward+objective and of forward+objective+backward, per repeat, after one warm-up.

    Wall time, and the process's CPU time of the whole step (`time.process_time`: less distorted than wall
    time when other jobs share the CPU; with one torch thread it is the single-core time of the step).
    """
    weights = get_phase(3).weights
    times = {"forward_s": [], "forward_backward_s": [], "forward_backward_cpu_s": []}
    for i in range(repeats + 1):
        model.zero_grad(set_to_none=True)
        _sync(device)
        start, cpu_start = time.perf_counter(), time.process_time()
        total, _ = objective(model(batch), batch, weights)
        _sync(device)
        middle = time.perf_counter()
        total.backward()
        _sync(device)
        end, cpu_end = time.perf_counter(), time.process_time()
        if i > 0:
            times["forward_s"].append(middle - start)
            times["forward_backward_s"].append(end - start)
            times["forward_backward_cpu_s"].append(cpu_end - cpu_start)
    return times


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="lite preset at 208x64, batch 1, one repeat")
    parser.add_argument("--repeats", type=int, default=2, help="timed calls per case (after one warm-up)")
    parser.add_argument("--batch", type=int, default=None, help="one batch size for every case")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args(argv)
    device = torch.device(args.device)
    lite = PRESETS["lite"]
    cases = [("lite", lite.height, lite.width, 1, [])] if args.quick else CASES
    repeats = 1 if args.quick else args.repeats
    rows, snippets = [], {}
    print(f"{'preset':>6} {'motion':>7} {'size':>8} {'batch':>5} {'forward s':>10} {'fwd+bwd s':>10} {'fwd+bwd CPU s':>14}")
    for preset, height, width, batch_size, options in cases:
        batch_size = args.batch or batch_size
        motion = "rung3" if options else "paper"
        torch.manual_seed(0)
        model = (build_model(load_config(None, [f"model.preset={preset}", *options])) if options
                 else DacsacModel(preset=preset)).to(device)
        if (height, width) not in snippets:
            snippets[height, width] = snippet_batch(height, width, device)
        one = snippets[height, width]
        batch = {
            "images": one["images"].repeat(batch_size, 1, 1, 1, 1),
            "K": one["K"].repeat(batch_size, 1, 1),
            "boxes": one["boxes"] * batch_size,
        }
        times = time_case(model, batch, repeats, device)
        row = dict(preset=preset, motion=motion, height=height, width=width, batch=batch_size, frames=3, pairs=4,
                   **times)
        row.update({f"median_{k}": statistics.median(v) for k, v in times.items()})
        rows.append(row)
        print(
            f"{preset:>6} {motion:>7} {width}x{height:<4} {batch_size:>5} {row['median_forward_s']:10.3f} "
            f"{row['median_forward_backward_s']:10.3f} {row['median_forward_backward_cpu_s']:14.3f}",
            flush=True,
        )
    result = dict(
        device=str(device),
        torch_threads=torch.get_num_threads(),
        load_average=os.getloadavg() if hasattr(os, "getloadavg") else None,
        machine=platform.processor() or platform.machine(),
        torch=torch.__version__,
        quick=args.quick,
        rows=rows,
    )
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2))
    print(f"wrote {RESULTS}")
    return result


if __name__ == "__main__":
    main()

"""Speed of the two projection functions (paper §3.1) at the paper's KITTI resolution, 832 x 256, batch 4.

`inverse_warp` (Eq. 2, with and without the residual field and the source depth of the geometric loss)
and `forward_warp` (Eq. 1, the z-buffer splat, `upscale` 1 and 2 = the pipeline's `DEFAULT_SPLAT_UPSCALE`),
next to the splat as it was before issue 20 (`tests/forward_warp_reference.py`: all sub-pixel samples at
once), all timed in the same rounds of one process. Target (issue 20): `forward_warp` at the pipeline's
default quality (upscale 2) at most 2x the time of `inverse_warp`.

Quality (`--quality`, the stage-1 splat of the synthetic world at 416x128, frame t into frame t+1 with the
true depth and pose, library and reference): the hole fraction inside the image and the median relative
depth error on static pixels, for upscale 1 and 2.

Prints a table and writes `benchmarks/results/geometry.json`.

    python benchmarks/bench_geometry.py            # full run (CPU)
    python benchmarks/bench_geometry.py --quick    # smoke run: small image, few repeats
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import sys

import torch

from dacsac_lite.data.synthetic import render_sequence
from dacsac_lite.geometry import forward_warp, inverse_warp, invert_pose, pose_vec2mat

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from forward_warp_reference import forward_warp_reference  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "geometry.json"


def _inputs(batch: int, height: int, width: int, device: str, seed: int = 0) -> dict:
    """A road-like scene: depth growing towards the horizon, random images, a forward-driving pose."""
    g = torch.Generator().manual_seed(seed)
    v = torch.arange(height, dtype=torch.float32).view(1, 1, height, 1)
    depth = (1.65 * 0.9 * width / (v - 0.45 * height).clamp(min=1.0)).clamp(max=80.0)
    depth = (depth + torch.rand(batch, 1, height, width, generator=g)).to(device)
    K = torch.tensor([[0.58 * width, 0.0, (width - 1) / 2], [0.0, 1.92 * height, (height - 1) / 2], [0.0, 0.0, 1.0]])
    vec = torch.tensor([[0.02, 0.01, 1.0, 0.002, 0.01, 0.001]]).expand(batch, 6)
    return {
        "image": torch.rand(batch, 3, height, width, generator=g).to(device),
        "depth": depth,
        "K": K.expand(batch, 3, 3).contiguous().to(device),
        "T": pose_vec2mat(vec).to(device),
        "residual": (0.1 * torch.randn(batch, 3, height, width, generator=g)).to(device),
    }


def _time_round_robin(cases: dict, repeats: int, warmup: int, device: str) -> dict:
    """Time every case, run in turn `repeats` times, so that load from other jobs hits all alike.

    Returns per case the median and minimum wall time, and the median process CPU time (all threads),
    which other jobs on a shared machine disturb much less than the wall time.
    """
    sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)
    for _ in range(warmup):
        for fn in cases.values():
            fn()
    sync()
    wall = {name: [] for name in cases}
    cpu = {name: [] for name in cases}
    for _ in range(repeats):
        for name, fn in cases.items():
            start, start_cpu = time.perf_counter(), time.process_time()
            fn()
            sync()
            wall[name].append(1000.0 * (time.perf_counter() - start))
            cpu[name].append(1000.0 * (time.process_time() - start_cpu))
    return {
        name: {
            "median_ms": statistics.median(wall[name]),
            "min_ms": min(wall[name]),
            "cpu_median_ms": statistics.median(cpu[name]),
            "repeats": repeats,
        }
        for name in cases
    }


def run(batch: int, height: int, width: int, repeats: int, warmup: int, device: str) -> dict:
    """Time every case; returns the JSON record."""
    x = _inputs(batch, height, width, device)
    cases = {
        "inverse_warp": lambda: inverse_warp(x["image"], x["depth"], x["T"], x["K"]),
        "inverse_warp_residual_srcdepth": lambda: inverse_warp(
            x["image"], x["depth"], x["T"], x["K"], residual=x["residual"], src_depth=x["depth"]
        ),
        "forward_warp": lambda: forward_warp(x["image"], x["depth"], x["T"], x["K"]),
        "forward_warp_upscale2": lambda: forward_warp(x["image"], x["depth"], x["T"], x["K"], upscale=2),
    }
    if not device.startswith("cuda"):  # the reference is written for the CPU
        cases["reference_forward_warp"] = lambda: forward_warp_reference(x["image"], x["depth"], x["T"], x["K"])
        cases["reference_forward_warp_upscale2"] = lambda: forward_warp_reference(
            x["image"], x["depth"], x["T"], x["K"], upscale=2
        )
    with torch.no_grad():
        timings = _time_round_robin(cases, repeats, warmup, device)

    def ratio(name: str, stat: str) -> float:
        return timings[name][stat] / timings["inverse_warp"][stat]

    return {
        "topic": "geometry",
        "config": {"batch": batch, "height": height, "width": width, "device": device, "repeats": repeats, "warmup": warmup},
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "cpu_count": os.cpu_count(),
            "torch_threads": torch.get_num_threads(),
            "torch": torch.__version__,
            "cuda_device": torch.cuda.get_device_name() if device.startswith("cuda") else None,
        },
        "timings": timings,
        "ratios": {
            f"{name}_over_inverse_warp_{stat[:-3]}": ratio(name, stat)
            for name in timings
            if name.startswith(("forward", "reference"))
            for stat in ("median_ms", "min_ms", "cpu_median_ms")
        },
        "target": {"forward_warp_upscale2_over_inverse_at_most": 2.0},
    }


def quality(height: int = 128, width: int = 416) -> dict:
    """Stage-1 splat of the synthetic world (frame 1 into frame 2, true depth and pose): holes and depth error.

    `holes_inner`: fraction of target pixels no point reached, 8 rows and 16 columns in from the border (the
    border sees what frame 1 did not); `median_rel_depth_error_static`: median |D_hat - D_2| / D_2 over pixels
    where a static point landed on a static pixel.
    """
    seq = render_sequence(3, height, width, seed=0)
    P = seq.cam_to_world.double()
    T = (invert_pose(P[2:3]) @ P[1:2]).float()
    src = torch.cat([seq.images[1:2], seq.moving_masks[1:2].float()], 1)
    gt, moving = seq.depth[2:3], seq.moving_masks[2:3]
    out = {}
    for upscale in (1, 2):
        library = forward_warp(src, seq.depth[1:2], T, seq.K[None], upscale=upscale)
        runs = {"library": (library.image, library.depth, library.valid),
                "reference": forward_warp_reference(src, seq.depth[1:2], T, seq.K[None], upscale)}
        for name, (image, depth, valid) in runs.items():
            static = valid & ~moving & (image[:, 3:] == 0)
            out[f"{name}_upscale{upscale}"] = {
                "holes_inner": float((~valid[..., 8:-8, 16:-16]).float().mean()),
                "median_rel_depth_error_static": float(((depth - gt).abs() / gt)[static].median()),
            }
    return {"height": height, "width": width, **out}


def main(argv: list[str] | None = None) -> dict:
    """Parse arguments, run, print a table and write the JSON file."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smoke run: 208x64, batch 2, 2 repeats")
    parser.add_argument("--device", default="cpu", help="cpu (the issue's setting) or cuda")
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's choice)")
    parser.add_argument("--quality", action="store_true", help="also the holes and depth error of the splat (416x128)")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    if args.quick:
        record = run(batch=2, height=64, width=208, repeats=2, warmup=1, device=args.device)
    else:
        record = run(batch=4, height=256, width=832, repeats=args.repeats, warmup=2, device=args.device)
    cfg = record["config"]
    print(f"geometry at {cfg['width']}x{cfg['height']}, batch {cfg['batch']}, {cfg['device']} "
          f"({record['machine']['torch_threads']} threads)")
    for name, t in record["timings"].items():
        print(f"  {name:32s} wall median {t['median_ms']:8.1f} ms   min {t['min_ms']:8.1f} ms   "
              f"cpu median {t['cpu_median_ms']:8.1f} ms")
    for name, r in record["ratios"].items():
        print(f"  {name:52s} {r:.2f}x")
    if args.quality:
        record["quality"] = quality()
        for name, q in record["quality"].items():
            if isinstance(q, dict):
                print(f"  {name:28s} holes inside {100 * q['holes_inner']:6.2f} %   median rel depth error (static) "
                      f"{q['median_rel_depth_error_static']:.5f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=2))
    print(f"wrote {args.out}")
    return record


if __name__ == "__main__":
    main()

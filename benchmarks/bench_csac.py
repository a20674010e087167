"""Speed, memory and sampling choices of CSAC (paper §3.3, Algorithm 1) on batches of KITTI-like boxes.

Batch 4, 8 boxes per image of car-like sizes, at 416x128 and 832x256. Compares `csac.csac_loss` (vectorised
over every box and hypothesis, `dacsac_lite.csac_kernels`) with `csac.algorithm1`, the per-box,
per-hypothesis Python loop (its inner work vectorised over the pixels of the set, as a CPU implementation of
the paper would run), forward and backward. Also measures:

- the arithmetic floor: one elementwise pass over the `[sets, hypotheses, pixels]` score entries;
- peak memory (CPU: the process's resident high-water mark, reset before each call; GPU: the allocator's);
- the `num_hypotheses` trade-off: spread of the loss over generator seeds against the time (8 ... 128).

Speed-ups are medians over 15 rounds of the ratio of two CPU times measured back to back (with quartiles),
because this machine's speed drifts by +-30 % over minutes. Prints tables and writes
`benchmarks/results/csac.json` (including the `MALLOC_*` environment, see below).

    python benchmarks/bench_csac.py                  # full run, CPU, 1 thread
    python benchmarks/bench_csac.py --quick          # smoke run: small images, few repeats
    python benchmarks/bench_csac.py --device cuda    # also time the library on the GPU (loop stays on CPU)
    python benchmarks/bench_csac.py --speed-only     # the speed table only (scripts/gpu_check.sh)

The allocator matters for the vectorised code, not for the loop: glibc's malloc hands freed heap memory back to
the system when more than its trim threshold (tens of MB) lies free at the top, and a call whose temporaries
exceed it page-faults them afresh on the next call (the loop's temporaries are small and reused). The library
keeps most of its footprint under that (one saved gradient factor, packed rows freed early: 450-3,300 page
faults per call at 832x256 instead of 9,400), but the `[B,3,H,W]` gradient itself is large enough to be mapped
anew on most calls. A long-running training process keeps its heap; to measure that case:

    MALLOC_TRIM_THRESHOLD_=1000000000 MALLOC_MMAP_THRESHOLD_=1000000000 python benchmarks/bench_csac.py

The loop is bound by Python overhead and the library by memory traffic, and this machine's speed changes the
two differently: the loop's time ranged 522-829 ms at 832x256 over one evening, so a speed-up is a property of
the machine state as well as of the code (the code of 2026-12-14, b1f5071, measured right next to this one
in the same state: num_queries=64 11.1x and 12.4x against 14.5x and 13.0x).

Measured on this project's 2-core CPU, 1 thread, idle machine (2026-12-15), batch 4, 8 boxes per image;
speed-up of the median round over the loop, range of three runs with the default malloc / one with the heap
kept. The loop then was `tests/csac_reference.py`, the loop that became `csac.algorithm1` (issue 21), and
`num_queries` the option removed with it (below):

| | 416x128 | 832x256 |
|---|---|---|
| reference loop, CPU ms (min) | 195-311 / 339 | 522-817 / 829 |
| exact (32 hypotheses) | 9.3-10.0x / 10.7x | 5.6-6.2x / 6.3x |
| num_queries 32, 64, 128, 256 | 15.8-20.5x / 17.7-20.8x | 12.1-15.1x / 13.4-14.7x |
| exact over the one-pass floor | 14.3-16.6 / 14.4 | 12.8-13.9 / 13.3 |
| peak memory (MB), default malloc: exact vs loop | 10.3-11.3 vs 9.8-10.4 | 40.1-50.6 vs 44.3-46.2 |

The measured choices of `dacsac_lite.csac` and `dacsac_lite.csac_kernels`:

- `csac.DEFAULT_NUM_HYPOTHESES` = 32 (the paper does not give N): the knee of the trade-off between the loss's
  dependence on the draw and time. On 5 scenes of 4 images x 8 car-like boxes at 416x128, 40 seeds each
  (relative std of the loss, mean relative gap to the exhaustive loss, CPU time of forward + backward
  relative to 32 hypotheses, median of paired rounds, 1 thread, range of three runs): 8: 8.7 %, 13.8 %,
  0.62-0.64; 16: 6.3 %, 7.1 %, 0.74-0.75; 32: 3.0 %, 3.4 %, 1; 64: 2.0 %, 2.2 %, 1.46-1.50; 128: 1.3 %,
  1.5 %, 2.29-2.46. From 16 to 32 the spread halves for about 1.35x the time; from 32 to 64 it falls by only
  a third for about 1.5x the time.
- `csac_kernels.DEFAULT_CHUNK_SIZE` = 2^17 score entries: 27.7 ms at 416x128 against 30.5 (2^16) and 28.8
  (2^18); 127.8 ms at 832x256, 2^18 and 2^19 within 0.5 % of it (forward + backward, exact scores, median of
  12, 1 thread).
- `csac_kernels.SIGMOID_LIMIT`: CPU sigmoid kernels take a slow overflow path for |z| > ~88, 6-10x slower per
  entry; `csac_kernels.magnitude` sums squares axis by axis because `torch.linalg.vector_norm` reduces
  3-vectors stored axis by axis about 10x slower on CPU; `scatter_vectors_` uses `scatter_add_`, the same sums
  as `index_add_` in 0.8 instead of 1.4 ms.
- `num_queries` (removed, issue 21: nothing but this benchmark and the tests used it) scored each hypothesis
  on that many random vectors of its set instead of all, an approximation of Eq. 3. On one scene of the
  speed table it changed the chosen hypothesis of 52-86 % of the sets and the loss by 18-39 % (256 down to 32
  queries), for about 2x speed on CPU: not worth it for training.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import math
import os
import platform
import re
import statistics
import time
from pathlib import Path

import torch

import dacsac_lite.csac as csac
import dacsac_lite.csac_kernels as kernels

RESULTS = Path(__file__).resolve().parent / "results" / "csac.json"


def make_scene(batch: int, height: int, width: int, boxes_per_image: int, seed: int = 0, device: str = "cpu"):
    """Car-like boxes on a far background: residual [B,3,H,W], depth [B,1,H,W], boxes (list of B [N,4]).

    Box heights are log-uniform from 12 to 80 rows at 128 rows (scaled with the image), aspect 1 to 2.5, as
    KITTI cars. Each box holds a near object over its inner ~75 %, moving rigidly with the motion variation
    of the paper's Fig. 4 (magnitude gain 0.3 ... 1 varying smoothly over the object); the background has a
    small smooth residual (2 cm, as a network's output) plus 2 mm of noise.
    """
    g = torch.Generator().manual_seed(seed)
    s = height / 128
    depth = 30.0 + 5.0 * torch.rand(batch, 1, height, width, generator=g)
    u = torch.linspace(0, 1, width).view(1, 1, 1, width)
    v = torch.linspace(0, 1, height).view(1, 1, height, 1)
    freq = 0.5 + 1.5 * torch.rand(2, batch, 3, 1, 1, generator=g)
    phase = 6.28 * torch.rand(2, batch, 3, 1, 1, generator=g)
    smooth = torch.sin(6.28 * freq[0] * u + phase[0]) * torch.cos(6.28 * freq[1] * v + phase[1])
    residual = 0.02 * smooth + 0.002 * torch.randn(batch, 3, height, width, generator=g)
    boxes = []
    for b in range(batch):
        h = s * torch.exp(math.log(12) + torch.rand(boxes_per_image, generator=g) * math.log(80 / 12))
        w = h * (1.0 + 1.5 * torch.rand(boxes_per_image, generator=g))
        x1 = torch.rand(boxes_per_image, generator=g) * (width - w)
        y1 = torch.rand(boxes_per_image, generator=g) * (height - h)
        box = torch.stack([x1, y1, x1 + w, y1 + h], 1)
        for x1_, y1_, x2_, y2_ in box.tolist():
            u0, u1 = math.ceil(x1_ + 0.125 * (x2_ - x1_)), math.ceil(x2_ - 0.125 * (x2_ - x1_))
            v0, v1 = math.ceil(y1_ + 0.125 * (y2_ - y1_)), math.ceil(y2_ - 0.125 * (y2_ - y1_))
            if u1 <= u0 or v1 <= v0:
                continue
            near = 5.0 + 20.0 * torch.rand(1, generator=g)
            depth[b, 0, v0:v1, u0:u1] = near + 0.5 * torch.rand(v1 - v0, u1 - u0, generator=g)
            t = 0.5 * torch.randn(3, generator=g)
            phase = 6.28 * torch.rand(2, generator=g)
            uu = torch.linspace(0, 3, u1 - u0)[None, :] + phase[0]
            vv = torch.linspace(0, 2, v1 - v0)[:, None] + phase[1]
            gain = 0.65 + 0.35 * torch.sin(uu) * torch.cos(vv)
            residual[b, :, v0:v1, u0:u1] = t[:, None, None] * gain
        boxes.append(box)
    return residual.to(device), depth.to(device), [bx.to(device) for bx in boxes]


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def _time_round_robin(cases: dict, repeats: int, device: str) -> dict:
    """Run every case in turn `repeats` times (after one warm-up) so that load from other jobs hits all alike.

    Per case: minimum and median wall time, minimum process CPU time (what the shared machine disturbs least)
    and the CPU time of every round (`cpu_rounds_ms`), for speed-ups paired round by round (`_paired_speedup`).
    """
    for fn in cases.values():
        fn()
    _sync(device)
    wall = {k: [] for k in cases}
    cpu = {k: [] for k in cases}
    for _ in range(repeats):
        for k, fn in cases.items():
            t0, c0 = time.perf_counter(), time.process_time()
            fn()
            _sync(device)
            wall[k].append(1000.0 * (time.perf_counter() - t0))
            cpu[k].append(1000.0 * (time.process_time() - c0))
    return {
        k: {"wall_min_ms": min(wall[k]), "wall_median_ms": statistics.median(wall[k]), "cpu_min_ms": min(cpu[k]),
            "cpu_rounds_ms": cpu[k]}
        for k in cases
    }


def _paired_speedup(slow: dict, fast: dict) -> dict:
    """Speed-up of `fast` over `slow` (two `_time_round_robin` entries) from CPU times of the same rounds.

    The machine's speed drifts over seconds (other virtual machines on the host), so each round's ratio
    compares two calls run back to back; the median and quartiles of those ratios are robust to the drift.
    Also the ratio of the minimum times, as in earlier notes.
    """
    ratios = sorted(a / b for a, b in zip(slow["cpu_rounds_ms"], fast["cpu_rounds_ms"]))
    quartiles = statistics.quantiles(ratios, n=4) if len(ratios) > 1 else ratios * 3
    return {"median": statistics.median(ratios), "q1": quartiles[0], "q3": quartiles[2],
            "of_minima": slow["cpu_min_ms"] / fast["cpu_min_ms"]}


def _peak_memory_mb(fn, device: str) -> float | None:
    """Extra memory (MiB) at the peak of `fn()`: CUDA allocator peak, or the CPU resident high-water mark.

    On CPU (Linux, glibc) free heap memory is first returned to the system and the high-water mark reset,
    so the mark's rise is the memory the call allocated at its peak (to within a page or so).
    """
    if device.startswith("cuda"):
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
        before = torch.cuda.memory_allocated()
        fn()
        torch.cuda.synchronize()
        return (torch.cuda.max_memory_allocated() - before) / 2**20
    status = Path("/proc/self/status")
    if not status.exists():
        return None

    def field(name: str) -> int:
        return int(re.search(rf"{name}:\s+(\d+)", status.read_text()).group(1))

    ctypes.CDLL("libc.so.6").malloc_trim(0)  # hand freed memory back, so that new allocations show in RSS
    Path("/proc/self/clear_refs").write_text("5")  # reset VmHWM to the current resident size
    before = field("VmRSS")
    fn()
    return (field("VmHWM") - before) / 1024


def _call(residual, depth, boxes, seed: int = 0, backward: bool = True, **kw):
    """One training-like use: forward with a seeded generator, then backward."""
    gen = torch.Generator(device=residual.device).manual_seed(seed)
    r = residual.detach().requires_grad_(backward)
    out = csac.csac_loss(r, depth, boxes, generator=gen, **kw)
    if backward:
        out.loss.backward()
    return out


def _loop_call(residual, depth, boxes, num_hypotheses):
    """`csac.algorithm1` on the CPU, forward and backward (the per-box loop)."""
    r = residual.detach().cpu().requires_grad_()
    out = csac.algorithm1(r, depth.cpu(), [b.cpu() for b in boxes], num_hypotheses=num_hypotheses,
                          generator=torch.Generator().manual_seed(0))
    out.loss.backward()
    return out


def _score_parts(residual, depth, boxes, num_hypotheses: int):
    """The inputs of the score stage (Algorithm 1, lines 10-11) and a function running only that stage."""
    B, _, H, W = residual.shape
    px = kernels.box_pixels(boxes, H, W, residual.device)
    blocks = kernels.set_blocks(kernels.otsu_foreground(depth.reshape(-1)[px.pixel], px), px)
    q = kernels.gather_vectors(residual, kernels.vector_index(blocks.pixel, H, W))
    gen = torch.Generator(device=residual.device).manual_seed(0)
    hyp = kernels.draw_hypotheses(blocks, num_hypotheses, gen)[0]
    hyp = kernels.gather_vectors(residual, kernels.vector_index(hyp, H, W))
    return px, blocks, q, hyp, lambda: kernels.hypothesis_scores(q, blocks.present, blocks.set_of, hyp, 30.0, 0.2,
                                                                 csac.EPS)


def _floor_pass(entries: int, device: str):
    """One elementwise pass (a sigmoid, in place, in chunks of `DEFAULT_CHUNK_SIZE`) over `entries` scores."""
    chunk = torch.rand(kernels.DEFAULT_CHUNK_SIZE, device=device)

    def run():
        for _ in range(math.ceil(entries / kernels.DEFAULT_CHUNK_SIZE)):
            chunk.sigmoid_()

    return run


def speed(height: int, width: int, args) -> dict:
    """Times, speed-ups and peak memory at one image size."""
    residual, depth, boxes = make_scene(args.batch, height, width, args.boxes, seed=0)
    N = args.num_hypotheses
    px, blocks, q, hyp, score_stage = _score_parts(residual, depth, boxes, N)
    entries = int(blocks.present.sum()) * N
    cases = {
        "reference_loop_cpu": lambda: _loop_call(residual, depth, boxes, N),
        "csac_exact_cpu": lambda: _call(residual, depth, boxes, num_hypotheses=N),
        "score_stage_cpu": score_stage,
        "floor_one_pass_cpu": _floor_pass(entries, "cpu"),
    }
    times = _time_round_robin(cases, args.repeats, "cpu")
    record = {
        "height": height,
        "width": width,
        "batch": args.batch,
        "boxes_per_image": args.boxes,
        "box_pixels": int(px.count.sum()),
        "sets": int(len(blocks.count)),
        "num_hypotheses": N,
        "score_entries": entries,
        "times": times,
        "peak_memory_mb": {
            "csac_exact_cpu": _peak_memory_mb(lambda: _call(residual, depth, boxes, num_hypotheses=N), "cpu"),
            "reference_loop_cpu": _peak_memory_mb(lambda: _loop_call(residual, depth, boxes, N), "cpu"),
        },
    }
    ref = times["reference_loop_cpu"]
    record["speedup_vs_loop_cpu"] = {k: _paired_speedup(ref, v) for k, v in times.items() if k.startswith("csac")}
    floor = times["floor_one_pass_cpu"]["cpu_min_ms"]
    record["times_over_floor"] = {k: times[k]["cpu_min_ms"] / floor for k in ("csac_exact_cpu", "score_stage_cpu")}
    if args.device.startswith("cuda"):
        r, d, bx = residual.to(args.device), depth.to(args.device), [b.to(args.device) for b in boxes]
        gpu_cases = {"csac_exact_gpu": lambda: _call(r, d, bx, num_hypotheses=N)}
        gpu_times = _time_round_robin(gpu_cases, max(args.repeats, 10), args.device)
        record["times"].update(gpu_times)
        record["peak_memory_mb"]["csac_exact_gpu"] = _peak_memory_mb(gpu_cases["csac_exact_gpu"], args.device)
        ref_wall = times["reference_loop_cpu"]["wall_min_ms"]
        record["speedup_gpu_vs_loop_cpu_wall"] = {k: ref_wall / v["wall_min_ms"] for k, v in gpu_times.items()}
    return record


def hypotheses_tradeoff(args) -> list[dict]:
    """Spread over generator seeds against time, for each number of hypotheses, on `args.scenes` scenes.

    Per scene: the relative standard deviation of the loss over `args.seeds` generator seeds, and that of the
    refined fg vectors (mean over boxes of the spread of `fg_motion` over its norm); averaged over the scenes.
    `exhaustive_loss_gap`: mean |loss - exhaustive loss| / exhaustive loss (the bias of sampling).
    Times (forward + backward on the first scene) are taken for every N in the same rounds, and
    `time_vs_default` is the median over rounds of the ratio to the default `num_hypotheses` of that round.
    """
    h, w = args.sizes[0]
    scenes = [make_scene(args.batch, h, w, args.boxes, seed=10 + i) for i in range(args.scenes)]
    exhaustive = [_call(*sc, backward=False, num_hypotheses=None).loss.item() for sc in scenes]
    rows = []
    for N in args.tradeoff:
        loss_spread, motion_spread, gap = [], [], []
        for sc, ex in zip(scenes, exhaustive):
            outs = [_call(*sc, seed=s, backward=False, num_hypotheses=N) for s in range(args.seeds)]
            losses = torch.tensor([o.loss.item() for o in outs])
            motions = torch.stack([o.fg_motion for o in outs])  # [seeds, K, 3]
            loss_spread.append(float(losses.std() / losses.mean()))
            motion_spread.append(float((motions.std(0).norm(dim=-1) / motions.mean(0).norm(dim=-1)).mean()))
            gap.append(float((losses - ex).abs().mean() / ex))
        rows.append({"num_hypotheses": N, "loss_rel_std": statistics.mean(loss_spread),
                     "fg_motion_rel_std": statistics.mean(motion_spread), "exhaustive_loss_gap": statistics.mean(gap)})
    times = _time_round_robin({N: lambda N=N: _call(*scenes[0], num_hypotheses=N) for N in args.tradeoff},
                              args.repeats, "cpu")
    default = times.get(args.num_hypotheses)
    for row in rows:
        row["cpu_min_ms"] = times[row["num_hypotheses"]]["cpu_min_ms"]
        row["time_vs_default"] = _paired_speedup(times[row["num_hypotheses"]], default)["median"] if default else None
    return rows


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small images, few repeats (smoke run)")
    parser.add_argument("--device", default="cpu", help="cpu, or cuda to also time the library on the GPU")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (1: stable on a shared machine)")
    parser.add_argument("--speed-only", action="store_true", help="only the speed table (no sampling studies)")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    args.batch, args.boxes, args.num_hypotheses = 4, 8, csac.DEFAULT_NUM_HYPOTHESES
    args.sizes = [(64, 208)] if args.quick else [(128, 416), (256, 832)]
    args.repeats = 2 if args.quick else 15
    args.seeds = 3 if args.quick else 40
    args.scenes = 1 if args.quick else 5
    args.tradeoff = [8, 32] if args.quick else [8, 16, 32, 64, 128]

    result = {
        "machine": {"platform": platform.platform(), "processor": platform.processor(), "torch": torch.__version__,
                    "threads": torch.get_num_threads(), "device": args.device,
                    "malloc_env": {k: v for k, v in os.environ.items() if k.startswith("MALLOC_")},
                    "gpu": torch.cuda.get_device_name() if args.device.startswith("cuda") else None},
        "speed": [],
    }
    for height, width in args.sizes:
        rec = speed(height, width, args)
        result["speed"].append(rec)
        print(f"\n{width}x{height}: {rec['box_pixels']} box pixels, {rec['sets']} sets, "
              f"{rec['num_hypotheses']} hypotheses, {rec['score_entries']} score entries")
        for k, v in rec["times"].items():
            sp = rec["speedup_vs_loop_cpu"].get(k)
            extra = f"  speed-up vs loop {sp['median']:.1f}x (quartiles {sp['q1']:.1f}-{sp['q3']:.1f})" if sp else ""
            print(f"  {k:24s} cpu {v['cpu_min_ms']:9.1f} ms   wall min {v['wall_min_ms']:9.1f} ms{extra}")
        print(f"  over the one-pass floor: {rec['times_over_floor']}")
        print(f"  peak memory (MB): {rec['peak_memory_mb']}")
        if "speedup_gpu_vs_loop_cpu_wall" in rec:
            print(f"  GPU vs CPU loop (wall): {rec['speedup_gpu_vs_loop_cpu_wall']}")
    if args.speed_only:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2))
        print(f"\nwrote {args.out}")
        return result
    result["num_hypotheses_tradeoff"] = hypotheses_tradeoff(args)
    print(f"\nnum_hypotheses  loss rel std  fg motion rel std  gap to exhaustive  cpu ms (fwd+bwd)"
          f"  time vs {args.num_hypotheses}")
    for r in result["num_hypotheses_tradeoff"]:
        ratio = f"{r['time_vs_default']:.2f}" if r["time_vs_default"] else "-"
        print(f"  {r['num_hypotheses']:12d}  {r['loss_rel_std']:12.4f}  {r['fg_motion_rel_std']:17.4f}"
              f"  {r['exhaustive_loss_gap']:17.4f}  {r['cpu_min_ms']:16.1f}  {ratio:>10s}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    print(f"\nwrote {args.out}")
    return result


if __name__ == "__main__":
    main()

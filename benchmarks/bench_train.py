"""Training-step speed of each phase, and the trainer's overhead over the two networks alone.

Cases: the CPU preset ("lite", 208x64, batch 4) and the paper preset ("paper", 832x256, batch 4, the
paper's KITTI setting). For each phase, the time of `Trainer.train_step` (forward of the two-stage pipeline,
objective with the phase's weights, backward, gradient norm, Adam step) on one batch of 3-frame synthetic
snippets, after one warm-up step.

Overhead ratio: the phase-3 step divided by forward + backward of the two networks alone on the same
inputs (DepthNet on every frame, MotionNet `ego` on every ordered pair and `residual` on every pair, as
the pipeline calls them, with the sum of their outputs as the loss), each pair of the two timed back to back,
the median over the repeats (the phase-3 time and the networks' are the medians of those pairs too).
Everything between - the warps, the eight losses, CSAC, Adam - is the overhead (aim: at most 1.5).

Shares of a phase-3 step (issue 20): the forward time of the networks (DepthNet, MotionNet ego and residual),
the warps (stage-1 forward warp, final inverse warp), CSAC (L_mr), the other losses (the objective less CSAC),
the box search (`model.box_search`, with `--config configs/reference.yaml`) and the rest (backward, gradient
norm, Adam), each timed around its calls in one step (median of the repeats).

Adam: one optimiser step over every parameter, PyTorch's per-tensor loop against the fused kernel that
`trainer.make_optimizer` uses (the trainer's steps above use it too).

Value checks (issue 20): a torch.profiler profile of one phase-3 step of the CPU preset, the self CPU time of
the operators of the value checks (`isfinite`, `all`, `any`, `det`, `_local_scalar_dense` = `.item()` / `bool()`)
as a share of the step, in the library's default (value checks only at the public entry, none inside the
training step) and in debug mode (every value check of every internal call, as before issue 20).

On CUDA (`--device cuda`, or automatically when a GPU is present): steps per second and peak memory of
the paper preset at 832x256 batch 4 in fp32 and with bf16 autocast.

Prints a table and writes benchmarks/results/train.json (train_<stem>.json with `--config`).
    python benchmarks/bench_train.py            # CPU preset and paper preset (paper: minutes per step on a CPU)
    python benchmarks/bench_train.py --quick    # CPU preset only, 1 repeat
    python benchmarks/bench_train.py --quick --config configs/reference.yaml   # the reference model's recipe
"""

from __future__ import annotations

import argparse
import contextlib
import json
import platform
import statistics
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import torch

import dacsac_lite.losses as losses_module
import dacsac_lite.pipeline as pipeline_module
import dacsac_lite.train.trainer as trainer_module
from dacsac_lite import valuecheck
from dacsac_lite.nets import DepthNet, MotionNet

from dacsac_lite.data.folders import collate_snippets
from dacsac_lite.data.synthetic import write_dataset
from dacsac_lite.pipeline import default_pairs
from dacsac_lite.train.config import load_config
from dacsac_lite.train.phases import apply_phase
from dacsac_lite.train.trainer import Trainer, TrainingObjective, make_optimizer, phase_of
from dacsac_lite.train.validation import to_device

RESULTS = Path(__file__).resolve().parent / "results" / "train.json"
CASES = [("lite", 64, 208, 4, 5), ("paper", 256, 832, 4, 1)]  # preset, height, width, batch, timed repeats


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def make_trainer(
    root: Path, preset: str, height: int, width: int, batch: int, device: str, bf16: bool, config: Path | None = None
) -> Trainer:
    """A trainer on a small synthetic dataset at the case's resolution (no validation, no logging to speak of);
    `config`: a YAML config whose model and loss settings to time (the library's defaults, the paper's, if None)."""
    cfg = load_config(config, [
        f"data.root={root}", f"data.height={height}", f"data.width={width}", "data.val_split=none",
        f"model.preset={preset}", f"train.batch_size={batch}", f"train.samples_per_epoch={batch}",
        "train.progress=false", f"train.device={device}", f"train.bf16={str(bf16).lower()}",
        f"train.out_dir={root / 'run'}",
    ])
    return Trainer(cfg)


def time_phase_steps(tr: Trainer, batch: dict, index: int, repeats: int) -> list[float]:
    """Seconds of `repeats` training steps of phase `index` (after one warm-up step)."""
    phase = phase_of(tr.cfg, index)
    params = apply_phase(phase, tr.model)
    opt = make_optimizer(params, tr.cfg.train)
    net = TrainingObjective(tr.model)
    times = []
    for i in range(repeats + 1):
        _sync(tr.device)
        t0 = time.perf_counter()
        tr.train_step(net, phase, params, opt, batch)
        _sync(tr.device)
        if i > 0:
            times.append(time.perf_counter() - t0)
    return times


def _frames(x: torch.Tensor, index: list[int]) -> torch.Tensor:
    """Frames `index` of x [B,S,...] stacked frame-major along the batch, as the pipeline stacks them."""
    return torch.cat([x[:, j] for j in index])


def time_networks_alone(tr: Trainer, batch: dict, repeats: int) -> list[float]:
    """Forward + backward of DepthNet and MotionNet alone on the inputs the pipeline gives them (phase 3)."""
    apply_phase(phase_of(tr.cfg, 3), tr.model)
    images = to_device(batch, tr.device)["images"]
    B, S, _, H, W = images.shape
    pairs = default_pairs(S)
    ordered = list(dict.fromkeys(p for a, b in pairs for p in ((a, b), (b, a))))
    depth_net, motion_net = tr.model.depth_net, tr.model.motion_net
    times = []
    for i in range(repeats + 1):
        _sync(tr.device)
        t0 = time.perf_counter()
        depths = depth_net(images.flatten(0, 1)).view(B, S, 1, H, W)
        a, b = [p[0] for p in ordered], [p[1] for p in ordered]
        ego = motion_net.ego(_frames(images, a), _frames(depths, a), _frames(images, b), _frames(depths, b))
        s, t = [p[0] for p in pairs], [p[1] for p in pairs]
        res = motion_net.residual(_frames(images, s), _frames(depths, s), _frames(images, t), _frames(depths, t))
        (depths.mean() + ego.sum() + res.mean()).backward()
        tr.model.zero_grad(set_to_none=True)
        _sync(tr.device)
        if i > 0:
            times.append(time.perf_counter() - t0)
    return times


def interleaved_times(tr: Trainer, batch: dict, repeats: int) -> list[tuple[float, float]]:
    """Seconds of (a phase-3 step, the networks alone), `repeats` pairs, each pair timed back to back (a machine
    whose speed drifts from minute to minute moves both alike)."""
    return [(time_phase_steps(tr, batch, 3, 1)[0], time_networks_alone(tr, batch, 1)[0]) for _ in range(repeats)]


PARTS = {  # part of a step: the (owner, attribute) of the functions timed for it
    "nets": [(DepthNet, "forward"), (MotionNet, "ego_vector"), (MotionNet, "residual")],
    "warps": [(pipeline_module, "forward_warp"), (pipeline_module, "inverse_warp")],
    "csac": [(losses_module, "csac_loss")],
    "search": [(pipeline_module, "search_z")],  # model.box_search (the reference recipe; absent otherwise)
    "losses": [(trainer_module, "objective")],  # less the CSAC time inside it
}
VALUE_CHECK_OPS = ("aten::isfinite", "aten::all", "aten::any", "aten::linalg_det", "aten::_local_scalar_dense")


@contextlib.contextmanager
def timed_parts(device: torch.device) -> Iterator[dict[str, float]]:
    """Within: every call of the functions of `PARTS` adds its forward seconds to the yielded dict (synchronised)."""
    spent = {name: 0.0 for name in PARTS}
    saved = []

    def wrap(fn, name):
        def timed(*args, **kwargs):
            _sync(device)
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                _sync(device)
                spent[name] += time.perf_counter() - t0
        return timed

    for name, targets in PARTS.items():
        for owner, attr in targets:
            saved.append((owner, attr, getattr(owner, attr)))
            setattr(owner, attr, wrap(getattr(owner, attr), name))
    try:
        yield spent
    finally:
        for owner, attr, fn in saved:
            setattr(owner, attr, fn)


def step_shares(tr: Trainer, batch: dict, repeats: int) -> dict[str, float]:
    """Share of a phase-3 step in nets, warps, CSAC, losses (forward) and the rest (backward, Adam); medians."""
    phase = phase_of(tr.cfg, 3)
    params = apply_phase(phase, tr.model)
    opt = make_optimizer(params, tr.cfg.train)
    net = TrainingObjective(tr.model)
    tr.train_step(net, phase, params, opt, batch)  # warm-up
    shares = []
    for _ in range(repeats):
        with timed_parts(tr.device) as spent:
            _sync(tr.device)
            t0 = time.perf_counter()
            tr.train_step(net, phase, params, opt, batch)
            _sync(tr.device)
            step = time.perf_counter() - t0
        spent["losses"] -= spent["csac"]
        spent["rest"] = step - sum(spent.values())
        shares.append({k: v / step for k, v in spent.items()})
    return {k: statistics.median(s[k] for s in shares) for k in shares[0]}


def value_check_profile(tr: Trainer, batch: dict, debug: bool) -> dict:
    """Self CPU time of the value checks' operators in one profiled phase-3 step, and their share of the step."""
    phase = phase_of(tr.cfg, 3)
    params = apply_phase(phase, tr.model)
    opt = make_optimizer(params, tr.cfg.train)
    net = TrainingObjective(tr.model)
    previous = valuecheck.set_debug(debug)
    try:
        tr.train_step(net, phase, params, opt, batch)  # warm-up
        with torch.profiler.profile() as prof:
            tr.train_step(net, phase, params, opt, batch)
    finally:
        valuecheck.set_debug(previous)
    ops = {e.key: e for e in prof.key_averages()}
    total = sum(e.self_cpu_time_total for e in ops.values())
    checks = {k: ops[k].self_cpu_time_total / 1000 for k in VALUE_CHECK_OPS if k in ops}
    calls = {k: ops[k].count for k in VALUE_CHECK_OPS if k in ops}
    return {"debug": debug, "step_ms": total / 1000, "check_ops_ms": checks, "check_ops_calls": calls,
            "check_share": sum(checks.values()) * 1000 / total}


def optimizer_step_ms(tr: Trainer, repeats: int) -> dict[str, float]:
    """Milliseconds of one Adam step over every parameter of the model: PyTorch's per-tensor loop and the fused
    kernel of `make_optimizer` (medians of `repeats` x 10 steps on random gradients)."""
    params = list(tr.model.parameters())
    grads = {p: torch.randn_like(p) for p in params}
    saved = [p.detach().clone() for p in params]
    out = {}
    for name, fused in (("loop", False), ("fused", True)):
        opt = torch.optim.Adam(params, lr=tr.cfg.train.lr, foreach=False, fused=fused or None)
        for p in params:
            p.grad = grads[p]
        opt.step()
        times = []
        for _ in range(max(repeats, 3)):
            _sync(tr.device)
            t0 = time.perf_counter()
            for _ in range(10):
                opt.step()
            _sync(tr.device)
            times.append((time.perf_counter() - t0) * 100)
        out[name] = statistics.median(times)
        opt.zero_grad(set_to_none=True)
    with torch.no_grad():
        for p, value in zip(params, saved):
            p.copy_(value)
    return out


def gpu_case(root: Path, batch: dict, repeats: int) -> dict:
    """Paper preset 832x256 batch 4 on CUDA: steps/s and peak memory, fp32 and bf16 autocast, per phase."""
    out = {}
    for bf16 in (False, True):
        tr = make_trainer(root, "paper", 256, 832, 4, "cuda", bf16)
        for index in (1, 2, 3):
            torch.cuda.reset_peak_memory_stats()
            t = statistics.median(time_phase_steps(tr, batch, index, repeats))
            out[f"{'bf16' if bf16 else 'fp32'}_phase{index}"] = {
                "steps_per_s": 1.0 / t, "peak_memory_gib": torch.cuda.max_memory_allocated() / 2**30,
            }
    return out


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="CPU preset only, 1 repeat (unless --repeats)")
    parser.add_argument("--repeats", type=int, help="timed steps per phase for every case (default: 5 lite, 1 paper)")
    parser.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = PyTorch's default)")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--config", type=Path, help="time this config's model and loss (e.g. configs/reference.yaml; "
                        "default: the paper's settings); its data and train sizes are the case's")
    args = parser.parse_args(argv)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    cases = CASES[:1] if args.quick else CASES
    result = {"config": str(args.config) if args.config else None,
              "machine": platform.processor() or platform.machine(), "torch": torch.__version__,
              "torch_threads": torch.get_num_threads(), "device": args.device, "cases": {}}
    print(f"{'case':<26}{'phase 1':>10}{'phase 2':>10}{'phase 3':>10}{'nets':>10}{'ratio':>8}   (s per step)")
    with tempfile.TemporaryDirectory() as tmp:
        for preset, height, width, batch_size, repeats in cases:
            repeats = args.repeats or (1 if args.quick else repeats)
            root = Path(tmp) / f"{preset}_{height}x{width}"
            write_dataset(root, 1, 3, height, width, seed=0, progress=False)
            tr = make_trainer(root, preset, height, width, batch_size, args.device, bf16=False, config=args.config)
            batch = collate_snippets([tr.train_set[0]] * batch_size)
            steps = {f"phase{i}": statistics.median(time_phase_steps(tr, batch, i, repeats)) for i in (1, 2)}
            pairs = interleaved_times(tr, batch, repeats)
            steps["phase3"] = statistics.median(step for step, _ in pairs)
            nets = statistics.median(n for _, n in pairs)
            ratios = [step / n for step, n in pairs]
            name = f"{preset} {width}x{height} b{batch_size}"
            case = {**steps, "networks_alone": nets, "overhead_ratio": statistics.median(ratios),
                    "overhead_ratios": ratios, "repeats": repeats,
                    "steps_per_s": {k: 1.0 / v for k, v in steps.items()},
                    "phase3_shares": step_shares(tr, batch, repeats),
                    "adam_step_ms": optimizer_step_ms(tr, repeats)}
            if preset == "lite":
                case["value_checks"] = [value_check_profile(tr, batch, debug) for debug in (True, False)]
            if args.device == "cuda" and preset == "paper":
                case["gpu"] = gpu_case(root, batch, max(repeats, 5))
            result["cases"][name] = case
            print(f"{name:<26}" + "".join(f"{steps[k]:>10.3f}" for k in steps) + f"{nets:>10.3f}{case['overhead_ratio']:>8.2f}")
            print("   steps/s " + "  ".join(f"{k} {v:.2f}" for k, v in case["steps_per_s"].items())
                  + "   phase-3 shares " + "  ".join(f"{k} {100 * v:.1f} %" for k, v in case["phase3_shares"].items()))
            print("   Adam step over all parameters: " + "  ".join(f"{k} {v:.1f} ms" for k, v in case["adam_step_ms"].items()))
            for vc in case.get("value_checks", []):
                print(f"   value checks ({'debug: every call' if vc['debug'] else 'default: public entry only'}): "
                      f"{100 * vc['check_share']:.2f} % of a {vc['step_ms']:.0f} ms profiled step, calls {vc['check_ops_calls']}")
            for key, g in case.get("gpu", {}).items():
                print(f"   {key}: {g['steps_per_s']:.2f} steps/s, peak {g['peak_memory_gib']:.2f} GiB")
    path = RESULTS if args.config is None else RESULTS.with_name(f"train_{args.config.stem}.json")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2))
    print(f"wrote {path}")
    return result


if __name__ == "__main__":
    main()

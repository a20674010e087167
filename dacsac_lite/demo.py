"""`dacsac-lite demo`: a synthetic dataset, pictures of its ground truth and of the paper's two warping stages.

With the ground-truth depth, pose and residual motion of a frame pair (target t, source t+1):

- stage 1 (Eq. 1) forward-warps the source with the camera motion alone: the static world lines up
  with the target, the moving cars do not;
- stage 2 (Eq. 2) inverse-warps the source with the camera motion plus the residual motion field:
  the moving cars line up as well.

Then (`train_demo`) the networks learn all this without ground truth: a second synthetic dataset at the
CPU preset's resolution (`configs/synthetic.yaml` with the reference model's motion recipe, the `model` and
`loss` sections of `configs/reference.yaml`; `--paper`: the paper's settings), the three training phases of
Table 1, an evaluation
on its validation sequences (`DIR/metrics.json`: depth AbsRel against a constant depth under the same
median scaling; residual-motion EPE on the moving cars and its ratio to a zero field's; moving-car IoU of
the CSAC inliers next to the box-alone, Otsu-foreground and true-field baselines, `train.validation`), `DIR/report.png` (inputs, depth, residual motion and CSAC
inliers next to the ground truth, beside the shipped reference checkpoint's on the same snippet, whose metrics on
the same validation snippets go into `metrics.json` under "reference") and `DIR/checkpoint.pt` (weights; the full run is in `DIR/train/`).
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import time
from pathlib import Path

import torch
import yaml
from matplotlib.figure import Figure

from dacsac_lite import viz
from dacsac_lite.cli import positive_int
from dacsac_lite.data.synthetic import SyntheticSequence, render_sequence, sequence_seed, write_dataset
from dacsac_lite.geometry import forward_warp, inverse_warp, invert_pose
from dacsac_lite.outputs import check_empty
from dacsac_lite.pipeline import DacsacModel
from dacsac_lite.train.checkpoint import save_checkpoint
from dacsac_lite.train.config import Config, load_config
from dacsac_lite.train.report import plot_report, predict_snippet
from dacsac_lite.train.trainer import Trainer, load_trained_model
from dacsac_lite.train.validation import evenly_spaced_batches, validate

REPO = Path(__file__).resolve().parents[1]
DEMO_CONFIG = REPO / "configs" / "synthetic.yaml"
# the reference model (issue "a reference model"): shown beside the demo's own when it exists at the demo's size
REFERENCE_CHECKPOINT = REPO / "data_samples" / "checkpoints" / "synthetic_lite.pt"
# its architecture and objective (the `model` and `loss` sections): the oracle ladder's motion recipe, which the
# demo trains unless `--paper` (the paper's settings, with which the object motion field is not learned)
RECIPE_CONFIG = REPO / "configs" / "reference.yaml"
RECIPE_SECTIONS = ("model", "loss")
TRAIN_SEQUENCES, TRAIN_FRAMES = 6, 20
# the demo's schedule: phases 1 and 2 twice as long as configs/synthetic.yaml's [5, 2, 1] epochs (500 + 200 + 50
# steps); on three seeds (0, 1, 2) AbsRel 0.181 / 0.238 / 0.266 and EPE ratio 0.684 / 0.929 / 0.743, against
# 0.213 / 0.248 / 0.313 and 0.757 / 1.045 / 0.674 with [5, 2, 1] (README, "What the demo gives")
DEMO_SCHEDULE = ("train.epochs=[10,4,1]",)


def photometric_error(warped: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per-pixel mean absolute RGB difference: [B,3,H,W] x 2 -> [B,1,H,W]."""
    return (warped - target).abs().mean(1, keepdim=True)


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> float:
    """Mean of `x` over `mask` (NaN when the mask is empty)."""
    return float(x[mask].mean()) if mask.any() else float("nan")


def two_stage_warps(seq: SyntheticSequence, t: int) -> dict:
    """Stage 1 (Eq. 1, forward warp with the camera motion) and stage 2 (Eq. 2, inverse warp with the camera
    motion plus the residual field) of source t+1 into target t, with the ground truth, and their errors."""
    K = seq.K[None]
    T_tgt_to_src = invert_pose(seq.cam_to_world[t + 1 : t + 2]) @ seq.cam_to_world[t : t + 1]
    src, tgt = seq.images[t + 1 : t + 2], seq.images[t : t + 1]
    stage1 = forward_warp(src, seq.depth[t + 1 : t + 2], invert_pose(T_tgt_to_src), K)
    stage2 = inverse_warp(src, seq.depth[t : t + 1], T_tgt_to_src, K, residual=seq.residual[t : t + 1])
    moving = seq.moving_masks[t : t + 1]
    out = {"stage1": stage1, "stage2": stage2}
    for name, warp in out.copy().items():
        err = photometric_error(warp.image, tgt)
        out[f"{name}_error"] = err
        out[f"{name}_static"] = masked_mean(err, warp.valid & ~moving)
        out[f"{name}_moving"] = masked_mean(err, warp.valid & moving)
    return out


def plot_ground_truth(seq: SyntheticSequence, frames: list[int], path: Path) -> None:
    """Images with boxes, depth, instance masks, flow and residual motion of `frames`, one column each."""
    fig = Figure(figsize=(5.2 * len(frames), 9.5))
    axes = fig.subplots(5, len(frames), squeeze=False)
    max_flow = float(seq.flow.norm(dim=1).max())
    max_res = float(seq.residual.norm(dim=1).max())
    for j, t in enumerate(frames):
        ax = axes[:, j]
        viz.show_image(ax[0], seq.images[t], f"frame {t}: image, {len(seq.boxes[t])} boxes")
        viz.draw_boxes(ax[0], seq.boxes[t], labels=[f"{i}{'*' if seq.moving[int(i)] else ''}" for i in seq.box_ids[t]])
        viz.show_depth(ax[1], seq.depth[t], f"frame {t}: depth")
        instances = viz.instance_to_rgb(seq.instance_masks[t], seq.images[t])
        viz.show_image(ax[2], instances, f"frame {t}: instances (* = moving)")
        viz.show_image(ax[3], viz.flow_to_rgb(seq.flow[t], max_flow), f"frame {t}: flow (max {max_flow:.0f} px)")
        residual = viz.motion_to_rgb(seq.residual[t], "xz", max_res)
        viz.show_image(ax[4], residual, f"frame {t}: residual, hue = x-z direction (max {max_res:.2f} m)")
    fig.suptitle("Synthetic world: ground truth", fontsize=12)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def plot_warps(seq: SyntheticSequence, t: int, warps: dict, path: Path) -> None:
    """Target, source, the two warps and their photometric error maps."""
    fig = Figure(figsize=(11, 6.2))
    axes = fig.subplots(3, 2)
    vmax = 0.3
    viz.show_image(axes[0, 0], seq.images[t], f"target frame {t}")
    viz.show_image(axes[0, 1], seq.images[t + 1], f"source frame {t + 1}")
    stages = [
        (1, "stage1", "stage 1: forward warp, camera motion only"),
        (2, "stage2", "stage 2: inverse warp, camera + residual motion"),
    ]
    for row, name, title in stages:
        w = warps[name]
        viz.show_image(axes[row, 0], w.image[0] * w.valid[0], title)
        err = warps[f"{name}_error"][0, 0] * w.valid[0, 0]
        caption = f"|warp - target|: static {warps[name + '_static']:.3f}, moving {warps[name + '_moving']:.3f}"
        viz.show_map(axes[row, 1], err, caption, vmin=0.0, vmax=vmax, label="mean abs RGB error")
        axes[row, 1].contour(seq.moving_masks[t, 0].numpy(), levels=[0.5], colors="cyan", linewidths=0.8)
    fig.suptitle(
        "Two-stage projection with ground truth (cyan: moving cars). What stage 2 leaves: edges (bilinear\n"
        "sampling) and background that the moving car hides in the source (occlusion)",
        fontsize=11,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def run_demo(
    out: Path,
    seed: int = 0,
    progress: bool = True,
    sequences: int = 2,
    frames: int = 8,
    height: int = 128,
    width: int = 416,
) -> dict:
    """Write DIR/data (synthetic dataset), DIR/ground_truth.png and DIR/warps.png; return the warp errors."""
    out = Path(out)
    write_dataset(out / "data", sequences, frames, height, width, seed, progress=progress)
    seq = render_sequence(frames, height, width, sequence_seed(seed, 0))
    t = int(seq.moving_masks[:-1].flatten(1).sum(1).argmax())  # the pair with the most moving pixels
    plot_ground_truth(seq, [0, t], out / "ground_truth.png")
    warps = two_stage_warps(seq, t)
    plot_warps(seq, t, warps, out / "warps.png")
    errors = {k: v for k, v in warps.items() if isinstance(v, float)}
    print(f"frame pair: target {t}, source {t + 1} (mean absolute RGB error over valid pixels)")
    print(f"  stage 1 (ego-motion only):   static {errors['stage1_static']:.4f}   moving {errors['stage1_moving']:.4f}")
    print(f"  stage 2 (+ residual motion): static {errors['stage2_static']:.4f}   moving {errors['stage2_moving']:.4f}")
    print(f"wrote {out / 'data'}, {out / 'ground_truth.png'}, {out / 'warps.png'}")
    return errors


def train_demo(
    out: Path,
    seed: int = 0,
    progress: bool = True,
    sequences: int = TRAIN_SEQUENCES,
    frames: int = TRAIN_FRAMES,
    overrides: list[str] | None = None,
    reference: Path | None = REFERENCE_CHECKPOINT,
    paper: bool = False,
) -> dict:
    """Synthetic data at the CPU preset's size, the three phases, evaluation; writes metrics.json, report.png, checkpoint.pt.

    The config is `configs/synthetic.yaml` with the recipe of `configs/reference.yaml` (`recipe_overrides`; not
    with `paper`) and the demo's schedule (`DEMO_SCHEDULE`), then `overrides`: `section.key=value` changes
    (e.g. smaller settings for tests).
    `reference`: a trained checkpoint scored on the same validation snippets (`metrics["reference"]`) and drawn
    beside the demo's model in report.png; skipped when missing or trained at another image size.
    """
    out = Path(out)
    start = time.perf_counter()
    recipe = [] if paper else recipe_overrides()
    cfg = load_config(DEMO_CONFIG, [*recipe, *DEMO_SCHEDULE, f"data.root={out / 'train_data'}", f"train.out_dir={out / 'train'}",
                                    f"train.seed={seed}", f"train.progress={str(progress).lower()}", *(overrides or [])])
    print("settings: " + ("the paper's (configs/synthetic.yaml)" if paper else
                          "configs/synthetic.yaml with the reference model's recipe (configs/reference.yaml)"))
    write_dataset(out / "train_data", sequences, frames, cfg.data.height, cfg.data.width, seed + 1, progress=progress)
    trainer = Trainer(cfg)
    trainer.fit()
    model = trainer.model
    val_batches = evenly_spaced_batches(trainer.val_set, 0, cfg.train.batch_size)
    metrics = validate(model, val_batches, options=cfg.loss)
    shown = max(range(len(trainer.val_set)), key=lambda i: int(trainer.val_set[i]["gt_moving"][cfg.data.snippet_length // 2].sum()))
    snippet = next(iter(evenly_spaced_batches(torch.utils.data.Subset(trainer.val_set, [shown]), 0, 1)))
    preds = {"this demo's model": predict_snippet(model, snippet, options=cfg.loss)}
    ref = load_reference(reference, cfg)
    if ref is not None:
        ref_model, ref_cfg = ref
        metrics_ref = validate(ref_model, val_batches, options=ref_cfg.loss)
        preds["reference checkpoint"] = predict_snippet(ref_model, snippet, options=ref_cfg.loss)
    plot_report(preds, "after the three phases (validation snippet)", out / "report.png")
    save_checkpoint(out / "checkpoint.pt", cfg, model)
    metrics.update(steps=trainer.progress["global_step"], wall_time_s=round(time.perf_counter() - start, 1))
    if ref is not None:
        metrics["reference"] = {"checkpoint": str(reference), **metrics_ref}
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    print("after phases 1-3, validation sequences:")
    print(f"  depth AbsRel {metrics['abs_rel']:.3f} (objects {metrics['abs_rel_obj']:.3f}); "
          f"constant depth {metrics['abs_rel_constant']:.3f}")
    m = {k: ("n/a" if math.isnan(v) else f"{v:.3f}") for k, v in metrics.items() if k.startswith("motion_")}
    print(f"  residual motion on the moving cars: EPE {m['motion_epe']} m, {m['motion_epe_ratio']} x a zero field's; "
          f"cosine {m['motion_cosine']}; static pixels in the boxes move {m['motion_static_ratio']} x the cars' speed")
    print(f"  moving-car IoU {m['motion_iou']} (box alone {m['motion_iou_box']}, Otsu foreground {m['motion_iou_otsu']}, "
          f"CSAC on the true field {m['motion_iou_true']}); {metrics['steps']} steps, {metrics['wall_time_s']:.0f} s")
    if ref is not None:
        r = metrics["reference"]
        print(f"  the reference checkpoint on the same snippets: AbsRel {r['abs_rel']:.3f}, EPE ratio "
              f"{r['motion_epe_ratio']:.3f}, moving-car IoU {r['motion_iou']:.3f}")
    print(f"wrote {out / 'metrics.json'}, {out / 'report.png'}, {out / 'checkpoint.pt'}")
    return metrics


def recipe_overrides(path: Path = RECIPE_CONFIG, sections: tuple[str, ...] = RECIPE_SECTIONS) -> list[str]:
    """The `sections` of the YAML config at `path` as dotted `section.key=value` overrides, one per leaf."""
    values = yaml.safe_load(Path(path).read_text()) or {}

    def leaves(prefix: str, node) -> list[str]:
        if isinstance(node, dict):
            return [item for key, value in node.items() for item in leaves(f"{prefix}.{key}", value)]
        return [f"{prefix}={json.dumps(node)}"]

    return [item for section in sections for item in leaves(section, values.get(section, {}))]


def load_reference(path: Path | None, cfg: Config) -> tuple[DacsacModel, Config] | None:
    """The reference checkpoint's (model, config) when `path` exists and was trained at `cfg`'s image size."""
    if path is None or not Path(path).is_file():
        return None
    model, ref_cfg = load_trained_model(path)
    if (ref_cfg.data.height, ref_cfg.data.width) != (cfg.data.height, cfg.data.width):
        print(f"the reference checkpoint {path} was trained at {ref_cfg.data.width}x{ref_cfg.data.height}, "
              f"the demo runs at {cfg.data.width}x{cfg.data.height}: not shown")
        return None
    return model, ref_cfg


DEMO_OUTPUTS = frozenset({"data", "ground_truth.png", "warps.png", "train_data", "train", "report.png", "checkpoint.pt",
                          "metrics.json"})  # everything `run_demo` and `train_demo` write into their folder


def is_demo_output(out: Path) -> bool:
    """True where folder `out` holds a previous demo's output and nothing else."""
    names = {p.name for p in Path(out).iterdir()} if Path(out).is_dir() else set()
    return "warps.png" in names and names <= DEMO_OUTPUTS


def clear_demo_output(out: Path, overwrite: bool) -> None:
    """Remove a previous demo's output from `out`; UsageError for a non-empty folder of something else
    (unless `overwrite`: then only the names the demo writes are replaced)."""
    check_empty(out, "output folder", overwrite or is_demo_output(out))
    for name in DEMO_OUTPUTS & ({p.name for p in Path(out).iterdir()} if Path(out).is_dir() else set()):
        path = Path(out) / name
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink()


def _demo_command(args: argparse.Namespace) -> int:
    start = time.perf_counter()
    clear_demo_output(Path(args.out), args.overwrite)
    run_demo(Path(args.out), args.seed, progress=not args.no_progress)
    if not args.no_train:
        train_demo(Path(args.out), args.seed, not args.no_progress, args.train_sequences, args.train_frames, args.set,
                   paper=args.paper)
    print(f"demo finished in {time.perf_counter() - start:.0f} s")
    return 0


def register(subparsers) -> None:
    """Add `dacsac-lite demo`."""
    p = subparsers.add_parser("demo", help="synthetic dataset, ground-truth pictures, then the three training phases and an evaluation")
    p.add_argument("--out", required=True, help="output folder: new, empty or a previous demo's (which is replaced)")
    p.add_argument("--overwrite", action="store_true", help="write into a non-empty folder of something else")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-train", action="store_true", help="only the data and the ground-truth pictures")
    p.add_argument("--train-sequences", type=positive_int, default=TRAIN_SEQUENCES, help="sequences of the training data")
    p.add_argument("--train-frames", type=positive_int, default=TRAIN_FRAMES, help="frames per training sequence")
    p.add_argument("--paper", action="store_true",
                   help="the paper's settings (configs/synthetic.yaml alone), not the reference model's motion recipe")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override configs/synthetic.yaml, e.g. --set train.epochs=[1,1,1] (repeatable)")
    p.set_defaults(func=_demo_command)

"""Validation during training on data with ground truth (the synthetic world): depth AbsRel and motion IoU.

For each validation snippet (target = middle frame `t`):

- depth: DepthNet's depth of frame t against `gt_depth` with per-image median scaling
  (`dacsac_lite.eval.depth`), on every pixel with 1e-3 < gt < 80 (the synthetic sky, 85 m away, is
  left out as LiDAR leaves out the sky); `abs_rel_obj` on the object pixels (`gt_instance > 0`), Table 2's
  "obj"; `abs_rel_constant` (`abs_rel_obj_constant` on the object pixels) is a constant depth under the same
  median scaling, the floor any learning must beat;
- residual motion (`eval.motionseg.MotionErrors`): the field of the pair (t+1 -> t), scaled by the depth's
  median scale, against `gt_residual` on the moving pixels: end-point error in metres (`motion_epe`), that of
  a zero field (`motion_epe_zero`), their ratio (`motion_epe_ratio`, 1 = no better than no motion) and the
  mean cosine between the vectors (`motion_cosine`); and the motion the field gives the static pixels inside
  the boxes (road, background, parked cars), mean |T_res| there over the mean true motion of the moving pixels
  (`motion_static_ratio`: 0 for no motion and for the truth; a field that fills each box with its car's
  motion scores about the share of static pixels in a box times the car's relative speed -- the IoU alone
  cannot see it, since every box pixel is then an inlier);
- moving-object segmentation (`eval.motionseg.moving_object_ious`, mean over the moving cars that have a
  box): CSAC (`csac_loss`) on the scaled field inside the boxes of frame t, `motion_segmentation` of its
  inlier map where a box whose refined fg motion is below `MIN_MOTION` yields nothing (`motion_iou`); beside
  it the baselines every pixel of the boxes (`motion_iou_box`), the Otsu foreground of the boxes
  (`motion_iou_otsu`) and CSAC on the true field with the same depth (`motion_iou_true`). The boxes are those
  the model is given (with the data set's random margin, seeded);
- the photometric loss L_p of the same forward pass (a noise-free curve, unlike the training loss), and the
  photometric error of the pair (t+1 -> t) on its moving and static valid pixels (`photometric_moving`,
  `photometric_static`).

On real data (KITTI, Cityscapes, Waymo) the prepared validation split may lack some ground truth; each
metric is computed from the snippets that have what it needs (the photometric loss from all).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Subset

from dacsac_lite.csac import CSACResult, motion_segmentation
from dacsac_lite.data.boxes import boxes_to_mask
from dacsac_lite.data.folders import collate_snippets
from dacsac_lite.eval.depth import DepthProtocol, evaluate_depth, median_scale, no_crop
from dacsac_lite.eval.motionseg import MIN_MOTION, MotionErrors, box_union, moving_object_ious
from dacsac_lite.losses import photometric_error
from dacsac_lite.objective import LossOptions, objective
from dacsac_lite.pipeline import DacsacModel, PipelineOutput, evaluating, oracle_overrides, segment

SYNTHETIC_PROTOCOL = DepthProtocol("synthetic", no_crop)


def to_device(batch: Mapping, device: torch.device) -> dict:
    """Move the tensors of a collated batch (also the nested `boxes` lists) to `device`."""

    def move(x):
        if isinstance(x, torch.Tensor):
            return x.to(device, non_blocking=True)
        if isinstance(x, list):
            return [move(v) for v in x]
        return x

    return {k: move(v) for k, v in batch.items()}


def segmentation_pair(num_frames: int) -> tuple[int, int]:
    """(source, target) of the pair whose residual segments the target `S // 2`: the next frame if there is one."""
    t = num_frames // 2
    return (t + 1, t) if t + 1 < num_frames else (t - 1, t)


def target_csac(
    outputs: PipelineOutput, batch: Mapping, scale: torch.Tensor | None = None, options: LossOptions | None = None
) -> CSACResult:
    """CSAC (Algorithm 1) on the residual field of the target's segmentation pair, inside the target's boxes.

    `scale` [B] multiplies field and depth (e.g. the median scale to metres; CSAC's Eq. 3 and 5 are scale-free,
    its `eps` floor and `MIN_MOTION` are not).
    """
    source, target = segmentation_pair(outputs.images.shape[1])
    residual, depth = outputs.pair(source, target).residual.float(), outputs.depths[:, target].float()
    if scale is not None:
        residual, depth = residual * scale.view(-1, 1, 1, 1), depth * scale.view(-1, 1, 1, 1)
    return csac_at(residual, depth, [b[target] for b in batch["boxes"]], options)


def csac_at(
    residual: torch.Tensor, depth: torch.Tensor, boxes: list[torch.Tensor], options: LossOptions | None = None
) -> CSACResult:
    """`pipeline.segment` with the CSAC settings of `options` (the run's; paper defaults when None)."""
    return segment(residual, depth, boxes, **(options if options is not None else LossOptions()).csac_options())


def depth_scale(outputs: PipelineOutput, batch: Mapping) -> torch.Tensor:
    """Per-image median scale `median(gt) / median(pred)` of the target frame's depth (valid gt pixels) -> [B]."""
    t = outputs.images.shape[1] // 2
    gt, pred = batch["gt_depth"][:, t, 0].cpu().numpy(), outputs.depths[:, t, 0].float().cpu().numpy()
    scales = []
    for g, d in zip(gt, pred):
        valid = (g > SYNTHETIC_PROTOCOL.min_depth) & (g < SYNTHETIC_PROTOCOL.max_depth)
        scales.append(median_scale(g[valid], d[valid]) if valid.any() else 1.0)
    return torch.tensor(scales, dtype=torch.float32, device=outputs.depths.device)


class MotionValidation:
    """The motion metrics of the module docstring, accumulated batch by batch (`add`, then `summary`)."""

    def __init__(self, options: LossOptions | None = None) -> None:
        self.options = options
        self.errors = MotionErrors()
        self.ious: dict[str, list[np.ndarray]] = {"": [], "_box": [], "_otsu": [], "_true": []}
        self.photometric: dict[str, list[float]] = {"moving": [], "static": []}
        self.static_motion, self.static_pixels = 0.0, 0  # sum of |T_res| on the static box pixels, their count

    def add(self, outputs: PipelineOutput, batch: Mapping) -> None:
        """One batch with `gt_depth`, `gt_instance`, `gt_moving`, `gt_residual` (residual branch on)."""
        source, t = segmentation_pair(outputs.images.shape[1])
        scale = depth_scale(outputs, batch)
        pair = outputs.pair(source, t)
        boxes = [b[t] for b in batch["boxes"]]
        moving = batch["gt_moving"][:, t, 0]
        residual = pair.residual.float() * scale.view(-1, 1, 1, 1)
        depth = outputs.depths[:, t].float() * scale.view(-1, 1, 1, 1)
        predicted = csac_at(residual, depth, boxes, self.options)
        seg = motion_segmentation(predicted, min_motion=MIN_MOTION, boxes=boxes)
        if source == t + 1:
            gt = batch["gt_residual"][:, t].float()
            for p, g, m in zip(residual.cpu().numpy(), gt.cpu().numpy(), moving.cpu().numpy()):
                self.errors.add(p, g, m)
            true = motion_segmentation(csac_at(gt, depth, boxes, self.options), min_motion=MIN_MOTION, boxes=boxes)
            static = boxes_to_mask(boxes, *moving.shape[-2:]).to(moving.device)[:, 0] & ~moving  # [B,H,W]
            self.static_motion += float(residual.norm(dim=1)[static].sum())
            self.static_pixels += int(static.sum())
        else:
            true = None
        H, W = moving.shape[-2:]
        instance = batch["gt_instance"][:, t, 0].cpu().numpy()
        for b in range(len(boxes)):
            args = (instance[b], moving[b].cpu().numpy(), boxes[b].cpu().numpy())
            self.ious[""].append(moving_object_ious(seg[b, 0].cpu().numpy(), *args))
            self.ious["_box"].append(moving_object_ious(box_union(args[2], H, W), *args))
            self.ious["_otsu"].append(moving_object_ious(predicted.fg_mask[b, 0].cpu().numpy(), *args))
            if true is not None:
                self.ious["_true"].append(moving_object_ious(true[b, 0].cpu().numpy(), *args))
        error = photometric_error(outputs.images[:, t], pair.warped_image).float()
        for name, mask in (("moving", moving[:, None] & pair.valid), ("static", ~moving[:, None] & pair.valid)):
            if mask.any():
                self.photometric[name].append(float(error[mask].mean()))

    def summary(self) -> dict[str, float]:
        """`motion_epe`, `motion_epe_zero`, `motion_epe_ratio`, `motion_cosine`, `motion_static_ratio`,
        `motion_iou[_box|_otsu|_true]`, ..."""
        errors = self.errors.summary()
        metrics = {f"motion_{k}": v for k, v in errors.items() if k != "pixels"}
        moving_speed = errors["epe_zero"]  # the mean true motion of the moving pixels
        metrics["motion_static_ratio"] = (self.static_motion / self.static_pixels / moving_speed
                                          if self.static_pixels and moving_speed > 0 else math.nan)
        for suffix, parts in self.ious.items():
            ious = np.concatenate(parts) if parts else np.zeros(0)
            metrics[f"motion_iou{suffix}"] = float(ious.mean()) if ious.size else math.nan
        for name, values in self.photometric.items():
            metrics[f"photometric_{name}"] = float(np.mean(values)) if values else math.nan
        return metrics


def evenly_spaced_batches(dataset: Dataset, count: int, batch_size: int, num_workers: int = 0) -> DataLoader:
    """Collated batches of `count` items spread evenly over `dataset` (all of them when `count` is 0)."""
    n = len(dataset)
    index = np.unique(np.linspace(0, n - 1, count).round().astype(int)) if 0 < count < n else np.arange(n)
    return DataLoader(Subset(dataset, index.tolist()), batch_size=batch_size, collate_fn=collate_snippets,
                      num_workers=num_workers)


@torch.no_grad()
def validate(
    model: DacsacModel, batches: Iterable[Mapping], residual_enabled: bool = True, oracle: Sequence[str] = (),
    options: LossOptions | None = None,
) -> dict[str, float]:
    """Metrics of the module docstring over `batches` of collated validation snippets (model in eval mode).

    Returns `photometric` and, where the data has the ground truth for them, `abs_rel`, `abs_rel_obj`,
    `abs_rel_constant`, `a1` (depth) and, with the residual branch on, the motion metrics of `MotionValidation`
    (NaN when no moving object is in view). `oracle`: ground truths fed instead of predictions
    (`pipeline.oracle_overrides`), as the run was trained; `options`: the run's loss options (CSAC's settings). A snippet without ground-truth depth counts for the photometric loss only.
    """
    device = next(model.parameters()).device
    gts, preds, objs, photometric = [], [], [], []
    motion = None
    with evaluating(model):
        for batch in batches:
            batch = to_device(batch, device)
            outputs = model(batch, residual_enabled=residual_enabled, overrides=oracle_overrides(batch, oracle))
            t = outputs.images.shape[1] // 2
            photometric.append(float(objective(outputs, batch, {"p": 1.0})[0]))
            if "gt_depth" in batch:
                gts += list(batch["gt_depth"][:, t, 0].cpu().numpy())
                preds += list(outputs.depths[:, t, 0].float().cpu().numpy())
                objs += list((batch["gt_instance"][:, t, 0] > 0).cpu().numpy()) if "gt_instance" in batch else []
            if residual_enabled and all(f"gt_{k}" in batch for k in ("depth", "moving", "instance", "residual")):
                motion = motion or MotionValidation(options)
                motion.add(outputs, batch)
    if not photometric:
        raise ValueError("no validation snippets")
    metrics = {"photometric": float(np.mean(photometric))}
    if gts:
        obj_masks = objs if len(objs) == len(gts) else None
        depth = evaluate_depth(gts, preds, SYNTHETIC_PROTOCOL, obj_masks=obj_masks)
        constant = evaluate_depth(gts, [np.ones_like(p) for p in preds], SYNTHETIC_PROTOCOL, obj_masks=obj_masks)
        metrics.update(
            abs_rel=depth.all["abs_rel"],
            abs_rel_obj=depth.obj["abs_rel"] if depth.obj is not None else math.nan,
            abs_rel_constant=constant.all["abs_rel"],
            abs_rel_obj_constant=constant.obj["abs_rel"] if constant.obj is not None else math.nan,
            a1=depth.all["a1"],
        )
    if motion is not None:
        metrics.update(motion.summary())
    return metrics

"""Pictures of a trained model on one validation snippet next to the synthetic world's ground truth.

Rows: the inputs (target with its boxes, source), depth (prediction median-scaled to the ground truth,
and the ground truth), residual motion of the pair source -> target (x-z plane; each field at full colour at its
largest norm, with the colour key), and motion segmentation (CSAC inlier scores of the best foreground
hypothesis, §4.4, with their colour bar, and the moving cars). Columns: one per model (several models side
by side on the same snippet, as the demo shows its own model next to the reference checkpoint), then the
ground truth.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import torch
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from dacsac_lite import viz
from dacsac_lite.csac import motion_segmentation
from dacsac_lite.eval.motionseg import MIN_MOTION, moving_object_ious
from dacsac_lite.objective import LossOptions
from dacsac_lite.pipeline import DacsacModel, evaluating
from dacsac_lite.train.validation import depth_scale, segmentation_pair, target_csac, to_device


@dataclass
class SnippetPrediction:
    """What the model says about item 0 of a batch, with the ground truth; tensors without batch dimension."""

    target_image: torch.Tensor  # [3,H,W]
    source_image: torch.Tensor  # [3,H,W]
    boxes: torch.Tensor  # [N,4] of the target
    depth: torch.Tensor  # [1,H,W] predicted, median-scaled to the ground truth
    gt_depth: torch.Tensor  # [1,H,W]
    residual: torch.Tensor  # [3,H,W] predicted T_res of the pair (source -> target), median-scaled with the depth
    gt_residual: torch.Tensor  # [3,H,W]
    inliers: torch.Tensor  # [1,H,W] CSAC fg inlier scores
    segmentation: torch.Tensor  # [1,H,W] bool
    gt_moving: torch.Tensor  # [1,H,W] bool
    motion_iou: float  # mean IoU over the moving cars in view (NaN if none)


@torch.no_grad()
def predict_snippet(
    model: DacsacModel, batch: Mapping, residual_enabled: bool = True, options: LossOptions | None = None
) -> SnippetPrediction:
    """Run the model (eval mode) on a collated batch with ground truth and keep item 0 of the target frame.

    `options`: the run's loss options, for CSAC's settings (paper defaults when None).
    """
    with evaluating(model):
        batch = to_device(batch, next(model.parameters()).device)
        outputs = model(batch, residual_enabled=residual_enabled)
        scale = depth_scale(outputs, batch)
        csac = target_csac(outputs, batch, scale, options)
    source, t = segmentation_pair(outputs.images.shape[1])
    gt_depth = batch["gt_depth"][0, t].cpu()
    depth = outputs.depths[0, t].float().cpu() * float(scale[0])
    boxes = [b[t] for b in batch["boxes"]]
    seg = motion_segmentation(csac, min_motion=MIN_MOTION, boxes=boxes)[0].cpu()
    ious = moving_object_ious(seg[0].numpy(), batch["gt_instance"][0, t, 0].cpu().numpy(),
                              batch["gt_moving"][0, t, 0].cpu().numpy(), boxes[0].cpu().numpy())
    gt_res = batch["gt_residual"][0, t] if source == t + 1 else torch.zeros_like(outputs.pair(source, t).residual[0])
    return SnippetPrediction(
        target_image=outputs.images[0, t].cpu(), source_image=outputs.images[0, source].cpu(),
        boxes=batch["boxes"][0][t].cpu(), depth=depth, gt_depth=gt_depth,
        residual=outputs.pair(source, t).residual[0].float().cpu() * float(scale[0]), gt_residual=gt_res.cpu(),
        inliers=csac.inlier_map[0].cpu(), segmentation=seg, gt_moving=batch["gt_moving"][0, t].cpu(),
        motion_iou=float(ious.mean()) if ious.size else float("nan"),
    )


def plot_report(
    preds: SnippetPrediction | Mapping[str, SnippetPrediction], title: str = "", path: str | Path | None = None
) -> Figure:
    """The picture of the module docstring: one column per model (`preds`: one prediction, or several by name,
    all of the same snippet) and the ground truth in the last column; saved to `path` when given."""
    preds = {"predicted": preds} if isinstance(preds, SnippetPrediction) else dict(preds)
    if not preds:
        raise ValueError("plot_report needs at least one prediction")
    first = next(iter(preds.values()))
    cols = len(preds) + 1
    fig = Figure(figsize=(5.5 * cols, 6.6))
    ax = fig.subplots(4, cols)
    viz.show_image(ax[0, 0], first.target_image, f"target, {len(first.boxes)} boxes")
    viz.draw_boxes(ax[0, 0], first.boxes)
    viz.show_image(ax[0, cols - 1], first.source_image, "source")
    for a in ax[0, 1 : cols - 1]:
        a.axis("off")
    vmax = viz.depth_range(first.gt_depth)[1]
    for col, (name, pred) in enumerate(preds.items()):
        viz.show_depth(ax[1, col], pred.depth, f"{name} depth (median-scaled)", vmax=vmax)
        viz.show_motion(ax[2, col], pred.residual, f"{name} residual motion", plane="xz")
        viz.show_image(ax[3, col], viz.overlay_mask(pred.target_image, pred.inliers[0]),
                       f"{name}: CSAC inliers (segmentation IoU {pred.motion_iou:.2f})")
    viz.add_colorbar(ax[3, cols - 2], viz.overlay_colormap(), 0.0, 1.0, "inlier score")
    viz.show_depth(ax[1, cols - 1], first.gt_depth, "ground-truth depth", vmax=vmax)
    viz.show_motion(ax[2, cols - 1], first.gt_residual, "ground-truth residual motion", plane="xz")
    viz.show_image(ax[3, cols - 1], viz.overlay_mask(first.target_image, first.gt_moving[0].float()),
                   "moving cars (ground truth)")
    ax[3, cols - 1].legend(handles=[Patch(color=viz.overlay_colormap()(1.0), label="moving")], loc="upper left",
                           bbox_to_anchor=(1.0, 1.0), fontsize=9, frameon=False)
    if title:
        fig.suptitle(title, fontsize=12)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig

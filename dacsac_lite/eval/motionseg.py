"""Object (motion) segmentation with a box prior: IoU and mean IoU of predicted object masks (Table 5).

The paper segments each object from the CSAC inlier scores (threshold 0.5) inside its box (§4.4). We evaluate
that the same way: for every ground-truth object `k` with box `b_k` (the given box, by default the tight box of
its ground-truth mask), the prediction is restricted to the box and compared with the object's mask,

    IoU_k = |P_k ∩ G_k| / |P_k ∪ G_k|,   P_k = pred ∩ b_k,   G_k = gt instance k,

and the mean IoU is the mean of IoU_k over all objects of the data set. Boxes follow DESIGN §2: `(x1, y1, x2, y2)`
in pixels, pixel (u, v) inside when `x1 <= u < x2` and `y1 <= v < y2`.

Moving objects (`moving_object_ious`, the synthetic world's and the ladder's motion metric): only ground-truth
objects that move and that have a given box count; the box given for object k is the one that overlaps its
tight box most (the detector's box, e.g. with the paper's random margin) if their IoU is at least `MATCH_IOU`, and the prediction is
restricted to it as above. A segmentation from CSAC (`csac.motion_segmentation(..., min_motion=MIN_MOTION)`) yields no
moving pixel in a box whose refined foreground motion is below `MIN_MOTION`, so a field that shows no motion
scores 0, not the share of the box its inliers happen to cover. Its baselines: "box alone" (every pixel of
every box, `box_union`) and "Otsu foreground" (the near side of each box's depth split, `CSACResult.fg_mask`).

Residual motion error (`MotionErrors`): on the moving pixels, the end-point error `|t_res - t_gt|` (metres,
the prediction median-scaled with its depth), the same error of a zero field `|t_gt|`, their ratio, and the
cosine between the two vectors; sums over all pixels of the data set (pixel-weighted means).

Masks on disk (`read_instance_masks`):
- PNG of instance ids (uint8 / uint16, 0 = background, e.g. KITTI's `obj_map`), or a binary PNG of predicted
  object pixels (any value > 0);
- VIS-style `.npy` as Insta-DM (Lee et al. 2021) stores its video instance segmentation: `[C,H,W]` with one binary
  mask per channel (instance id = channel index + 1; set `skip_channels` for leading non-instance channels), or an
  `[H,W]` id map. Where stacked masks overlap, the lower channel wins.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

MIN_MOTION = 0.1  # metres per frame (median-scaled): a box whose refined fg motion is smaller shows no motion
MATCH_IOU = 0.5  # a given box belongs to an object when its IoU with the object's tight box is at least this


def mask_iou(pred: np.ndarray, gt: np.ndarray) -> float:
    """Intersection over union of two bool masks [H,W]; raises when both are empty (IoU undefined)."""
    pred, gt = np.asarray(pred, dtype=bool), np.asarray(gt, dtype=bool)
    if pred.shape != gt.shape:
        raise ValueError(f"masks must have the same shape, got {pred.shape} and {gt.shape}")
    union = (pred | gt).sum()
    if union == 0:
        raise ValueError("IoU is undefined for two empty masks")
    return float((pred & gt).sum() / union)


def instance_boxes(instance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ids [N] (sorted, > 0) and tight half-open boxes [N,4] (x1, y1, x2, y2) of an id map [H,W]."""
    instance = np.asarray(instance)
    if instance.ndim != 2:
        raise ValueError(f"instance map must be [H,W], got {instance.shape}")
    ids = np.unique(instance[instance > 0])
    boxes = np.zeros((len(ids), 4), dtype=np.float32)
    for i, k in enumerate(ids):
        rows, cols = np.nonzero(instance == k)
        boxes[i] = (cols.min(), rows.min(), cols.max() + 1, rows.max() + 1)
    return ids, boxes


def box_mask(box: np.ndarray, height: int, width: int) -> np.ndarray:
    """Bool [H,W] of the pixels inside a box (x1, y1, x2, y2), half-open (DESIGN §2)."""
    x1, y1, x2, y2 = (float(c) for c in box)
    if not (np.isfinite([x1, y1, x2, y2]).all() and x1 < x2 and y1 < y2):
        raise ValueError(f"box must be finite with x1 < x2 and y1 < y2, got {[x1, y1, x2, y2]}")
    u, v = np.arange(width)[None, :], np.arange(height)[:, None]
    inside = (u >= x1) & (u < x2) & (v >= y1) & (v < y2)
    if not inside.any():
        raise ValueError(f"box {[x1, y1, x2, y2]} contains no pixel of a {height}x{width} image")
    return inside


def object_ious(pred: np.ndarray, instance: np.ndarray, boxes: np.ndarray | None = None) -> np.ndarray:
    """IoU_k of every object (module docstring): pred bool [H,W], instance ids [H,W], boxes [N,4] aligned with the sorted ids."""
    pred = np.asarray(pred, dtype=bool)
    instance = np.asarray(instance)
    if pred.shape != instance.shape:
        raise ValueError(f"prediction {pred.shape} and instance map {instance.shape} differ in shape")
    ids, tight = instance_boxes(instance)
    if boxes is None:
        boxes = tight
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    if len(boxes) != len(ids):
        raise ValueError(f"{len(boxes)} boxes for {len(ids)} ground-truth objects")
    H, W = pred.shape
    return np.array([mask_iou(pred & box_mask(b, H, W), instance == k) for k, b in zip(ids, boxes)])


def mean_iou(preds: list[np.ndarray], instances: list[np.ndarray], boxes: list[np.ndarray] | None = None) -> float:
    """Mean of IoU_k over all objects of all images (Table 5's number): lists of [H,W] masks, id maps, [N,4] boxes."""
    if len(preds) != len(instances) or (boxes is not None and len(boxes) != len(preds)):
        raise ValueError("need as many predictions (and box sets) as ground-truth images")
    ious = [object_ious(p, g, None if boxes is None else boxes[i]) for i, (p, g) in enumerate(zip(preds, instances))]
    ious = np.concatenate(ious) if ious else np.zeros(0)
    if ious.size == 0:
        raise ValueError("no ground-truth objects to evaluate")
    return float(ious.mean())


def box_union(boxes: np.ndarray, height: int, width: int) -> np.ndarray:
    """Bool [H,W] of the pixels inside any of the boxes [N,4] (the "box alone" baseline); boxes outside the image add nothing."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    u, v = np.arange(width)[None, None, :], np.arange(height)[None, :, None]
    x1, y1, x2, y2 = (boxes[:, i, None, None] for i in range(4))
    return ((u >= x1) & (u < x2) & (v >= y1) & (v < y2)).any(axis=0)


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of every box of a [N,4] with every box of b [M,4] (continuous areas, half-open pixels) -> [N,M]."""
    a, b = np.asarray(a, np.float64).reshape(-1, 1, 4), np.asarray(b, np.float64).reshape(1, -1, 4)
    w = (np.minimum(a[..., 2], b[..., 2]) - np.maximum(a[..., 0], b[..., 0])).clip(min=0)
    h = (np.minimum(a[..., 3], b[..., 3]) - np.maximum(a[..., 1], b[..., 1])).clip(min=0)
    inter = w * h
    area_a, area_b = (a[..., 2] - a[..., 0]) * (a[..., 3] - a[..., 1]), (b[..., 2] - b[..., 0]) * (b[..., 3] - b[..., 1])
    return inter / np.maximum(area_a + area_b - inter, 1e-12)


def matched_moving_objects(instance: np.ndarray, moving: np.ndarray, boxes: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """(id k, its box [4]) of every moving object that has a box: instance ids, moving bool [H,W], boxes [N,4].

    Object k is moving when any of its pixels is in `moving`; its box is the given box of largest IoU with its
    tight box when that IoU is at least `MATCH_IOU` (a detection of it, as detection benchmarks match boxes);
    an object without one (too small or too hidden to have a box of its own) is not listed.
    """
    moving, instance = np.asarray(moving, bool), np.asarray(instance)
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    ids, tight = instance_boxes(instance)
    keep = np.isin(ids, np.unique(instance[moving & (instance > 0)]))
    ids, tight = ids[keep], tight[keep]
    if len(ids) == 0 or len(boxes) == 0:
        return []
    overlap = box_iou(tight, boxes)
    return [(int(k), boxes[row.argmax()]) for k, row in zip(ids, overlap) if row.max() >= MATCH_IOU]


def moving_object_ious(pred: np.ndarray, instance: np.ndarray, moving: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """IoU_k of every moving object that has a box (`matched_moving_objects`; pred, moving bool [H,W], instance
    ids [H,W], boxes [N,4]): the prediction inside the object's box against its mask -> [K]."""
    pred, moving, instance = np.asarray(pred, bool), np.asarray(moving, bool), np.asarray(instance)
    if not pred.shape == moving.shape == instance.shape:
        raise ValueError(f"pred {pred.shape}, instance {instance.shape} and moving {moving.shape} differ in shape")
    H, W = pred.shape
    return np.array([mask_iou(pred & box_union(box, H, W), instance == k)
                     for k, box in matched_moving_objects(instance, moving, boxes)])


class MotionErrors:
    """Residual motion error on moving pixels, summed over a data set (module docstring): `add`, then `summary`."""

    def __init__(self) -> None:
        self.error = self.zero = self.cosine = 0.0
        self.pixels = 0

    def add(self, pred: np.ndarray, gt: np.ndarray, mask: np.ndarray) -> None:
        """pred, gt [3,H,W] (pred already in the units of gt), mask bool [H,W] (the moving pixels)."""
        pred, gt, mask = np.asarray(pred, np.float64), np.asarray(gt, np.float64), np.asarray(mask, bool)
        if pred.shape != gt.shape or pred.ndim != 3 or pred.shape[0] != 3 or gt.shape[1:] != mask.shape:
            raise ValueError(f"need pred, gt [3,H,W] and mask [H,W], got {pred.shape}, {gt.shape}, {mask.shape}")
        p, g = pred[:, mask], gt[:, mask]
        if not (np.isfinite(p).all() and np.isfinite(g).all()):
            raise ValueError("pred or gt motion contains NaN or inf")
        norm_p, norm_g = np.linalg.norm(p, axis=0), np.linalg.norm(g, axis=0)
        self.error += float(np.linalg.norm(p - g, axis=0).sum())
        self.zero += float(norm_g.sum())
        self.cosine += float(((p * g).sum(0) / np.maximum(norm_p * norm_g, 1e-12)).sum())
        self.pixels += int(mask.sum())

    def summary(self) -> dict[str, float]:
        """`epe` and `epe_zero` (mean metres), `epe_ratio` (epe / epe_zero), `cosine` (mean), `pixels`; NaN without pixels."""
        if self.pixels == 0:
            nan = float("nan")
            return {"epe": nan, "epe_zero": nan, "epe_ratio": nan, "cosine": nan, "pixels": 0}
        n = self.pixels
        return {"epe": self.error / n, "epe_zero": self.zero / n, "epe_ratio": self.error / max(self.zero, 1e-12),
                "cosine": self.cosine / n, "pixels": n}


def read_instance_masks(path: Path, skip_channels: int = 0) -> np.ndarray:
    """Instance ids int64 [H,W] (0 = background) from a PNG id map or a VIS-style `.npy` (module docstring)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"missing mask file: {path}")
    if path.suffix == ".npy":
        array = np.load(path)
        if array.ndim == 2:
            return array.astype(np.int64)
        if array.ndim != 3:
            raise ValueError(f"{path}: VIS masks must be [C,H,W] or [H,W], got {array.shape}")
        stack = array[skip_channels:] > 0.5
        ids = np.zeros(stack.shape[1:], dtype=np.int64)
        for c in range(stack.shape[0] - 1, -1, -1):
            ids[stack[c]] = c + 1
        return ids
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ValueError(f"not a readable mask image: {path}")
    if image.ndim != 2:
        raise ValueError(f"{path}: masks must be 1-channel, got shape {image.shape}")
    return image.astype(np.int64)


def write_mask_png(path: Path, mask: np.ndarray) -> None:
    """Write a bool mask or an id map [H,W] as a PNG (uint8 when ids < 256, else uint16)."""
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"mask must be [H,W], got {mask.shape}")
    if mask.min() < 0 or mask.max() > 65535:
        raise ValueError("mask ids must lie in [0, 65535]")
    dtype = np.uint8 if mask.max() < 256 else np.uint16
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), mask.astype(dtype)):
        raise OSError(f"could not write mask {path}")

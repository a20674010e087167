"""The frame a reader hands on, its transforms (K and boxes follow the image, DESIGN §2), and the writers of the
prepared format that every reader shares (`data.kitti`, `data.cityscapes`, `data.waymo`).

A reader turns each source frame into a `Frame` (image, K, boxes, optional instance ids) at the source
resolution, applies `crop_frame` / `resize_frame`, and writes it with `write_frame`. Ground-truth depth is
never resized (sparse LiDAR depth would be smeared): readers project the points again at the prepared
resolution (`splat_nearest`).

Resizing follows SfMLearner (Zhou et al. 2017): `cv2.resize` (area filter) and K scaled by
`(W'/W, H'/H)` (DESIGN §2). cv2 maps pixel centres by `u' = (u + 0.5) s - 0.5`, so the principal point
of the scaled K is off by `0.5 (1 - s)` pixel (0.17 px for KITTI's 1242 -> 832), as in SfMLearner and
Monodepth2.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
import torch

from dacsac_lite.data import format as fmt
from dacsac_lite.data.boxes import boxes_from_instance_mask, crop_boxes, read_detections, scale_boxes


@dataclass
class Frame:
    """One source frame on its way to the prepared format."""

    image: np.ndarray  # [H,W,3] float32 in [0,1]
    K: np.ndarray  # [3,3] float64, pixels of `image`
    boxes: torch.Tensor | None = None  # [N,4] (x1, y1, x2, y2); None = no box source for this dataset
    instance: np.ndarray | None = None  # [H,W] int32 instance ids (0 = no object), where the source has them


def scale_intrinsics(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """DESIGN §2: resizing by (sx, sy) scales rows 0 and 1 of K [3,3] -> [3,3]."""
    K = np.array(K, dtype=np.float64)
    K[0] *= sx
    K[1] *= sy
    return K


def crop_intrinsics(K: np.ndarray, x0: float, y0: float) -> np.ndarray:
    """DESIGN §2: cropping at (x0, y0) subtracts the offset from cx, cy of K [3,3] -> [3,3]."""
    K = np.array(K, dtype=np.float64)
    K[0, 2] -= x0
    K[1, 2] -= y0
    return K


def resize_frame(frame: Frame, width: int, height: int) -> Frame:
    """Resize image (area filter), instance ids (nearest), K and boxes to `width x height`."""
    h, w = frame.image.shape[:2]
    sx, sy = width / w, height / h
    image = cv2.resize(frame.image, (width, height), interpolation=cv2.INTER_AREA)
    instance = None
    if frame.instance is not None:
        instance = cv2.resize(frame.instance, (width, height), interpolation=cv2.INTER_NEAREST)
    boxes = frame.boxes
    if boxes is not None and len(boxes):
        boxes = scale_boxes(boxes, sx, sy)
    return Frame(image=image, K=scale_intrinsics(frame.K, sx, sy), boxes=boxes, instance=instance)


def crop_frame(frame: Frame, x0: int, y0: int, width: int, height: int) -> Frame:
    """Keep the window `[x0, x0 + width) x [y0, y0 + height)`; K and boxes follow, emptied boxes go."""
    h, w = frame.image.shape[:2]
    if x0 < 0 or y0 < 0 or x0 + width > w or y0 + height > h or width <= 0 or height <= 0:
        raise ValueError(f"crop [{x0}, {x0 + width}) x [{y0}, {y0 + height}) is outside the {w}x{h} image")
    window = (slice(y0, y0 + height), slice(x0, x0 + width))
    boxes = frame.boxes
    if boxes is not None and len(boxes):
        boxes = crop_boxes(boxes, x0, y0, width, height)
    instance = None if frame.instance is None else np.ascontiguousarray(frame.instance[window])
    return Frame(np.ascontiguousarray(frame.image[window]), crop_intrinsics(frame.K, x0, y0), boxes, instance)


def read_instance_png(path: Path) -> np.ndarray:
    """Read a single-channel instance-id PNG (8 or 16 bit; 0 = no object) -> int32 [H,W]."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"missing instance mask: {path}")
    ids = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if ids is None or ids.ndim != 2:
        raise ValueError(f"not a single-channel instance-id PNG: {path}")
    return ids.astype(np.int32)


def find_detection_file(det_root: Path, stem: Path) -> Path:
    """The detection file `det_root/<stem>.json` or `.txt` of one image (error naming both when absent)."""
    candidates = [Path(det_root) / f"{stem}{suffix}" for suffix in (".json", ".txt")]
    for path in candidates:
        if path.is_file():
            return path
    raise FileNotFoundError(f"missing detection file: {candidates[0]} (or {candidates[1].name})")


def with_mask_boxes(frame: Frame) -> Frame:
    """The frame with the tight boxes of its instance ids [H,W] as boxes."""
    if frame.instance.shape != frame.image.shape[:2]:
        raise ValueError(f"instance mask is {frame.instance.shape}, image is {frame.image.shape[:2]}")
    boxes, _ = boxes_from_instance_mask(torch.from_numpy(frame.instance))
    return replace(frame, boxes=boxes)


def with_detections(frame: Frame, path: Path, min_score: float) -> Frame:
    """The frame with the boxes of detection file `path`, clipped to the image (boxes outside dropped)."""
    boxes = read_detections(path, min_score)
    h, w = frame.image.shape[:2]
    return replace(frame, boxes=crop_boxes(boxes, 0, 0, w, h) if len(boxes) else boxes)


def splat_nearest(cols: np.ndarray, rows: np.ndarray, depth: np.ndarray, height: int, width: int) -> np.ndarray:
    """Depth map [H,W] float32 from points at integer pixels (cols [N], rows [N]) with depth [N] > 0:
    points outside the image dropped, the nearest point wins where several hit one pixel, 0 = no point."""
    keep = (depth > 0) & (cols >= 0) & (rows >= 0) & (cols < width) & (rows < height)
    flat = rows[keep].astype(np.int64) * width + cols[keep].astype(np.int64)
    depth = depth[keep]
    order = np.argsort(depth, kind="stable")  # nearest first
    flat, depth = flat[order], depth[order]
    _, first = np.unique(flat, return_index=True)  # first occurrence of each pixel = its nearest point
    out = np.zeros(height * width, dtype=np.float32)
    out[flat[first]] = depth[first]
    return out.reshape(height, width)


def write_frame(seq_dir: Path, index: int, frame: Frame, **gt: np.ndarray) -> None:
    """Write one prepared frame: image, boxes (when the source has a box source), ground truth."""
    fmt.write_image(seq_dir / f"{fmt.frame_name(index)}.png", frame.image)
    if frame.boxes is not None:
        fmt.write_boxes(seq_dir, index, frame.boxes.numpy())
    if frame.instance is not None:
        gt["instance"] = frame.instance.astype(np.int32)
    if gt:
        fmt.write_gt(seq_dir, index, **gt)


def write_splits(root: Path, sequences: list[str], val_fraction: float, seed: int) -> tuple[list[str], list[str]]:
    """Write `train.txt` / `val.txt`: a seeded random `val_fraction` of the sequences in val (at least one
    when there are two or more and the fraction is positive; 1.0 = evaluation data, everything in val).
    A split left empty gets no file (a missing `val.txt` means: no validation split)."""
    if not 0.0 <= val_fraction <= 1.0:
        raise ValueError(f"val_fraction must be in [0, 1], got {val_fraction}")
    names = sorted(sequences)
    random.Random(seed).shuffle(names)
    n_val = int(round(val_fraction * len(names)))
    if val_fraction > 0 and len(names) >= 2:
        n_val = max(n_val, 1)
    val, train = sorted(names[:n_val]), sorted(names[n_val:])
    for name, split in (("train", train), ("val", val)):
        path = Path(root) / f"{name}.txt"
        if split:
            fmt.write_split(Path(root), name, split)
        elif path.exists():
            path.unlink()
    return train, val

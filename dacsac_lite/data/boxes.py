"""Detection boxes, the weak prior of CSAC: transforms that follow the image, and the paper's random margin.

A frame's boxes are a float tensor `[N,4]` of `(x1, y1, x2, y2)` in pixels of that frame (DESIGN §2).
Pixel `(u, v)` is inside when `x1 <= u < x2` and `y1 <= v < y2` (half-open, like slicing), so a box
covering columns `a .. b-1` is `x1 = a, x2 = b`. With that convention the transforms are exact:

- resize by `(sx, sy)`: multiply the coordinates (pixel centre `u` lands on `(u + 0.5) * sx - 0.5`, so the
  box's continuous extent `[x1 - 0.5, x2 - 0.5)` scales to `[x1 sx - 0.5, x2 sx - 0.5)`);
- crop at `(x0, y0)`: subtract the offset and clip to the crop;
- horizontal flip of a `W`-wide image: column `u` goes to `W - 1 - u`, so `[x1, x2)` goes to `[W - x2, W - x1)`.

Paper §4.1: "detection prior in CSAC training with a random margin up to 10 % for generating detection
box" — `add_random_margin` draws that margin, `boxes_from_instance_mask` gives the tight boxes it widens.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from dacsac_lite.shapes import check_shape


def _check_boxes(boxes: torch.Tensor) -> None:
    """Boxes must be a finite float tensor [N,4] with x1 < x2 and y1 < y2."""
    check_shape(boxes, "N,4", "boxes")
    if not boxes.is_floating_point():
        raise TypeError(f"boxes must be a float tensor, got {boxes.dtype}")
    if not torch.isfinite(boxes).all():
        raise ValueError("boxes contain NaN or inf")
    if ((boxes[:, 2] <= boxes[:, 0]) | (boxes[:, 3] <= boxes[:, 1])).any():
        raise ValueError("boxes must have x1 < x2 and y1 < y2 (empty or inverted box)")


def _check_size(width: float, height: float) -> None:
    if not (width > 0 and height > 0):
        raise ValueError(f"image size must be positive, got width={width}, height={height}")


def scale_boxes(boxes: torch.Tensor, sx: float, sy: float) -> torch.Tensor:
    """Boxes [N,4] of an image resized by `sx` (columns) and `sy` (rows) -> [N,4]."""
    _check_boxes(boxes)
    if not (sx > 0 and sy > 0):
        raise ValueError(f"scale factors must be positive, got sx={sx}, sy={sy}")
    return boxes * boxes.new_tensor([sx, sy, sx, sy])


def clip_boxes(boxes: torch.Tensor, width: float, height: float) -> torch.Tensor:
    """Clamp boxes [N,4] to the image `[0, width] x [0, height]` -> [N,4] (boxes may become empty)."""
    _check_boxes(boxes)
    _check_size(width, height)
    x = boxes[:, 0::2].clamp(0.0, width)
    y = boxes[:, 1::2].clamp(0.0, height)
    return torch.stack([x[:, 0], y[:, 0], x[:, 1], y[:, 1]], dim=1)


def crop_boxes(boxes: torch.Tensor, x0: float, y0: float, width: float, height: float) -> torch.Tensor:
    """Boxes [N,4] of the crop `[x0, x0 + width) x [y0, y0 + height)` -> [M,4], boxes left empty dropped."""
    _check_boxes(boxes)
    _check_size(width, height)
    shifted = boxes - boxes.new_tensor([x0, y0, x0, y0])
    x = shifted[:, 0::2].clamp(0.0, width)
    y = shifted[:, 1::2].clamp(0.0, height)
    keep = (x[:, 1] > x[:, 0]) & (y[:, 1] > y[:, 0])
    return torch.stack([x[:, 0], y[:, 0], x[:, 1], y[:, 1]], dim=1)[keep]


def flip_boxes(boxes: torch.Tensor, width: float) -> torch.Tensor:
    """Boxes [N,4] of a horizontally flipped `width`-wide image: `[x1, x2)` -> `[W - x2, W - x1)`."""
    _check_boxes(boxes)
    if not width > 0:
        raise ValueError(f"image width must be positive, got {width}")
    return torch.stack([width - boxes[:, 2], boxes[:, 1], width - boxes[:, 0], boxes[:, 3]], dim=1)


def add_random_margin(
    boxes: torch.Tensor,
    max_fraction: float,
    width: float,
    height: float,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Paper §4.1: widen each side by U(0, max_fraction) of the box size, then clip to the image -> [N,4].

    Every side draws its own margin: x1 and x2 a fraction of the box width, y1 and y2 of its height.
    """
    _check_boxes(boxes)
    _check_size(width, height)
    if not 0.0 <= max_fraction < 1.0:
        raise ValueError(f"max_fraction must be in [0, 1), got {max_fraction}")
    size = (boxes[:, 2:] - boxes[:, :2]).repeat(1, 2)  # [N,4]: w, h, w, h
    fraction = torch.rand(boxes.shape, generator=generator, dtype=boxes.dtype) * max_fraction
    sign = boxes.new_tensor([-1.0, -1.0, 1.0, 1.0])
    return clip_boxes(boxes + sign * fraction * size, width, height)


def boxes_to_mask(boxes: list[torch.Tensor], height: int, width: int) -> torch.Tensor:
    """Pixels inside any box of their image: B tensors [N,4] -> bool [B,1,H,W] (half-open, DESIGN §2)."""
    device = boxes[0].device if len(boxes) else "cpu"
    u = torch.arange(width, device=device, dtype=torch.float32)
    v = torch.arange(height, device=device, dtype=torch.float32)
    masks = []
    for bx in boxes:
        bx = bx.reshape(-1, 4).float()
        inside_u = (u >= bx[:, 0, None]) & (u < bx[:, 2, None])  # [N,W]
        inside_v = (v >= bx[:, 1, None]) & (v < bx[:, 3, None])  # [N,H]
        masks.append((inside_v[:, :, None] & inside_u[:, None, :]).any(0))
    return torch.stack(masks)[:, None] if masks else torch.zeros(0, 1, height, width, dtype=torch.bool)


def boxes_from_instance_mask(mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Tight boxes of every instance of an id mask [H,W] (0 = no object) -> (boxes [N,4], ids [N])."""
    check_shape(mask, "H,W", "instance mask")
    if mask.is_floating_point():
        raise TypeError(f"instance mask must hold integer ids, got {mask.dtype}")
    height, width = mask.shape
    ids, inverse = torch.unique(mask.long(), return_inverse=True)
    v, u = torch.meshgrid(torch.arange(height), torch.arange(width), indexing="ij")
    index = inverse.flatten()

    def reduce(values: torch.Tensor, how: str, init: float) -> torch.Tensor:
        out = torch.full((len(ids),), init, dtype=torch.float32)
        return out.scatter_reduce(0, index, values.flatten().float(), reduce=how)

    boxes = torch.stack(
        [reduce(u, "amin", width), reduce(v, "amin", height), reduce(u, "amax", -1) + 1, reduce(v, "amax", -1) + 1],
        dim=1,
    )
    keep = ids != 0
    return boxes[keep], ids[keep]


def read_detections(path: Path, min_score: float = 0.0) -> torch.Tensor:
    """Read one frame's detections -> [N,4] float32 (boxes scoring below `min_score` dropped).

    `.json`: a list of `[x1, y1, x2, y2]` or `[x1, y1, x2, y2, score]`;
    `.txt`: one box per line, `x1 y1 x2 y2` or `x1 y1 x2 y2 score` (blank lines ignored).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"missing detection file: {path}")
    try:
        if path.suffix == ".json":
            rows = [list(map(float, row)) for row in json.loads(path.read_text())]
        elif path.suffix == ".txt":
            rows = [list(map(float, line.split())) for line in path.read_text().splitlines() if line.strip()]
        else:
            raise ValueError(f"unknown detection file type {path.suffix!r} (use .json or .txt)")
    except (ValueError, TypeError, json.JSONDecodeError) as err:
        raise ValueError(f"malformed detection file {path}: {err}") from err
    if any(len(row) not in (4, 5) for row in rows):
        raise ValueError(f"malformed detection file {path}: each box needs 4 numbers and an optional score")
    scores = np.array([row[4] if len(row) == 5 else np.inf for row in rows])
    boxes = torch.tensor([row[:4] for row in rows], dtype=torch.float32).reshape(-1, 4)
    boxes = boxes[torch.from_numpy(scores >= min_score)]
    try:
        _check_boxes(boxes)
    except ValueError as err:
        raise ValueError(f"malformed detection file {path}: {err}") from err
    return boxes

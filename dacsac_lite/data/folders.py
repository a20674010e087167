"""Snippet dataset over the prepared-sequence format (DESIGN §5), with geometry-consistent augmentation.

An item is a snippet of `S` consecutive frames of one sequence; the target is the middle frame
(`S // 2`) and the others are its neighbours (the source views of the warping losses, paper §3.1).

Item (a dict; tensors at the resolution of `images`):
- `images` [S,3,H,W] float32 in [0,1], `K` [3,3], `boxes` (list of S float32 [N,4], DESIGN §2),
- where the dataset has them: `gt_depth` [S,1,H,W] (0 = unknown), `gt_instance` [S,1,H,W] int64,
  `gt_moving` [S,1,H,W] bool, `gt_residual` [S-1,3,H,W] and `gt_flow` [S-1,2,H,W] (frame s -> s+1),
  `gt_pose` [S,4,4] camera-to-world,
- `sequence` (name) and `frame` (index of the target frame).

Augmentation (`augment=True`, the policy of SC-SfMLearner plus colour jitter), one draw per snippet
so that all frames stay consistent:
- horizontal flip (`flip_item`): mirrors the camera frame, `x -> -x`; see its docstring for K, pose,
  residual and flow;
- random scale-and-crop (`scale_crop_item`): upscale by `sx, sy` in [1, 1.15], crop back to H x W;
- colour jitter (`jitter_images`): brightness, contrast, saturation, hue (images only).

Resampling convention (one rule for resizing and scale-and-crop): output pixel `u'` shows the input at
`u = (u' + x0) / sx`, i.e. pixel centres map by `u' = sx * u - x0`. With it the DESIGN §2 rule is exact:
rows 0 and 1 of K are scaled by `(sx, sy)` and the crop offset is subtracted from `(cx, cy)`. Resizing to
`height x width` keeps the outer pixel centres (`sx = (W' - 1) / (W - 1)`, like `align_corners=True`).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from kornia.enhance import adjust_hue, adjust_saturation

from dacsac_lite.data import format as fmt
from dacsac_lite.data.boxes import add_random_margin, crop_boxes, flip_boxes, scale_boxes
from dacsac_lite.geometry import pixels_to_grid

# ground-truth arrays of `gt/<frame>.npz` -> item keys; per-frame maps vs maps of frame pairs (s -> s+1)
_FRAME_GT = {"depth": "gt_depth", "instance": "gt_instance", "moving": "gt_moving"}
_PAIR_GT = {"residual": "gt_residual", "flow": "gt_flow"}
_NEAREST_KEYS = ("gt_depth", "gt_instance", "gt_moving", "gt_residual", "gt_flow")
_MIRROR = torch.diag(torch.tensor([-1.0, 1.0, 1.0, 1.0]))  # x -> -x in camera (and world) coordinates


# ----------------------------------------------------------------------------------------------
# Augmentations on one item (pure functions; the dataset draws their parameters)
# ----------------------------------------------------------------------------------------------


def flip_item(item: dict) -> dict:
    """Horizontal flip `u -> (W-1) - u` of every map of a snippet, with K, boxes, poses and motion updated.

    Flipping the image is the same as mirroring the scene in the camera frame, `X' = M X` with
    `M = diag(-1, 1, 1)`: then `u' = fx x'/z + cx'` equals `(W-1) - u` when `cx' = (W-1) - cx`
    (in general `K' = A K M`, `A` the pixel flip, which also negates a skew). Relative motions become
    `T' = M T M` (so camera-to-world poses are conjugated by `diag(-1,1,1,1)`, a mirrored world),
    and residual translations and flows, being vectors in camera or pixel x, change the sign of x.
    """
    W = item["images"].shape[-1]
    out = dict(item)
    for key in ("images",) + _NEAREST_KEYS:
        if key in item:
            out[key] = item[key].flip(-1)
    for key in ("gt_residual", "gt_flow"):
        if key in item:
            out[key] = out[key].clone()
            out[key][:, 0] = -out[key][:, 0]
    A = torch.tensor([[-1.0, 0.0, W - 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], dtype=item["K"].dtype)
    out["K"] = A @ item["K"] @ _MIRROR[:3, :3].to(item["K"].dtype)
    out["boxes"] = [flip_boxes(b, W) for b in item["boxes"]]
    if "gt_pose" in item:
        M = _MIRROR.to(item["gt_pose"].dtype)
        out["gt_pose"] = M @ item["gt_pose"] @ M
    return out


def _source_positions(sx: float, sy: float, x0: float, y0: float, height: int, width: int) -> torch.Tensor:
    """Input pixel positions `((u'+x0)/sx, (v'+y0)/sy)` of every output pixel -> [1,2,height,width]."""
    u = (torch.arange(width, dtype=torch.float64) + x0) / sx
    v = (torch.arange(height, dtype=torch.float64) + y0) / sy
    vv, uu = torch.meshgrid(v, u, indexing="ij")
    return torch.stack([uu, vv]).unsqueeze(0)


def _resample_maps(item: dict, sx: float, sy: float, x0: float, y0: float, height: int, width: int) -> dict:
    """Everything of a snippet but its images under the map `u' = sx u - x0`, `v' = sy v - y0`.

    Ground-truth maps take the nearest input pixel, keeping their values (depth and residual are
    metric, unchanged by an image transform), except flow, whose pixel displacements scale by
    `(sx, sy)`. `K' = [[sx, 0, -x0], [0, sy, -y0], [0, 0, 1]] K`; boxes are scaled, shifted, clipped
    to the output, and empty ones dropped.
    """
    H, W = item["images"].shape[-2:]
    pos = _source_positions(sx, sy, x0, y0, height, width)
    u, v = pos[0, 0, 0], pos[0, 1, :, 0]
    tol = 1e-6
    if u[0] < -tol or u[-1] > W - 1 + tol or v[0] < -tol or v[-1] > H - 1 + tol:
        raise ValueError(f"window (s=({sx}, {sy}), offset=({x0}, {y0}), {width}x{height}) leaves the {W}x{H} image")
    out = dict(item)
    iu = torch.round(u).long().clamp(0, W - 1)
    iv = torch.round(v).long().clamp(0, H - 1)
    for key in _NEAREST_KEYS:
        if key in item:
            out[key] = item[key][..., iv, :][..., iu]
    if "gt_flow" in item:
        out["gt_flow"] = out["gt_flow"] * torch.tensor([sx, sy], dtype=out["gt_flow"].dtype).view(1, 2, 1, 1)
    A = torch.tensor([[sx, 0.0, -x0], [0.0, sy, -y0], [0.0, 0.0, 1.0]], dtype=item["K"].dtype)
    out["K"] = A @ item["K"]
    out["boxes"] = [crop_boxes(scale_boxes(b, sx, sy), x0, y0, width, height) for b in item["boxes"]]
    return out


def scale_crop_item(item: dict, sx: float, sy: float, x0: float, y0: float, height: int, width: int) -> dict:
    """Scale-and-crop (SC-SfMLearner's RandomScaleCrop): output pixel `(u', v')` shows input `((u'+x0)/sx, (v'+y0)/sy)`.

    Images are sampled bilinearly (zooming in, `sx, sy >= 1`); the rest as `_resample_maps`.
    """
    H, W = item["images"].shape[-2:]
    out = _resample_maps(item, sx, sy, x0, y0, height, width)
    images = item["images"]
    grid = pixels_to_grid(_source_positions(sx, sy, x0, y0, height, width), H, W).to(images.dtype)
    out["images"] = F.grid_sample(images, grid.expand(images.shape[0], -1, -1, -1), mode="bilinear", align_corners=True)
    return out


def resize_item(item: dict, height: int, width: int) -> dict:
    """Resize a snippet to `height x width` keeping the outer pixel centres: `sx = (W'-1)/(W-1)`.

    Images: antialiased bilinear with `align_corners=True` (the same pixel map); the rest as `_resample_maps`.
    """
    H, W = item["images"].shape[-2:]
    if (H, W) == (height, width):
        return item
    sx = (width - 1) / max(W - 1, 1)
    sy = (height - 1) / max(H - 1, 1)
    out = _resample_maps(item, sx, sy, 0.0, 0.0, height, width)
    out["images"] = F.interpolate(
        item["images"], size=(height, width), mode="bilinear", align_corners=True, antialias=True
    ).clamp(0.0, 1.0)
    return out


def jitter_images(
    images: torch.Tensor, brightness: float, contrast: float, saturation: float, hue: float
) -> torch.Tensor:
    """Colour jitter [S,3,H,W] with one set of factors for the whole snippet (the photometric loss compares frames).

    Brightness and contrast are multiplicative (contrast about the snippet's mean grey level); saturation
    scales the HSV saturation; `hue` is a rotation in radians.
    """
    x = (images * brightness).clamp(0.0, 1.0)
    grey = (0.299 * x[:, 0] + 0.587 * x[:, 1] + 0.114 * x[:, 2]).mean()
    x = (contrast * x + (1.0 - contrast) * grey).clamp(0.0, 1.0)
    x = adjust_saturation(x, saturation)
    return adjust_hue(x, hue).clamp(0.0, 1.0)


# ----------------------------------------------------------------------------------------------
# Dataset
# ----------------------------------------------------------------------------------------------


class SequenceFolder(torch.utils.data.Dataset):
    """Snippets of `sequence_length` consecutive frames from the prepared sequences under `root`.

    root: folder of the prepared format; split: "train" / "val" (reads `root/<split>.txt`) or None
    (every sequence folder under root); height, width: resize on load (both or neither);
    augment: flip (probability `flip_prob`), scale-and-crop (scale uniform in `scale_range`, per axis),
    colour jitter (probability `jitter_prob`, ranges `jitter` = (brightness, contrast, saturation, hue)
    as in torchvision, hue in fractions of a turn); box_margin: enlarge every box by a random margin of
    up to this fraction of its size per side (the paper uses 0.1 for the CSAC detection prior).
    All randomness of item `i` comes from a generator seeded by `(seed, epoch, i)`: deterministic with
    any number of data-loader workers; call `set_epoch` to draw new augmentations each epoch.
    """

    def __init__(
        self,
        root: str | Path,
        split: str | None = "train",
        sequence_length: int = 3,
        augment: bool = False,
        height: int | None = None,
        width: int | None = None,
        seed: int = 0,
        box_margin: float = 0.0,
        flip_prob: float = 0.5,
        scale_range: tuple[float, float] = (1.0, 1.15),
        jitter_prob: float = 0.5,
        jitter: tuple[float, float, float, float] = (0.2, 0.2, 0.2, 0.05),
    ) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"dataset root not found: {self.root}")
        if sequence_length < 2:
            raise ValueError(f"sequence_length must be >= 2 (a target and a neighbour), got {sequence_length}")
        if (height is None) != (width is None):
            raise ValueError("give both height and width, or neither")
        if not 0.0 <= box_margin < 1.0:
            raise ValueError(f"box_margin must be in [0, 1), got {box_margin}")
        if not 1.0 <= scale_range[0] <= scale_range[1]:
            raise ValueError(f"scale_range must satisfy 1 <= low <= high (scale-and-crop only zooms in), got {scale_range}")
        self.sequence_length = sequence_length
        self.augment = augment
        self.height, self.width = height, width
        self.seed, self.epoch = seed, 0
        self.box_margin = box_margin
        self.flip_prob, self.scale_range = flip_prob, scale_range
        self.jitter_prob, self.jitter = jitter_prob, jitter
        self.samples = self._index(self._sequences(split))
        if not self.samples:
            raise ValueError(
                f"no snippet of {sequence_length} consecutive frames under {self.root} (split {split!r})"
            )

    def _sequences(self, split: str | None) -> list[Path]:
        if split is None:
            return sorted(p for p in self.root.iterdir() if (p / "cam.txt").exists())
        dirs = [self.root / name for name in fmt.read_split(self.root, split)]
        for d in dirs:
            if not d.is_dir():
                raise FileNotFoundError(f"sequence {d.name!r} listed in {split}.txt not found: {d}")
        return dirs

    def _index(self, seq_dirs: list[Path]) -> list[tuple[Path, list[int]]]:
        """Every window of `sequence_length` consecutive frame indices of every sequence."""
        S = self.sequence_length
        samples = []
        for seq in seq_dirs:
            frames = fmt.list_frames(seq)
            for j in range(len(frames) - S + 1):
                window = frames[j : j + S]
                if window[-1] - window[0] == S - 1:
                    samples.append((seq, window))
        return samples

    def set_epoch(self, epoch: int) -> None:
        """Select the augmentations of another epoch (same seed, new draws)."""
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.samples)

    def load(self, index: int) -> dict:
        """Item `index` as stored (no resizing, no augmentation)."""
        seq, frames = self.samples[index]
        arrays = [fmt.read_image(seq / f"{fmt.frame_name(f)}.png") for f in frames]
        if len({a.shape for a in arrays}) > 1:
            raise ValueError(f"frames {frames} of {seq} differ in size: {[a.shape for a in arrays]}")
        images = torch.from_numpy(np.stack(arrays)).permute(0, 3, 1, 2).contiguous()
        H, W = images.shape[-2:]
        item = {
            "images": images,
            "K": torch.from_numpy(fmt.read_intrinsics(seq)),
            "boxes": [torch.from_numpy(fmt.read_boxes(seq, f)) for f in frames],
            "sequence": seq.name,
            "frame": frames[self.sequence_length // 2],
        }
        gts = [fmt.read_gt(seq, f) for f in frames]
        for name, key in _FRAME_GT.items():
            if all(name in g for g in gts):
                item[key] = torch.from_numpy(np.stack([g[name] for g in gts]))[:, None]
        for name, key in _PAIR_GT.items():
            if all(name in g for g in gts[:-1]):
                item[key] = torch.from_numpy(np.stack([g[name] for g in gts[:-1]]))
        item = _cast(item, seq, (H, W))
        poses = fmt.read_poses(seq)
        if poses is not None:
            if poses.shape[0] <= frames[-1]:
                raise ValueError(f"{seq / 'gt' / 'poses.txt'} has {poses.shape[0]} poses, frame {frames[-1]} needs more")
            item["gt_pose"] = torch.from_numpy(poses[frames]).float()
        return item

    def __getitem__(self, index: int) -> dict:
        item = self.load(index)
        if self.height is not None:
            item = resize_item(item, self.height, self.width)
        g = self.generator(index)
        if self.augment:
            item = self._augment(item, g)
        if self.box_margin > 0:
            H, W = item["images"].shape[-2:]
            item["boxes"] = [add_random_margin(b, self.box_margin, W, H, g) for b in item["boxes"]]
        return item

    def generator(self, index: int) -> torch.Generator:
        """The random generator of item `index` in the current epoch."""
        state = np.random.SeedSequence([self.seed, self.epoch, index]).generate_state(1)[0]
        return torch.Generator().manual_seed(int(state))

    def _augment(self, item: dict, g: torch.Generator) -> dict:
        """Flip, scale-and-crop, colour jitter, with parameters drawn from `g`."""
        r = torch.rand(9, generator=g, dtype=torch.float64).tolist()
        H, W = item["images"].shape[-2:]
        if r[0] < self.flip_prob:
            item = flip_item(item)
        lo, hi = self.scale_range
        sx, sy = lo + (hi - lo) * r[1], lo + (hi - lo) * r[2]
        x0 = math.floor(r[3] * (math.floor((sx - 1.0) * (W - 1)) + 1))  # crop inside [0, sx (W-1)]
        y0 = math.floor(r[4] * (math.floor((sy - 1.0) * (H - 1)) + 1))
        item = scale_crop_item(item, sx, sy, float(x0), float(y0), H, W)
        if r[5] < self.jitter_prob:
            b, c, s, h = self.jitter
            f = torch.rand(4, generator=g, dtype=torch.float64).tolist()
            item["images"] = jitter_images(
                item["images"],
                brightness=1.0 + b * (2 * f[0] - 1),
                contrast=1.0 + c * (2 * f[1] - 1),
                saturation=1.0 + s * (2 * f[2] - 1),
                hue=2 * math.pi * h * (2 * f[3] - 1),
            )
        return item


def _cast(item: dict, seq: Path, size: tuple[int, int]) -> dict:
    """Give ground-truth maps the item dtypes and check their sizes against the frames."""
    dtypes = {"gt_depth": torch.float32, "gt_instance": torch.int64, "gt_moving": torch.bool,
              "gt_residual": torch.float32, "gt_flow": torch.float32}
    for key, dtype in dtypes.items():
        if key in item:
            if tuple(item[key].shape[-2:]) != size:
                raise ValueError(f"{key} of {seq} is {list(item[key].shape[-2:])}, frames are {list(size)}")
            item[key] = item[key].to(dtype)
    if "gt_depth" in item and not torch.isfinite(item["gt_depth"]).all():
        raise ValueError(f"gt depth of {seq} contains NaN or inf (use 0 for unknown)")
    return item


def resize_batch(batch: dict, height: int, width: int) -> dict:
    """A collated batch (images [B,S,3,H,W]) with every snippet resized by `resize_item` -> images [B,S,3,height,width]."""
    items = [{key: value[i] for key, value in batch.items()} for i in range(len(batch["boxes"]))]
    return collate_snippets([resize_item(item, height, width) for item in items])


def collate_snippets(items: list[dict]) -> dict:
    """Batch items: tensors stacked to [B,...], `boxes` a list of B lists of S tensors, names a list."""
    if not items:
        raise ValueError("cannot collate an empty list of items")
    keys = set(items[0])
    for it in items[1:]:
        if set(it) != keys:
            raise ValueError(f"items have different keys: {sorted(keys)} vs {sorted(it)}")
    batch = {}
    for key in items[0]:
        values = [it[key] for it in items]
        if key == "boxes" or isinstance(values[0], str):
            batch[key] = values
        elif isinstance(values[0], torch.Tensor):
            shapes = {tuple(v.shape) for v in values}
            if len(shapes) > 1:
                raise ValueError(f"cannot stack {key!r}: shapes differ {sorted(shapes)}")
            batch[key] = torch.stack(values)
        else:
            batch[key] = torch.tensor(values)
    return batch

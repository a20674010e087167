"""The forward warp (Eq. 1) as `dacsac_lite.geometry.forward_warp` computed it before issue 20: the reference of
tests/test_geometry.py and the baseline of benchmarks/bench_geometry.py.

It materialises all s x s sub-pixel samples at once (`grid_sample` of the image and the depth), back-projects
them through `K^-1`, moves them with `T`, projects them, and keeps per target pixel the largest inverse depth
(`scatter_reduce` amax), averaging exact ties. The library now computes the same splat offset by offset.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from dacsac_lite.geometry import backproject, pixels_to_grid, project, transform_points

_Z_MIN = 1e-3


def _subpixel_samples(image: torch.Tensor, depth: torch.Tensor, upscale: int):
    """`upscale` x `upscale` samples per pixel at `(j + 0.5) / s - 0.5` -> (pixels, bilinear image, nearest depth)."""
    B, _, H, W = image.shape
    s = upscale
    u = ((torch.arange(W * s, dtype=image.dtype) + 0.5) / s - 0.5).clamp(0, W - 1)
    v = ((torch.arange(H * s, dtype=image.dtype) + 0.5) / s - 0.5).clamp(0, H - 1)
    vv, uu = torch.meshgrid(v, u, indexing="ij")
    pixels = torch.stack([uu, vv]).unsqueeze(0).expand(B, 2, H * s, W * s)
    grid = pixels_to_grid(pixels, H, W)
    img = F.grid_sample(image, grid, mode="bilinear", align_corners=True)
    dep = F.grid_sample(depth, grid, mode="nearest", align_corners=True)
    return pixels, img, dep


def forward_warp_reference(src_image, src_depth, T_src_to_tgt, K, upscale: int = 1):
    """(image [B,C,H,W], depth [B,1,H,W], valid [B,1,H,W]) of the z-buffer splat, all samples in one pass."""
    B, C, H, W = src_image.shape
    if upscale == 1:
        image, depth = src_image, src_depth
        points = backproject(src_depth, K)
    else:
        pixels, image, depth = _subpixel_samples(src_image, src_depth, upscale)
        h, w = pixels.shape[-2:]
        homo = torch.cat([pixels, torch.ones_like(pixels[:, :1])], 1).reshape(B, 3, h * w)
        points = (torch.linalg.inv(K.to(pixels.dtype)) @ homo).reshape(B, 3, h, w) * depth
    tgt_pixels, z = project(transform_points(T_src_to_tgt, points), K)
    u = torch.round(tgt_pixels[:, 0]).long()
    v = torch.round(tgt_pixels[:, 1]).long()
    keep = (u >= 0) & (u < W) & (v >= 0) & (v < H) & (z[:, 0] > _Z_MIN)
    index = (v.clamp(0, H - 1) * W + u.clamp(0, W - 1)).reshape(B, -1)
    inv_z = torch.where(keep, 1.0 / z[:, 0].clamp(min=_Z_MIN), torch.zeros_like(z[:, 0])).reshape(B, -1)
    zbuf = torch.zeros(B, H * W, dtype=inv_z.dtype).scatter_reduce(1, index, inv_z.detach(), reduce="amax")
    winner = keep.reshape(B, -1) & (inv_z.detach() == zbuf.gather(1, index))
    values = torch.cat([image, z], 1).reshape(B, C + 1, -1)
    weight = winner.to(values.dtype).unsqueeze(1)
    total = torch.zeros(B, C + 1, H * W).scatter_add(2, index.unsqueeze(1).expand(B, C + 1, -1), values * weight)
    count = torch.zeros(B, 1, H * W).scatter_add(2, index.unsqueeze(1), weight)
    out = (total / count.clamp(min=1.0)).reshape(B, C + 1, H, W)
    return out[:, :C], out[:, C:], (count > 0).reshape(B, 1, H, W)

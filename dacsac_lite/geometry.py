"""Camera geometry: pinhole projection, SE(3) poses, inverse warping and forward (splatting) warping.

Conventions (DESIGN §2): pixel `(u, v)` = (column, row) with integer coordinates at pixel centres;
poses `T_a_to_b` map points in camera-a coordinates to camera-b coordinates, `X_b = T_a_to_b @ X_a`;
pose vectors are `[tx, ty, tz, rx, ry, rz]` with `R = Rx(rx) @ Ry(ry) @ Rz(rz)`.

The paper's two projection functions (§3.1):
- `forward_warp` is F_fwd of Eq. 1: every source pixel is moved into the target camera and splatted;
- `inverse_warp` is F_inv of Eq. 2: every target pixel is moved into the source camera, with the rigid
  motion plus a per-pixel residual translation, and the source image is sampled there.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from kornia.geometry.depth import depth_to_3d

_Z_MIN = 1e-3  # points nearer than this to the camera plane are invalid (metres / scene units)


# ----------------------------------------------------------------------------------------------
# Input checks
# ----------------------------------------------------------------------------------------------


def _check_shape(name: str, x: torch.Tensor, shape: tuple) -> None:
    """Raise ValueError unless `x` has `len(shape)` dims and matches every non-None size."""
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    ok = x.dim() == len(shape) and all(s is None or s == d for s, d in zip(shape, x.shape))
    if not ok:
        want = "[" + ",".join("*" if s is None else str(s) for s in shape) + "]"
        raise ValueError(f"{name} must have shape {want}, got {list(x.shape)}")


def _check_depth(name: str, depth: torch.Tensor) -> None:
    """Depth must be [B,1,H,W], finite and strictly positive."""
    _check_shape(name, depth, (None, 1, None, None))
    if not torch.isfinite(depth).all():
        raise ValueError(f"{name} contains NaN or inf")
    if (depth <= 0).any():
        raise ValueError(f"{name} must be strictly positive (min {depth.min().item():.3g})")


def check_intrinsics(K: torch.Tensor, batch: int) -> None:
    """K must be [B,3,3], finite, with non-zero focal lengths (invertible)."""
    _check_shape("K", K, (batch, 3, 3))
    if not torch.isfinite(K).all():
        raise ValueError("K contains NaN or inf")
    det = torch.linalg.det(K.double())
    if (det.abs() < 1e-12).any():
        raise ValueError("K is singular (zero focal length?)")


def _check_finite(name: str, x: torch.Tensor) -> None:
    """Raise ValueError where `x` holds NaN or inf."""
    if not torch.isfinite(x).all():
        raise ValueError(f"{name} contains NaN or inf")


def _check_pose(name: str, T: torch.Tensor, batch: int) -> None:
    _check_shape(name, T, (batch, 4, 4))
    if not torch.isfinite(T).all():
        raise ValueError(f"{name} contains NaN or inf")


# ----------------------------------------------------------------------------------------------
# Poses
# ----------------------------------------------------------------------------------------------


def euler2mat(angles: torch.Tensor) -> torch.Tensor:
    """Rotation `R = Rx(rx) @ Ry(ry) @ Rz(rz)` from Euler angles [B,3] (radians) -> [B,3,3]."""
    _check_shape("angles", angles, (None, 3))
    rx, ry, rz = angles.unbind(-1)
    one, zero = torch.ones_like(rx), torch.zeros_like(rx)
    cx, sx, cy, sy, cz, sz = rx.cos(), rx.sin(), ry.cos(), ry.sin(), rz.cos(), rz.sin()
    Rx = torch.stack([one, zero, zero, zero, cx, -sx, zero, sx, cx], -1).view(-1, 3, 3)
    Ry = torch.stack([cy, zero, sy, zero, one, zero, -sy, zero, cy], -1).view(-1, 3, 3)
    Rz = torch.stack([cz, -sz, zero, sz, cz, zero, zero, zero, one], -1).view(-1, 3, 3)
    return Rx @ Ry @ Rz


def pose_vec2mat(vec: torch.Tensor) -> torch.Tensor:
    """Pose 6-vector `[tx, ty, tz, rx, ry, rz]` [B,6] -> homogeneous transform [B,4,4] (DESIGN §2)."""
    _check_shape("vec", vec, (None, 6))
    _check_finite("vec", vec)
    T = torch.zeros(vec.shape[0], 4, 4, dtype=vec.dtype, device=vec.device)
    T[:, :3, :3] = euler2mat(vec[:, 3:])
    T[:, :3, 3] = vec[:, :3]
    T[:, 3, 3] = 1.0
    return T


def invert_pose(T: torch.Tensor) -> torch.Tensor:
    """Exact SE(3) inverse `[R^T, -R^T t]` of [B,4,4] transforms."""
    _check_shape("T", T, (None, 4, 4))
    R_t = T[:, :3, :3].transpose(1, 2)
    out = torch.zeros_like(T)
    out[:, :3, :3] = R_t
    out[:, :3, 3] = -(R_t @ T[:, :3, 3:]).squeeze(-1)
    out[:, 3, 3] = 1.0
    return out


def transform_points(T: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Apply [B,4,4] rigid transforms to a [B,3,H,W] point map: `R @ X + t`."""
    B, _, H, W = points.shape
    X = points.reshape(B, 3, H * W)
    return (T[:, :3, :3] @ X + T[:, :3, 3:]).reshape(B, 3, H, W)


# ----------------------------------------------------------------------------------------------
# Pinhole camera
# ----------------------------------------------------------------------------------------------


def backproject(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Pixels to camera points, `X = D(p) K^-1 [u, v, 1]^T`: depth [B,1,H,W], K [B,3,3] -> [B,3,H,W]."""
    _check_depth("depth", depth)
    check_intrinsics(K, depth.shape[0])
    return depth_to_3d(depth, K.to(depth.dtype), normalize_points=False)


def project(points: torch.Tensor, K: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Camera points [B,3,H,W] -> (pixels [B,2,H,W] as (u, v), z [B,1,H,W]); z is clamped to 1e-3 for the division."""
    _check_shape("points", points, (None, 3, None, None))
    check_intrinsics(K, points.shape[0])
    B, _, H, W = points.shape
    z = points[:, 2:3]
    xy = points[:, :2] / z.clamp(min=_Z_MIN)
    uv = K[:, :2, :2] @ xy.reshape(B, 2, H * W) + K[:, :2, 2:]
    return uv.reshape(B, 2, H, W), z


def pixels_to_grid(pixels: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Pixel coordinates [B,2,H,W] -> `grid_sample` grid [B,H,W,2] with align_corners=True: 2u/(W-1) - 1."""
    u = 2.0 * pixels[:, 0] / max(width - 1, 1) - 1.0
    v = 2.0 * pixels[:, 1] / max(height - 1, 1) - 1.0
    return torch.stack([u, v], dim=-1)


def in_image(pixels: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """[B,1,H,W] bool: pixel position lies inside the image (between the outer pixel centres, 1e-3 px slack)."""
    u, v = pixels[:, 0:1], pixels[:, 1:2]
    tol = 1e-3
    return (u >= -tol) & (u <= width - 1 + tol) & (v >= -tol) & (v <= height - 1 + tol)


# ----------------------------------------------------------------------------------------------
# Inverse warp (Eq. 2)
# ----------------------------------------------------------------------------------------------


@dataclass
class InverseWarpResult:
    """Output of `inverse_warp`, all on the target pixel grid."""

    image: torch.Tensor  # [B,C,H,W] source image sampled at the moved target points
    valid: torch.Tensor  # [B,1,H,W] bool: in the source image and in front of its camera
    pixels: torch.Tensor  # [B,2,H,W] (u, v) in the source image of every target pixel
    computed_depth: torch.Tensor | None = None  # [B,1,H,W] z of the moved target points in the source camera
    projected_depth: torch.Tensor | None = None  # [B,1,H,W] source depth sampled at `pixels`


def inverse_warp(
    src_image: torch.Tensor,
    tgt_depth: torch.Tensor,
    T_tgt_to_src: torch.Tensor,
    K: torch.Tensor,
    residual: torch.Tensor | None = None,
    src_depth: torch.Tensor | None = None,
    padding_mode: str = "zeros",
) -> InverseWarpResult:
    """Eq. 2, F_inv: `X_src = R X_tgt + t + t_res(p)`, sample the source at `K X_src` (bilinear).

    src_image [B,C,H,W], tgt_depth [B,1,H,W], T_tgt_to_src [B,4,4], K [B,3,3],
    residual [B,3,H,W] (object translation per target pixel, optional), src_depth [B,1,H,W] (optional).
    """
    _check_shape("src_image", src_image, (None, None, None, None))
    _check_finite("src_image", src_image)
    B, _, H, W = src_image.shape
    _check_shape("tgt_depth", tgt_depth, (B, 1, H, W))
    _check_pose("T_tgt_to_src", T_tgt_to_src, B)
    points = transform_points(T_tgt_to_src, backproject(tgt_depth, K))
    if residual is not None:
        _check_shape("residual", residual, (B, 3, H, W))
        if not torch.isfinite(residual).all():
            raise ValueError("residual contains NaN or inf")
        points = points + residual
    pixels, z = project(points, K)
    grid = pixels_to_grid(pixels, H, W)
    image = F.grid_sample(src_image, grid, mode="bilinear", padding_mode=padding_mode, align_corners=True)
    valid = in_image(pixels, H, W) & (z > _Z_MIN)
    result = InverseWarpResult(image=image, valid=valid, pixels=pixels)
    if src_depth is not None:
        _check_shape("src_depth", src_depth, (B, 1, H, W))
        _check_finite("src_depth", src_depth)
        result.computed_depth = z
        result.projected_depth = F.grid_sample(
            src_depth, grid, mode="bilinear", padding_mode="border", align_corners=True
        )
    return result


# ----------------------------------------------------------------------------------------------
# Forward warp (Eq. 1)
# ----------------------------------------------------------------------------------------------


@dataclass
class ForwardWarpResult:
    """Output of `forward_warp`, on the target pixel grid; holes have image 0, depth 0, valid False."""

    image: torch.Tensor  # [B,C,H,W]
    depth: torch.Tensor  # [B,1,H,W] z of the nearest splatted point
    valid: torch.Tensor  # [B,1,H,W] bool: at least one source point landed here


def _subpixel_samples(
    image: torch.Tensor, depth: torch.Tensor, upscale: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """`upscale` x `upscale` samples per pixel at positions `(j + 0.5) / s - 0.5`.

    Returns (pixels [B,2,sH,sW], image [B,C,sH,sW] bilinear, depth [B,1,sH,sW] nearest).
    """
    B, _, H, W = image.shape
    s = upscale
    u = (torch.arange(W * s, device=image.device, dtype=image.dtype) + 0.5) / s - 0.5
    v = (torch.arange(H * s, device=image.device, dtype=image.dtype) + 0.5) / s - 0.5
    u = u.clamp(0, W - 1)
    v = v.clamp(0, H - 1)
    vv, uu = torch.meshgrid(v, u, indexing="ij")
    pixels = torch.stack([uu, vv]).unsqueeze(0).expand(B, 2, H * s, W * s)
    grid = pixels_to_grid(pixels, H, W)
    img = F.grid_sample(image, grid, mode="bilinear", align_corners=True)
    dep = F.grid_sample(depth, grid, mode="nearest", align_corners=True)
    return pixels, img, dep


def _points_from_pixels(pixels: torch.Tensor, depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Back-project arbitrary pixel positions [B,2,h,w] with depth [B,1,h,w] -> points [B,3,h,w]."""
    B, _, h, w = pixels.shape
    ones = torch.ones_like(pixels[:, :1])
    homo = torch.cat([pixels, ones], 1).reshape(B, 3, h * w)
    rays = torch.linalg.inv(K.to(pixels.dtype)) @ homo
    return rays.reshape(B, 3, h, w) * depth


def forward_warp(
    src_image: torch.Tensor,
    src_depth: torch.Tensor,
    T_src_to_tgt: torch.Tensor,
    K: torch.Tensor,
    upscale: int = 1,
) -> ForwardWarpResult:
    """Eq. 1, F_fwd: move every source point into the target camera and splat it with a z-buffer.

    src_image [B,C,H,W], src_depth [B,1,H,W], T_src_to_tgt [B,4,4], K [B,3,3]. Each point lands on
    the nearest target pixel; where several land on one pixel the nearest (largest inverse depth,
    `scatter_reduce` amax) wins. `upscale` = s > 1 splats s x s sub-pixel samples per source pixel to
    close the holes left by magnification. Differentiable in image and depth values (not in position).
    """
    _check_shape("src_image", src_image, (None, None, None, None))
    _check_finite("src_image", src_image)
    B, C, H, W = src_image.shape
    _check_depth("src_depth", src_depth)
    _check_shape("src_depth", src_depth, (B, 1, H, W))
    _check_pose("T_src_to_tgt", T_src_to_tgt, B)
    check_intrinsics(K, B)
    if not isinstance(upscale, int) or upscale < 1:
        raise ValueError(f"upscale must be an integer >= 1, got {upscale!r}")

    if upscale == 1:
        image, depth = src_image, src_depth
        points = backproject(src_depth, K)
    else:
        pixels, image, depth = _subpixel_samples(src_image, src_depth, upscale)
        points = _points_from_pixels(pixels, depth, K)
    tgt_pixels, z = project(transform_points(T_src_to_tgt, points), K)

    u = torch.round(tgt_pixels[:, 0]).long()
    v = torch.round(tgt_pixels[:, 1]).long()
    keep = (u >= 0) & (u < W) & (v >= 0) & (v < H) & (z[:, 0] > _Z_MIN)
    index = (v.clamp(0, H - 1) * W + u.clamp(0, W - 1)).reshape(B, -1)
    inv_z = torch.where(keep, 1.0 / z[:, 0].clamp(min=_Z_MIN), torch.zeros_like(z[:, 0])).reshape(B, -1)

    # z-buffer: the largest inverse depth per target pixel
    zbuf = torch.zeros(B, H * W, dtype=inv_z.dtype, device=inv_z.device)
    zbuf = zbuf.scatter_reduce(1, index, inv_z.detach(), reduce="amax", include_self=True)
    winner = keep.reshape(B, -1) & (inv_z.detach() == zbuf.gather(1, index))

    values = torch.cat([image, z], 1).reshape(B, C + 1, -1)
    weight = winner.to(values.dtype).unsqueeze(1)
    idx = index.unsqueeze(1).expand(B, C + 1, -1)
    total = torch.zeros(B, C + 1, H * W, dtype=values.dtype, device=values.device)
    total = total.scatter_add(2, idx, values * weight)
    count = torch.zeros(B, 1, H * W, dtype=values.dtype, device=values.device)
    count = count.scatter_add(2, index.unsqueeze(1), weight)
    valid = count > 0
    out = total / count.clamp(min=1.0)  # mean over exact ties
    out = out.reshape(B, C + 1, H, W)
    return ForwardWarpResult(image=out[:, :C], depth=out[:, C:], valid=valid.reshape(B, 1, H, W))

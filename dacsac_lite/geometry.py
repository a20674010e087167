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

from dacsac_lite.shapes import Dims, check_shape
from dacsac_lite.valuecheck import check_finite, check_values

_Z_MIN = 1e-3  # points nearer than this to the camera plane are invalid (metres / scene units)


# ----------------------------------------------------------------------------------------------
# Input checks
# ----------------------------------------------------------------------------------------------


def _check_depth(name: str, depth: torch.Tensor, dims: Dims | None = None) -> None:
    """Depth must be [B,1,H,W] (sizes of `dims`), finite and strictly positive (values: when `check_values()`)."""
    check_shape(depth, "B,1,H,W", name, dims)
    check_finite(name, depth)
    if check_values() and (depth <= 0).any():
        raise ValueError(f"{name} must be strictly positive (min {depth.min().item():.3g})")


def check_intrinsics(K: torch.Tensor, batch: int) -> None:
    """K must be [batch,3,3], finite, with non-zero focal lengths (invertible; values: when `check_values()`).

    >>> check_intrinsics(torch.eye(3)[None], batch=1)  # a valid K passes silently
    >>> check_intrinsics(torch.eye(3), batch=1)
    Traceback (most recent call last):
    ...
    ValueError: K must have shape [B=1,3,3], got [3, 3]
    """
    check_shape(K, "B,3,3", "K", {"B": batch})
    if not check_values():
        return
    check_finite("K", K)
    det = torch.linalg.det(K.double())
    if (det.abs() < 1e-12).any():
        raise ValueError("K is singular (zero focal length?)")


def _check_pose(name: str, T: torch.Tensor, dims: Dims) -> None:
    """T must be [B,4,4] (B of `dims`) and finite (values: when `check_values()`)."""
    check_shape(T, "B,4,4", name, dims)
    check_finite(name, T)


# ----------------------------------------------------------------------------------------------
# Poses
# ----------------------------------------------------------------------------------------------


def euler2mat(angles: torch.Tensor) -> torch.Tensor:
    """Rotation `R = Rx(rx) @ Ry(ry) @ Rz(rz)` from Euler angles [B,3] (radians) -> [B,3,3].

    >>> R = euler2mat(torch.tensor([[0.0, 0.0, torch.pi / 2]]))  # a quarter turn about z: x -> y, y -> -x
    >>> R[0].round().int().tolist()
    [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    """
    check_shape(angles, "B,3", "angles")
    rx, ry, rz = angles.unbind(-1)
    one, zero = torch.ones_like(rx), torch.zeros_like(rx)
    cx, sx, cy, sy, cz, sz = rx.cos(), rx.sin(), ry.cos(), ry.sin(), rz.cos(), rz.sin()
    Rx = torch.stack([one, zero, zero, zero, cx, -sx, zero, sx, cx], -1).view(-1, 3, 3)
    Ry = torch.stack([cy, zero, sy, zero, one, zero, -sy, zero, cy], -1).view(-1, 3, 3)
    Rz = torch.stack([cz, -sz, zero, sz, cz, zero, zero, zero, one], -1).view(-1, 3, 3)
    return Rx @ Ry @ Rz


def pose_vec2mat(vec: torch.Tensor) -> torch.Tensor:
    """Pose 6-vector `[tx, ty, tz, rx, ry, rz]` [B,6] -> homogeneous transform [B,4,4] (DESIGN §2).

    >>> T = pose_vec2mat(torch.tensor([[1.0, 2.0, 3.0, 0.0, 0.0, 0.0]]))  # a translation, no rotation
    >>> T[0]
    tensor([[1., 0., 0., 1.],
            [0., 1., 0., 2.],
            [0., 0., 1., 3.],
            [0., 0., 0., 1.]])
    """
    check_shape(vec, "B,6", "vec")
    check_finite("vec", vec)
    T = torch.zeros(vec.shape[0], 4, 4, dtype=vec.dtype, device=vec.device)
    T[:, :3, :3] = euler2mat(vec[:, 3:])
    T[:, :3, 3] = vec[:, :3]
    T[:, 3, 3] = 1.0
    return T


def invert_pose(T: torch.Tensor) -> torch.Tensor:
    """Exact SE(3) inverse `[R^T, -R^T t]` of [B,4,4] transforms.

    >>> T = pose_vec2mat(torch.tensor([[0.5, 0.0, 1.0, 0.0, 0.3, 0.0]]))  # a step forward while turning
    >>> torch.allclose(invert_pose(T) @ T, torch.eye(4), atol=1e-6)
    True
    """
    check_shape(T, "B,4,4", "T")
    R_t = T[:, :3, :3].transpose(1, 2)
    out = torch.zeros_like(T)
    out[:, :3, :3] = R_t
    out[:, :3, 3] = -(R_t @ T[:, :3, 3:]).squeeze(-1)
    out[:, 3, 3] = 1.0
    return out


def transform_points(T: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Apply [B,4,4] rigid transforms to a [B,3,H,W] point map: `R @ X + t`.

    >>> T = pose_vec2mat(torch.tensor([[1.0, 2.0, 3.0, 0.0, 0.0, 0.0]]))
    >>> transform_points(T, torch.tensor([0.0, 0.0, 5.0]).view(1, 3, 1, 1)).flatten()  # (0, 0, 5) + t
    tensor([1., 2., 8.])
    """
    B, _, H, W = points.shape
    X = points.reshape(B, 3, H * W)
    return (T[:, :3, :3] @ X + T[:, :3, 3:]).reshape(B, 3, H, W)


# ----------------------------------------------------------------------------------------------
# Pinhole camera
# ----------------------------------------------------------------------------------------------


def backproject(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Pixels to camera points, `X = D(p) K^-1 [u, v, 1]^T`: depth [B,1,H,W], K [B,3,3] -> [B,3,H,W].

    >>> K = torch.tensor([[[100.0, 0.0, 1.0], [0.0, 100.0, 1.0], [0.0, 0.0, 1.0]]])  # centre at pixel (1, 1)
    >>> X = backproject(torch.full((1, 1, 3, 3), 10.0), K)
    >>> X[0, :, 1, 2]  # pixel u = 2, v = 1 at depth 10: one pixel right of the centre, 10 / 100 m
    tensor([ 0.1000,  0.0000, 10.0000])
    """
    _check_depth("depth", depth)
    check_intrinsics(K, depth.shape[0])
    return depth_to_3d(depth, K.to(depth.dtype), normalize_points=False)


def project(points: torch.Tensor, K: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Camera points [B,3,H,W] -> (pixels [B,2,H,W] as (u, v), z [B,1,H,W]); z is clamped to 1e-3 for the division.

    >>> K = torch.tensor([[[100.0, 0.0, 1.0], [0.0, 100.0, 1.0], [0.0, 0.0, 1.0]]])
    >>> pixels, z = project(backproject(torch.full((1, 1, 3, 3), 10.0), K), K)
    >>> pixels[0, :, 1, 2], z[0, 0, 1, 2]  # back to (u, v) = (2, 1), depth 10
    (tensor([2., 1.]), tensor(10.))
    """
    check_shape(points, "B,3,H,W", "points")
    check_intrinsics(K, points.shape[0])
    B, _, H, W = points.shape
    z = points[:, 2:3]
    xy = points[:, :2] / z.clamp(min=_Z_MIN)
    uv = K[:, :2, :2] @ xy.reshape(B, 2, H * W) + K[:, :2, 2:]
    return uv.reshape(B, 2, H, W), z


def pixels_to_grid(pixels: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Pixel coordinates [B,2,H,W] -> `grid_sample` grid [B,H,W,2] with align_corners=True: 2u/(W-1) - 1.

    >>> pixels = torch.tensor([[[[0.0, 4.0]], [[0.0, 2.0]]]])  # (u, v) = (0, 0) and (4, 2): corners of a 3x5 image
    >>> pixels_to_grid(pixels, height=3, width=5)[0, 0]
    tensor([[-1., -1.],
            [ 1.,  1.]])
    """
    u = 2.0 * pixels[:, 0] / max(width - 1, 1) - 1.0
    v = 2.0 * pixels[:, 1] / max(height - 1, 1) - 1.0
    return torch.stack([u, v], dim=-1)


def in_image(pixels: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """[B,1,H,W] bool: pixel position lies inside the image (between the outer pixel centres, 1e-3 px slack).

    >>> u = torch.tensor([-0.5, 0.0, 4.0, 4.0005])  # on a 3x5 image the centres run from u = 0 to u = 4
    >>> in_image(torch.stack([u, torch.ones(4)]).view(1, 2, 1, 4), height=3, width=5).flatten()
    tensor([False,  True,  True,  True])
    """
    u, v = pixels[:, 0:1], pixels[:, 1:2]
    tol = 1e-3
    return (u >= -tol) & (u <= width - 1 + tol) & (v >= -tol) & (v <= height - 1 + tol)


# ----------------------------------------------------------------------------------------------
# Inverse warp (Eq. 2)
# ----------------------------------------------------------------------------------------------


@dataclass
class InverseWarpResult:
    """Output of `inverse_warp` (all on the target pixel grid) and of `sample_source` (on its points' grid)."""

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

    >>> K = torch.tensor([[[10.0, 0.0, 2.0], [0.0, 10.0, 2.0], [0.0, 0.0, 1.0]]])
    >>> image = torch.arange(25.0).view(1, 1, 5, 5)
    >>> out = inverse_warp(image, torch.ones(1, 1, 5, 5), torch.eye(4)[None], K)  # no motion: the image itself
    >>> torch.allclose(out.image, image) and bool(out.valid.all())
    True
    >>> step = torch.zeros(1, 3, 5, 5)
    >>> step[:, 0] = 0.1  # every point 0.1 to the right at depth 1: one pixel (f = 10)
    >>> inverse_warp(image, torch.ones(1, 1, 5, 5), torch.eye(4)[None], K, residual=step).image[0, 0, 0]
    tensor([1., 2., 3., 4., 0.])
    """
    dims = check_shape(src_image, "B,C,H,W", "src_image")
    check_shape(tgt_depth, "B,1,H,W", "tgt_depth", dims)
    _check_pose("T_tgt_to_src", T_tgt_to_src, dims)
    points = transform_points(T_tgt_to_src, backproject(tgt_depth, K))
    if residual is not None:
        check_shape(residual, "B,3,H,W", "residual", dims)
        check_finite("residual", residual)
        points = points + residual
    return sample_source(src_image, points, K, src_depth, padding_mode)


def sample_source(
    src_image: torch.Tensor,
    points: torch.Tensor,
    K: torch.Tensor,
    src_depth: torch.Tensor | None = None,
    padding_mode: str = "zeros",
) -> InverseWarpResult:
    """Eq. 2's last step: the source image (and depth) sampled at `K X_src`, for any grid of source-camera points.

    src_image [B,C,H,W], points [B,3,h,w] (X_src; h x w need not be the image's size: `inverse_warp` passes its
    target grid, `box_search.search_z` the box pixels of its candidates), K [B,3,3], src_depth [B,1,H,W]
    (optional) -> `InverseWarpResult` on the h x w grid.

    >>> K = torch.tensor([[[10.0, 0.0, 2.0], [0.0, 10.0, 2.0], [0.0, 0.0, 1.0]]])
    >>> image = torch.arange(25.0).view(1, 1, 5, 5)
    >>> points = torch.tensor([[0.1, 1.0], [0.0, 0.0], [1.0, 1.0]]).view(1, 3, 1, 2)  # x 0.1 and 1.0 at depth 1
    >>> out = sample_source(image, points, K)
    >>> out.image.flatten().tolist(), out.valid.flatten().tolist()  # pixel (3, 2); (12, 2) lies outside
    ([13.0, 0.0], [True, False])
    """
    dims = check_shape(src_image, "B,C,H,W", "src_image")
    check_finite("src_image", src_image)
    check_shape(points, "B,3,h,w", "points", dims)
    H, W = src_image.shape[-2:]
    pixels, z = project(points, K)
    grid = pixels_to_grid(pixels, H, W)
    image = F.grid_sample(src_image, grid, mode="bilinear", padding_mode=padding_mode, align_corners=True)
    valid = in_image(pixels, H, W) & (z > _Z_MIN)
    result = InverseWarpResult(image=image, valid=valid, pixels=pixels)
    if src_depth is not None:
        check_shape(src_depth, "B,1,H,W", "src_depth", dims)
        check_finite("src_depth", src_depth)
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


_TRASH = 1024  # slots after the image that dropped samples are summed into, spread so that no one slot is hot
_SPLAT_CHUNK = 2**18  # target pixels splatted at a time on a CPU: the temporaries stay in the cache (measured)


def _subpixel_offsets(upscale: int) -> list[float]:
    """Offsets `(k + 0.5) / s - 0.5`, k = 0..s-1, of the s sub-pixel samples per axis from the pixel centre."""
    return [(k + 0.5) / upscale - 0.5 for k in range(upscale)]


def _lerp_neighbour(padded: torch.Tensor, offset: float, dim: int) -> torch.Tensor:
    """Linear interpolation at `j + offset` (|offset| < 1) along `dim` of a tensor padded by one (replicate) there.

    `padded` has n + 2 entries along `dim`; the result has n: `(1 - |o|) x[j] + |o| x[j +- 1]`, the border
    entry repeated (positions clamped to the image, as `grid_sample` with `align_corners=True` samples them).
    """
    n = padded.shape[dim] - 2
    centre = padded.narrow(dim, 1, n)
    if offset == 0:
        return centre
    return torch.lerp(centre, padded.narrow(dim, 2 if offset > 0 else 0, n), abs(offset))


def _replicate_pad(x: torch.Tensor) -> torch.Tensor:
    """[B,C,H,W] -> [B,C,H+2,W+2], the border rows and columns repeated."""
    rows = torch.cat([x[:, :, :1], x, x[:, :, -1:]], 2)
    return torch.cat([rows[..., :1], rows, rows[..., -1:]], 3)


def _splat_targets(
    depth: torch.Tensor, M: torch.Tensor, c: torch.Tensor, u: torch.Tensor, v: torch.Tensor, trash: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Target pixel and z of one sample per source pixel: `h = D(p) (K R K^-1) [u, v, 1]^T + K t`, z = h_z.

    depth [B,H,W], M = K R K^-1 [B,3,3], c = K t [B,3], sample positions u [1,1,W], v [1,H,1], trash [1,H,W]
    (the slot, at or after H*W, a dropped sample goes to) -> (flat target `round(h_y/z) W + round(h_x/z)`
    [B,H*W] long, or the trash slot where it falls outside the image or z <= 1e-3; z [B,H,W], differentiable
    in depth, M and c). The same point as `project(transform_points(T, backproject(depth, K)), K)`.
    """
    B, H, W = depth.shape
    m, c = M.view(B, 3, 3, 1, 1), c.view(B, 3, 1, 1)
    z = torch.addcmul(c[:, 2], depth, m[:, 2, 0] * u + (m[:, 2, 1] * v + m[:, 2, 2]))
    with torch.no_grad():
        d, zd = depth.detach(), z.detach()
        col = torch.addcmul(c[:, 0], d, m[:, 0, 0] * u + (m[:, 0, 1] * v + m[:, 0, 2])).div_(zd).round_()
        row = torch.addcmul(c[:, 1], d, m[:, 1, 0] * u + (m[:, 1, 1] * v + m[:, 1, 2])).div_(zd).round_()
        keep = (zd > _Z_MIN) & (col.clamp(0, W - 1) == col) & (row.clamp(0, H - 1) == row)  # NaN: not kept
        if H * W + _TRASH > 2**24:  # float32 flat indices are exact below 2^24
            col, row, trash = col.double(), row.double(), trash.double()
        index = torch.where(keep, torch.add(col, row, alpha=W), trash).view(B, H * W).long()
    return index, z


def _splat(
    image: torch.Tensor, depth: torch.Tensor, M: torch.Tensor, c: torch.Tensor, upscale: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """The z-buffer splat of `forward_warp` on a batch: -> (image and z of the winners [B,C+1,H,W], valid [B,1,H,W]).

    One pass per sub-pixel offset computes every sample's target and keeps the nearest z per target pixel
    (`scatter_reduce` amin); a second pass sums image and z of the samples at that z (the winners) and counts
    them. Dropped samples go to `_TRASH` slots after the image instead of being multiplied by 0.
    """
    B, C, H, W = image.shape
    HW, s = H * W, upscale
    offsets = _subpixel_offsets(s)
    cols = torch.arange(W, device=depth.device, dtype=depth.dtype)
    rows = torch.arange(H, device=depth.device, dtype=depth.dtype)
    trash = (HW + torch.arange(HW, device=depth.device) % _TRASH).view(1, H, W)
    zbuf = depth.new_full((B, HW + _TRASH), float("inf"))
    samples = []
    for dv in offsets:
        v = (rows + dv).clamp(0, H - 1).view(1, H, 1)
        for du in offsets:
            index, z = _splat_targets(depth[:, 0], M, c, (cols + du).clamp(0, W - 1).view(1, 1, W), v, trash.to(depth.dtype))
            zbuf.scatter_reduce_(1, index, z.detach().view(B, HW), "amin")
            samples.append((index, z.view(B, 1, HW)))
    total = image.new_zeros(B, C + 1, HW + _TRASH)
    count = image.new_zeros(B, 1, HW + _TRASH)
    ones = count.new_ones(()).expand(B, 1, HW)
    padded = _replicate_pad(image) if s > 1 else None
    for k, (index, z) in enumerate(samples):
        with torch.no_grad():
            won = z.detach()[:, 0] == zbuf.gather(1, index)
            index = torch.where(won, index, trash.view(1, HW)).unsqueeze(1)
        if s == 1:
            values = image
        else:  # the bilinear image at the sample: along rows once per row offset, then along columns
            if k % s == 0:
                rows_at = _lerp_neighbour(padded, offsets[k // s], 2)
            values = _lerp_neighbour(rows_at, offsets[k % s], 3)
        total[:, :C].scatter_add_(2, index.expand(B, C, HW), values.reshape(B, C, HW))
        total[:, C:].scatter_add_(2, index, z)
        count.scatter_add_(2, index, ones)
    count = count[..., :HW]
    out = total[..., :HW] / count.clamp(min=1.0)  # the mean over exact ties
    return out.reshape(B, C + 1, H, W), (count > 0).reshape(B, 1, H, W)


def forward_warp(
    src_image: torch.Tensor,
    src_depth: torch.Tensor,
    T_src_to_tgt: torch.Tensor,
    K: torch.Tensor,
    upscale: int = 1,
) -> ForwardWarpResult:
    """Eq. 1, F_fwd: move every source point into the target camera and splat it with a z-buffer.

    src_image [B,C,H,W], src_depth [B,1,H,W], T_src_to_tgt [B,4,4], K [B,3,3]. Each point lands on
    the nearest target pixel; where several land on one pixel the nearest (smallest z, `scatter_reduce`
    amin) wins, exact ties averaged. `upscale` = s > 1 splats s x s sub-pixel samples per source pixel, at
    `(j + (k + 0.5) / s - 0.5)` clamped to the image, with the bilinear image there and the pixel's own depth,
    to close the holes left by magnification. Differentiable in image and depth values (not in position).
    Computed in float32 at least, outside autocast; on a CPU in chunks of about `_SPLAT_CHUNK` pixels.

    >>> K = torch.tensor([[[10.0, 0.0, 2.0], [0.0, 10.0, 2.0], [0.0, 0.0, 1.0]]])
    >>> image = torch.arange(25.0).view(1, 1, 5, 5)
    >>> T = pose_vec2mat(torch.tensor([[-0.1, 0.0, 0.0, 0.0, 0.0, 0.0]]))  # 0.1 left at depth 1: one pixel (f = 10)
    >>> out = forward_warp(image, torch.ones(1, 1, 5, 5), T, K)
    >>> out.image[0, 0, 0], out.valid[0, 0, 0]  # the last column is a hole: nothing landed there
    (tensor([1., 2., 3., 4., 0.]), tensor([ True,  True,  True,  True, False]))
    """
    dims = check_shape(src_image, "B,C,H,W", "src_image")
    check_finite("src_image", src_image)
    B, C, H, W = src_image.shape
    _check_depth("src_depth", src_depth, dims)
    _check_pose("T_src_to_tgt", T_src_to_tgt, dims)
    check_intrinsics(K, B)
    if not isinstance(upscale, int) or upscale < 1:
        raise ValueError(f"upscale must be an integer >= 1, got {upscale!r}")

    dtype = torch.promote_types(torch.promote_types(src_image.dtype, src_depth.dtype), torch.float32)
    src_image, src_depth = src_image.to(dtype), src_depth.to(dtype)
    with torch.autocast(src_depth.device.type, enabled=False):
        K, T = K.to(dtype), T_src_to_tgt.to(dtype)
        M = K @ T[:, :3, :3] @ torch.linalg.inv_ex(K)[0]  # K R K^-1 [B,3,3]; inv_ex: no error check, no sync
        c = K @ T[:, :3, 3:]  # K t [B,3,1]
    step = B if src_image.is_cuda else max(1, _SPLAT_CHUNK // (H * W))
    parts = [
        _splat(src_image[i : i + step], src_depth[i : i + step], M[i : i + step], c[i : i + step], upscale)
        for i in range(0, B, step)
    ]
    out = torch.cat([o for o, _ in parts]) if len(parts) > 1 else parts[0][0]
    valid = torch.cat([v for _, v in parts]) if len(parts) > 1 else parts[0][1]
    return ForwardWarpResult(image=out[:, :C], depth=out[:, C:], valid=valid)

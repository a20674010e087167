"""The self-supervised losses of the paper's objective (§3.4, Eq. 6), one function per loss.

| key  | loss                                         | source                                          |
|------|----------------------------------------------|-------------------------------------------------|
| `p`  | `photometric_loss` (L_p)                      | supplement Eq. of L_p; SC-SfMLearner; Insta-DM  |
| `g`  | `geometric_loss` (L_g)                        | SC-SfMLearner (Bian et al. 2019)                |
| `s`  | `smoothness_loss` (L_s)                       | CC (Ranjan et al. 2019) / Monodepth2            |
| `h`  | `height_prior_loss` (L_h)                     | Struct2Depth (Casser et al. 2019)               |
| `mr` | `motion_regularization_loss` (L_mr)           | §3.3, Eq. 5 (CSAC, `dacsac_lite.csac`)          |
| `ms` | `motion_smoothness_loss` (L_ms)               | Eq. 7 (the paper's reparametrised smoothness)   |
| `mp` | `motion_sparsity_loss` (L_mp)                 | Li et al. 2020                                  |
| `mc` | `motion_consistency_loss` (L_mc)              | Gordon et al. 2019 (also Li et al. 2020)        |
| `rp` | `road_plane_loss` (L_rp, a departure)         | camera-height scale, e.g. Wagstaff & Kelly 2021 |

Every sum of the paper's formulas is taken per pixel (a mean over the pixels that count), as §4.1 says the
weights were tuned on "per-pixel" losses. Masks are bool tensors `[B,1,H,W]`; a mask with no pixel gives a
loss of 0 that is still attached to the inputs (so `backward()` works on an empty batch).

Image gradients are forward differences `x[..., 1:] - x[..., :-1]` (Monodepth2's smoothness). kornia's
`spatial_gradient` is a central (Sobel or `diff`) stencil, a different operator, so it is not used here.
SSIM (`ssim`) is `kornia.metrics.ssim`'s map, computed with one depthwise convolution of its five moments
instead of kornia's separable filtering of each, which is about 2 x slower on the CPU when the images need a
gradient (`ssim`'s docstring).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from kornia.filters import gaussian_blur2d

from dacsac_lite.csac import EPS as CSAC_EPS
from dacsac_lite.csac import CSACResult, box_pixels, csac_loss, magnitude
from dacsac_lite.csac_kernels import box_mean, otsu_foreground
from dacsac_lite.data.boxes import boxes_to_mask
from dacsac_lite.geometry import check_intrinsics, pixels_to_grid
from dacsac_lite.shapes import Dims, check_shape
from dacsac_lite.valuecheck import check_finite, check_values

PAPER_GAMMAS = (0.3, 1.5)  # supplement: {gamma1, gamma2} = {0.3, 1.5} "based on cross-validation"
SC_SFM_GAMMAS = (0.15, 0.425)  # SC-SfMLearner's 0.15 * L1 + 0.85 * (1 - SSIM) / 2 in this function's form
SSIM_WINDOW = 3  # SC-SfMLearner / Monodepth2 use a 3x3 window
INCONSISTENCY_THRESHOLD = 0.1  # Insta-DM masks pixels with D_diff > 0.1 out of its motion consistency loss
MS_NORMS = ("l2", "l1")  # L_ms: Eq. 7 squares the weighted gradient; "l1" is a departure (loss.ms_norm)
TAU = 0.1  # Eq. 7 (label eq_8 in the LaTeX source): "we set tau = 0.1"
SUPPLEMENT_TAUS = (1.0, 0.5, 0.1, 0.05)  # supplement Table "different tau"
EPS = 1e-7  # mean normalisation of disparity / depth (Monodepth2's 1e-7)
CYCLE_EPS = 1e-24  # Gordon et al.'s floor of the cycle-consistency denominators


# ----------------------------------------------------------------------------------------------
# Input checks and shared helpers
# ----------------------------------------------------------------------------------------------


def _check(name: str, x: torch.Tensor, shape: str, dims: Dims | None = None) -> Dims:
    """x must have `shape` (`check_shape`, with the sizes of `dims`) and, a float tensor, be finite -> the bound dims.

    The value check runs when `check_values()`.
    """
    dims = check_shape(x, shape, name, dims)
    if x.is_floating_point():
        check_finite(name, x)
    return dims


def masked_mean(x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Mean of x [B,C,H,W] over the pixels where mask [B,1,H,W] is true (all pixels if None) -> scalar.

    An empty mask gives 0, still attached to `x`.

    >>> x = torch.tensor([[[[1.0, 2.0], [3.0, 4.0]]]])
    >>> masked_mean(x, torch.tensor([[[[True, False], [True, False]]]]))  # the first column: (1 + 3) / 2
    tensor(2.)
    >>> masked_mean(x, torch.zeros(1, 1, 2, 2, dtype=torch.bool))  # no pixel: 0
    tensor(0.)
    """
    if mask is None:
        return x.mean()
    _check("mask", mask, "B,1,H,W", check_shape(x, "B,C,H,W", "x"))
    m = mask.to(x.dtype).expand_as(x)
    return (x * m).sum() / m.sum().clamp(min=1.0)


def gradient_x(x: torch.Tensor) -> torch.Tensor:
    """Forward difference along columns: [B,C,H,W] -> [B,C,H,W-1], `x(u+1, v) - x(u, v)`.

    >>> gradient_x(torch.tensor([[[[1.0, 2.0, 4.0], [0.0, 0.0, 3.0]]]]))
    tensor([[[[1., 2.],
              [0., 3.]]]])
    """
    return x[..., :, 1:] - x[..., :, :-1]


def gradient_y(x: torch.Tensor) -> torch.Tensor:
    """Forward difference along rows: [B,C,H,W] -> [B,C,H-1,W], `x(u, v+1) - x(u, v)`.

    >>> gradient_y(torch.tensor([[[[1.0, 2.0, 4.0], [0.0, 0.0, 3.0]]]]))
    tensor([[[[-1., -2., -1.]]]])
    """
    return x[..., 1:, :] - x[..., :-1, :]


def mean_normalize(x: torch.Tensor) -> torch.Tensor:
    """Divide each image of x [B,1,H,W] by its spatial mean (Monodepth2's scale-free disparity) -> [B,1,H,W].

    >>> mean_normalize(torch.tensor([[[[1.0, 3.0]]]]))  # mean 2
    tensor([[[[0.5000, 1.5000]]]])
    """
    return x / (x.mean(dim=(2, 3), keepdim=True) + EPS)


# ----------------------------------------------------------------------------------------------
# L_p: photometric loss, and its masks
# ----------------------------------------------------------------------------------------------


def ssim(x: torch.Tensor, y: torch.Tensor, window: int = SSIM_WINDOW) -> torch.Tensor:
    """Per-pixel SSIM of x, y [B,C,H,W] -> [B,C,H,W]: `kornia.metrics.ssim(x, y, window)`'s map, to round-off.

    A sampled Gaussian window of sigma 1.5 with `window` (odd) taps per axis, reflection padding,
    C1 = 0.01^2, C2 = 0.03^2 and kornia's 1e-12 in the denominator. x and y are padded once (the moments of
    the padded images are the padded moments: 2C channels to pad, not 5C), and the five local moments (means
    of x, y, x^2, y^2, xy) are blurred by one depthwise convolution with the 2-D window (outside autocast),
    where kornia filters each moment separably (two convolutions and two paddings each): kornia is 1.6-2.0 x
    slower forward + backward at [16,3,64,208] on one CPU thread, 2.1-2.7 x at [16,3,256,832]
    (`benchmarks/bench_losses.py`, over several runs on a machine whose speed swings).

    >>> image = torch.rand(1, 3, 8, 8, generator=torch.Generator().manual_seed(0))
    >>> float(ssim(image, image).min()) > 0.9999  # identical images
    True
    """
    dims = _check("x", x, "B,C,H,W")
    _check("y", y, "B,C,H,W", dims)
    if not (isinstance(window, int) and window >= 3 and window % 2 == 1):
        raise ValueError(f"window must be an odd int >= 3, got {window!r}")
    r = window // 2
    taps = torch.arange(window, dtype=x.dtype, device=x.device) - r
    w = torch.exp(-(taps**2) / (2 * 1.5**2))
    w = w / w.sum()
    x, y = F.pad(torch.cat([x, y], dim=1), (r, r, r, r), mode="reflect").chunk(2, dim=1)  # [B,C,H+2r,W+2r] each
    moments = torch.cat([x, y, x * x, y * y, x * y], dim=1)  # [B,5C,H+2r,W+2r]: the moments of the padded images
    kernel = (w[:, None] * w[None, :]).expand(moments.shape[1], 1, window, window)
    with torch.autocast(x.device.type, enabled=False):  # variances are differences of moments: never in bf16
        blurred = F.conv2d(moments, kernel.to(moments.dtype), groups=moments.shape[1])
    mu_x, mu_y, xx, yy, xy = blurred.chunk(5, dim=1)
    c1, c2 = 0.01**2, 0.03**2
    mu_xy, mu_xx, mu_yy = mu_x * mu_y, mu_x * mu_x, mu_y * mu_y
    num = (2 * mu_xy + c1) * (2 * (xy - mu_xy) + c2)
    den = (mu_xx + mu_yy + c1) * ((xx - mu_xx) + (yy - mu_yy) + c2)
    return num / (den + 1e-12)


def photometric_error(
    target: torch.Tensor, warped: torch.Tensor, gammas: tuple[float, float] = PAPER_GAMMAS, window: int = SSIM_WINDOW
) -> torch.Tensor:
    """Supplement Eq. of L_p, per pixel: `gamma1 |I - I_hat|_1 + gamma2 (1 - SSIM(I, I_hat))` -> [B,1,H,W].

    target, warped [B,3,H,W] in [0,1]. Both terms are averaged over the colour channels (as SC-SfMLearner
    and Monodepth2 do). SSIM is `ssim` (kornia.metrics.ssim's map) with a 3x3 window: kornia samples a Gaussian of
    sigma 1.5 on the 3x3 taps (per-axis weights 0.31, 0.38, 0.31), close to SC-SfMLearner's 3x3 box
    (1/3 each), with reflection padding like theirs; C1 = 0.01^2, C2 = 0.03^2.
    Paper gammas (0.3, 1.5) by default; `SC_SFM_GAMMAS` = (0.15, 0.425) gives SC-SfMLearner's
    `0.15 L1 + 0.85 (1 - SSIM) / 2`. `window`: SSIM's (odd) window size; `gammas[1] = 0` skips SSIM.

    >>> image = torch.rand(1, 3, 8, 8, generator=torch.Generator().manual_seed(0))
    >>> float(photometric_error(image, image).abs().max())  # a perfect warp costs nothing
    0.0
    >>> brighter = (image + 0.1).clamp(max=1.0)
    >>> photometric_error(image, brighter, gammas=(1.0, 0.0)).mean().item() < 0.1  # L1 alone: at most 0.1
    True
    """
    dims = _check("target", target, "B,3,H,W")
    _check("warped", warped, "B,3,H,W", dims)
    gamma1, gamma2 = gammas
    error = gamma1 * (target - warped).abs().mean(dim=1, keepdim=True)
    if gamma2 > 0:
        error = error + gamma2 * (1.0 - ssim(target, warped, window)).mean(dim=1, keepdim=True)
    return error


def geometric_inconsistency(computed_depth: torch.Tensor, projected_depth: torch.Tensor) -> torch.Tensor:
    """SC-SfMLearner's D_diff: `|D_computed - D_projected| / (D_computed + D_projected)` in [0,1] -> [B,1,H,W].

    computed_depth: z of the target points moved into the source camera; projected_depth: the source depth
    sampled where they land (both from `geometry.inverse_warp(..., src_depth=...)`). Clamped to [0, 1] as
    SC-SfMLearner does (points behind the camera, z <= 0, give 1 where the sum is positive).

    >>> geometric_inconsistency(torch.tensor([[[[3.0, 2.0]]]]), torch.tensor([[[[1.0, 2.0]]]]))
    tensor([[[[0.5000, 0.0000]]]])
    """
    dims = _check("computed_depth", computed_depth, "B,1,H,W")
    _check("projected_depth", projected_depth, "B,1,H,W", dims)
    total = (computed_depth + projected_depth).clamp(min=EPS)
    return ((computed_depth - projected_depth).abs() / total).clamp(0.0, 1.0)


def inconsistency_mask(inconsistency: torch.Tensor, threshold: float = INCONSISTENCY_THRESHOLD) -> torch.Tensor:
    """Geometric inconsistency map as a mask (Insta-DM): True where D_diff < threshold -> bool [B,1,H,W].

    Pixels whose two depths disagree are occluded or disoccluded between the frames (or wrongly moved);
    they are masked out of L_p. Insta-DM uses this rule with threshold 0.1 for its motion consistency loss.

    >>> inconsistency_mask(torch.tensor([[[[0.0, 0.05, 0.1, 0.5]]]]))  # D_diff >= 0.1 is masked out
    tensor([[[[ True,  True, False, False]]]])
    """
    _check("inconsistency", inconsistency, "B,1,H,W")
    return inconsistency < threshold


def auto_mask(
    target: torch.Tensor, source: torch.Tensor, warped: torch.Tensor, gammas: tuple[float, float] = PAPER_GAMMAS,
    window: int = SSIM_WINDOW,
) -> torch.Tensor:
    """Monodepth2's auto-mask: True where the warped source fits the target better than the unwarped one.

    target, source, warped [B,3,H,W] -> bool [B,1,H,W]. Pixels where the unwarped source already fits at
    least as well (static scenes, objects moving with the camera, textureless regions) are False. Both
    errors are `photometric_error` with `gammas` and SSIM's `window`, the settings of the L_p it masks.

    >>> target = torch.rand(1, 3, 4, 4, generator=torch.Generator().manual_seed(0))
    >>> bool(auto_mask(target, target, target).any())  # a static scene: the unwarped source fits as well
    False
    >>> bool(auto_mask(target, target.flip(-1), target).all())  # a moved source that the warp undoes
    True
    """
    _check("source", source, "B,3,H,W", check_shape(target, "B,3,H,W", "target"))
    return photometric_error(target, warped, gammas, window) < photometric_error(target, source, gammas, window)


def min_reprojection_mask(error: torch.Tensor, valid: torch.Tensor, targets: list[int]) -> torch.Tensor:
    """Monodepth2's per-pixel minimum reprojection as a mask: True where a pair's error is the least of the
    valid errors of the pairs that share its target (the first such pair on a tie).

    error [P*B,1,H,W] (`photometric_error`), valid [P*B,1,H,W] bool, both pair-major; targets: the target
    frame of each of the P pairs. A pixel is False in every pair where no pair of its target is valid.
    The masked mean of L_p then averages, over the target pixels, the best source's error: a pixel that one
    source does not see (out of view, occluded) is scored by the other.

    >>> error = torch.tensor([0.2, 0.1, 0.3]).view(3, 1, 1, 1)  # pairs (0, 1), (2, 1), (1, 0); B = 1
    >>> min_reprojection_mask(error, torch.ones(3, 1, 1, 1, dtype=torch.bool), [1, 1, 0]).flatten().tolist()
    [False, True, True]
    """
    dims = _check("error", error, "N,1,H,W")
    _check("valid", valid, "N,1,H,W", dims)
    P = len(targets)
    if P == 0 or dims["N"] % P:
        raise ValueError(f"error has {dims['N']} images, not a multiple of the {P} pairs in targets")
    e = torch.where(valid, error.detach(), torch.full_like(error, float("inf"))).view(P, -1, *error.shape[1:])
    keep = torch.zeros_like(valid).view(P, *e.shape[1:])
    for t in set(targets):
        idx = torch.tensor([i for i, x in enumerate(targets) if x == t])
        best = e[idx].argmin(0)  # [B,1,H,W]
        for j, i in enumerate(idx.tolist()):
            keep[i] = best == j
    return keep.view_as(valid) & valid


def photometric_loss(
    target: torch.Tensor,
    warped: torch.Tensor,
    mask: torch.Tensor | None = None,
    inconsistency: torch.Tensor | None = None,
    threshold: float | None = INCONSISTENCY_THRESHOLD,
    gammas: tuple[float, float] = PAPER_GAMMAS,
    window: int = SSIM_WINDOW,
) -> torch.Tensor:
    """L_p (supplement Eq. of L_p): mean of `photometric_error` over the valid, geometrically consistent pixels.

    target, warped [B,3,H,W]; mask [B,1,H,W] bool (validity of the warp; add `auto_mask` here if wanted);
    inconsistency [B,1,H,W] (`geometric_inconsistency`, optional). With a `threshold` the pixels with
    D_diff >= threshold are masked out (Insta-DM's geometric inconsistency map); with `threshold=None` every
    pixel is weighted by `1 - D_diff` instead (SC-SfMLearner's weight mask). The map is detached: it
    decides which pixels count, it is not itself minimised (L_g does that).
    -> scalar.

    >>> target, warped = torch.zeros(1, 3, 2, 2), torch.zeros(1, 3, 2, 2)
    >>> warped[..., 0, :] = 0.4  # the top row is 0.4 off
    >>> photometric_loss(target, warped, gammas=(1.0, 0.0))  # L1 only: (2 x 0.4 + 2 x 0) / 4
    tensor(0.2000)
    >>> inconsistency = torch.tensor([[[[0.5, 0.5], [0.0, 0.0]]]])
    >>> photometric_loss(target, warped, inconsistency=inconsistency, gammas=(1.0, 0.0))  # the top row masked out
    tensor(0.)
    >>> photometric_loss(target, warped, inconsistency=inconsistency, threshold=None, gammas=(1.0, 0.0))  # x (1 - 0.5)
    tensor(0.1000)
    """
    error = photometric_error(target, warped, gammas, window)
    if mask is None:
        mask = torch.ones_like(error, dtype=torch.bool)
    if inconsistency is not None:
        _check("inconsistency", inconsistency, "B,1,H,W", check_shape(target, "B,3,H,W", "target"))
        if threshold is None:
            error = error * (1.0 - inconsistency.detach())
        else:
            mask = mask & inconsistency_mask(inconsistency.detach(), threshold)
    return masked_mean(error, mask)


# ----------------------------------------------------------------------------------------------
# L_g, L_s, L_h: depth terms
# ----------------------------------------------------------------------------------------------


def geometric_loss(
    computed_depth: torch.Tensor, projected_depth: torch.Tensor, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """L_g (SC-SfMLearner's geometry consistency loss): mean of D_diff over the valid pixels -> scalar.

    >>> geometric_loss(torch.tensor([[[[3.0, 2.0]]]]), torch.tensor([[[[1.0, 2.0]]]]))  # D_diff 0.5 and 0
    tensor(0.2500)
    """
    return masked_mean(geometric_inconsistency(computed_depth, projected_depth), mask)


def smoothness_loss(disparity: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """L_s (CC / Monodepth2): edge-aware smoothness of mean-normalised disparity -> scalar.

    disparity [B,1,H,W] (inverse depth), image [B,3,H,W]:
    `mean |d_x d*| exp(-mean_c |d_x I|) + mean |d_y d*| exp(-mean_c |d_y I|)`, `d* = d / mean(d)`.

    >>> disparity = torch.ones(1, 1, 4, 4)
    >>> disparity[..., 2:] = 2.0  # a step: d* = 2/3, then 4/3
    >>> round(float(smoothness_loss(disparity, torch.zeros(1, 3, 4, 4))), 4)  # 4 rows x 2/3 over 12 differences
    0.2222
    >>> edge = torch.zeros(1, 3, 4, 4)
    >>> edge[..., 2:] = 1.0  # an image edge at the step: its weight is exp(-1)
    >>> round(float(smoothness_loss(disparity, edge)), 4)
    0.0818
    """
    dims = _check("disparity", disparity, "B,1,H,W")
    _check("image", image, "B,3,H,W", dims)
    d = mean_normalize(disparity)
    wx = torch.exp(-gradient_x(image).abs().mean(dim=1, keepdim=True))
    wy = torch.exp(-gradient_y(image).abs().mean(dim=1, keepdim=True))
    return (gradient_x(d).abs() * wx).mean() + (gradient_y(d).abs() * wy).mean()


def height_prior_loss(
    depth: torch.Tensor, boxes: list[torch.Tensor], K: torch.Tensor, height_prior: torch.Tensor | float,
    foreground: bool = False,
) -> torch.Tensor:
    """L_h (Struct2Depth's object size constraint) with box heights -> scalar.

    depth [B,1,H,W]; boxes: list of B tensors [N,4] (x1, y1, x2, y2) in pixels of `depth`; K [B,3,3];
    height_prior: the object height H_obj in depth units (a float, or a tensor, e.g. a learnable parameter:
    Struct2Depth and Insta-DM learn it). For each box, with `h = y2 - y1` its height in pixels,
    `D_approx = f_y H_obj / h` is the depth at which an object of height H_obj spans h rows; the loss is
    `|D_box - D_approx| / D_mean`, D_box the mean depth of the box's pixels (clipped to the image) and
    D_mean the image's mean depth, detached as in Insta-DM (so the loss cannot shrink by pushing the
    sky away), averaged over all boxes of the batch. Boxes with no pixel in the image are skipped; no box
    gives 0 (attached to `depth`). `foreground` (a departure, `loss.height_depth` "foreground"): D_box the
    mean depth of the box's Otsu foreground (the nearer pixels, Algorithm 1's FgMask; chosen without
    gradient) instead of every box pixel: Struct2Depth averages over the object's mask, and a box whose car
    does not fill it also holds road and facade, which put the box mean behind the car.

    >>> K = torch.tensor([[[100.0, 0.0, 10.0], [0.0, 100.0, 10.0], [0.0, 0.0, 1.0]]])
    >>> box = [torch.tensor([[5.0, 5.0, 15.0, 15.0]])]  # 10 rows: a 1.5 high object is at f_y 1.5 / 10 = 15
    >>> height_prior_loss(torch.full((1, 1, 20, 20), 10.0), box, K, height_prior=1.5)  # |10 - 15| / 10
    tensor(0.5000)
    >>> car = torch.full((1, 1, 20, 20), 20.0); car[..., 5:15, 5:10] = 15.0  # the car fills half its box, at 15
    >>> height_prior_loss(car, box, K, 1.5), height_prior_loss(car, box, K, 1.5, foreground=True)  # |17.5 - 15| / 19.375
    (tensor(0.1290), tensor(0.))
    """
    _check("depth", depth, "B,1,H,W")
    B, _, H, W = depth.shape
    check_intrinsics(K, B)
    if check_values() and not (depth.detach().mean(dim=(1, 2, 3)) > 0).all():
        raise ValueError("depth: every image needs a positive mean depth (L_h divides by it)")
    if not isinstance(boxes, (list, tuple)) or len(boxes) != B:
        raise ValueError(f"boxes must be a list of {B} tensors [N,4] (one per image)")
    height_prior = torch.as_tensor(height_prior, dtype=depth.dtype, device=depth.device)
    if height_prior.numel() != 1 or check_values() and not (torch.isfinite(height_prior) and height_prior > 0):
        raise ValueError(f"height_prior must be one positive finite number, got {height_prior}")
    px = box_pixels(boxes, H, W, depth.device)
    if len(px.count) == 0:
        return depth.sum() * 0.0
    values = depth.reshape(-1)[px.pixel]
    weight = otsu_foreground(values, px).to(depth.dtype) if foreground else torch.ones_like(values)
    d_box = box_mean(values, weight, px.box, len(px.count))
    image, index = px.box_index[:, 0], px.box_index[:, 1]
    flat = torch.cat([bx.to(depth.device, depth.dtype).reshape(-1, 4) for bx in boxes])
    first = torch.tensor([0] + [len(bx.reshape(-1, 4)) for bx in boxes], device=depth.device).cumsum(0)
    row = flat[first[image] + index]
    h_box = row[:, 3] - row[:, 1]
    d_approx = K[image, 1, 1].to(depth.dtype) * height_prior.reshape(()) / h_box
    d_mean = depth.mean(dim=(1, 2, 3)).detach()[image]
    loss = ((d_box - d_approx).abs() / d_mean).mean()
    # unchecked (inside the training step), a non-positive prior or mean depth gives NaN, which the trainer sees
    return torch.where((height_prior > 0) & (d_mean > 0).all(), loss, torch.nan)


ROAD_BAND = (0.8, 0.25, 0.75)  # L_rp's band: rows from 0.8 H down, columns 0.25 W to 0.75 W (the road ahead)


def road_plane_depth(K: torch.Tensor, height: int, width: int, camera_height: float) -> torch.Tensor:
    """Depth of a flat road `camera_height` below a level camera: `f_y h / (v - c_y)` -> [B,1,H,W] (inf at and
    above the horizon row c_y). K [B,3,3] in pixels of the H x W image.

    >>> K = torch.tensor([[[100.0, 0.0, 10.0], [0.0, 100.0, 5.0], [0.0, 0.0, 1.0]]])
    >>> road_plane_depth(K, 10, 4, 1.5)[0, 0, 8:, 0]  # rows 8, 9: 150 / 3, 150 / 4
    tensor([50.0000, 37.5000])
    """
    check_intrinsics(K, K.shape[0])
    v = torch.arange(height, dtype=K.dtype, device=K.device).view(1, 1, height, 1)
    below = v - K[:, 1, 2].view(-1, 1, 1, 1)
    plane = K[:, 1, 1].view(-1, 1, 1, 1) * camera_height / below.clamp_min(1e-6)
    return torch.where(below > 0, plane, torch.full_like(plane, math.inf)).expand(-1, 1, height, width)


def road_plane_loss(depth: torch.Tensor, K: torch.Tensor, boxes: list[torch.Tensor], camera_height: float) -> torch.Tensor:
    """L_rp (a departure): the road ahead at the depth of a flat road `camera_height` below the camera -> scalar.

    depth [B,1,H,W] (> 0); K [B,3,3]; boxes: list of B tensors [N,4] (pixels of `depth`). The mean over the
    pixels of `ROAD_BAND` that lie below the horizon and outside every box of `|log D - log D_road|`,
    D_road = `road_plane_depth`. A monocular network's depth has no scale of its own; this term gives it the
    metres of the known camera height (the synthetic camera and KITTI's: 1.65 m), where L_h's height prior is
    otherwise learned in whatever scale the depth and camera motion settle on (checkpoint README, session 37).
    No band pixel: 0, attached to `depth`.

    >>> K = torch.tensor([[[100.0, 0.0, 10.0], [0.0, 100.0, 5.0], [0.0, 0.0, 1.0]]])
    >>> road = road_plane_depth(K, 10, 4, 1.5).clamp_max(80.0)  # the sky above the horizon at 80
    >>> road_plane_loss(road, K, [torch.zeros(0, 4)], 1.5), road_plane_loss(2 * road, K, [torch.zeros(0, 4)], 1.5)
    (tensor(0.), tensor(0.6931))
    """
    _check("depth", depth, "B,1,H,W")
    B, _, H, W = depth.shape
    if not isinstance(boxes, (list, tuple)) or len(boxes) != B:
        raise ValueError(f"boxes must be a list of {B} tensors [N,4] (one per image)")
    if not (math.isfinite(camera_height) and camera_height > 0):
        raise ValueError(f"camera_height must be a positive finite number (metres), got {camera_height}")
    road = road_plane_depth(K.to(depth.dtype), H, W, camera_height)
    top, left, right = ROAD_BAND
    band = torch.zeros(1, 1, H, W, dtype=torch.bool, device=depth.device)
    band[..., math.ceil(top * H):, int(left * W):int(right * W)] = True
    mask = band & torch.isfinite(road) & ~boxes_to_mask(list(boxes), H, W).to(depth.device)
    error = torch.where(mask, (depth.clamp_min(1e-6).log() - road.log()).abs(), 0.0)  # inf above the horizon
    return masked_mean(error, mask)


# ----------------------------------------------------------------------------------------------
# L_mr, L_ms, L_mp, L_mc: motion terms
# ----------------------------------------------------------------------------------------------


def motion_regularization_loss(
    residual: torch.Tensor, depth: torch.Tensor, boxes: list[torch.Tensor], attract: float = 0.0,
    fg_weight: torch.Tensor | None = None, **csac_options
) -> torch.Tensor:
    """L_mr (§3.3, Eq. 5): CSAC on the residual field [B,3,H,W] in the boxes, with depth [B,1,H,W] -> scalar.

    `csac_options` go to `dacsac_lite.csac.csac_loss` (alpha, beta, num_hypotheses, generator, ...).
    `attract` > 0 (a departure, `loss.csac_attract`): plus `attract` times `attraction_loss`, which pulls each
    box's foreground to its refined vector (Eq. 5's sigmoid passes no gradient far from the refined magnitude).
    `fg_weight` [B,1,H,W] (a departure, `loss.mr_gate`): Eq. 5's foreground term per pixel times it (`csac_loss`).

    >>> depth = torch.full((1, 1, 4, 4), 10.0)
    >>> depth[..., 1:3, 1:3] = 2.0  # a near object in the middle of the box
    >>> field = torch.zeros(1, 3, 4, 4)
    >>> field[:, 2, 1:3, 1:3] = 1.0  # it moves, the background does not
    >>> loss = motion_regularization_loss(field, depth, [torch.tensor([[0.0, 0.0, 4.0, 4.0]])], num_hypotheses=None)
    >>> round(float(loss), 4)  # every pixel at its set's refined motion: the floor 1 - sigmoid(30 x 0.2) each
    0.0025
    """
    result = csac_loss(residual, depth, boxes, fg_weight=fg_weight, **csac_options)
    if attract <= 0:
        return result.loss
    return result.loss + attract * attraction_loss(residual, result, boxes, csac_options.get("eps", CSAC_EPS))


def attraction_loss(residual: torch.Tensor, result: CSACResult, boxes: list[torch.Tensor], eps: float = CSAC_EPS) -> torch.Tensor:
    """Mean over the boxes' Otsu-foreground pixels of `min(2, |v_q - v_f|_1 / |v_f|)`, weighted by the inlier score.

    residual [B,3,H,W] (differentiable), `result` the `csac_loss` of it in `boxes` (v_f = its refined fg vector
    per box, detached; inlier scores clamped to at least 0.05, so an outlier of the car is still pulled in).
    A departure: one vector per object, the rigid-body assumption of §3.3 made a loss that does not saturate.

    >>> depth = torch.full((1, 1, 4, 4), 10.0)
    >>> depth[..., 1:3, 1:3] = 2.0  # the Otsu foreground: 4 pixels
    >>> field = torch.zeros(1, 3, 4, 4)
    >>> field[:, 2, 1:3, 1:3] = 1.0
    >>> field[:, 2, 1, 1] = 0.5  # one of them half as fast: an outlier, weight 0.05
    >>> boxes = [torch.tensor([[0.0, 0.0, 4.0, 4.0]])]
    >>> result = csac_loss(field, depth, boxes, num_hypotheses=None)  # refined fg vector (0, 0, 1)
    >>> round(float(attraction_loss(field, result, boxes)), 4)  # 0.05 x 0.5 / (3 + 0.05)
    0.0082
    """
    B, _, H, W = residual.shape
    px = box_pixels(boxes, H, W, residual.device)
    if len(px.count) == 0:
        return residual.sum() * 0.0
    v = residual.permute(0, 2, 3, 1).reshape(-1, 3)[px.pixel]
    weight = result.inlier_map.detach().reshape(-1)[px.pixel].clamp(min=0.05) * result.fg_mask.reshape(-1)[px.pixel]
    target = result.fg_motion[px.box]
    distance = (v - target).abs().sum(1) / magnitude(target).clamp_min(eps)
    return (weight * distance.clamp(max=2.0)).sum() / weight.sum().clamp_min(1.0)


def motion_edge_weights(depth: torch.Tensor, tau: float = TAU) -> tuple[torch.Tensor, torch.Tensor]:
    """Eq. 7's reparametrised edge weights `exp(-|grad D*| / tau)`, D* = D / mean(D) -> ([B,1,H,W-1], [B,1,H-1,W]).

    >>> wx, wy = motion_edge_weights(torch.tensor([[[[1.0, 1.0, 1.0, 2.0]]]]), tau=1.0)  # D* = 0.8, 0.8, 0.8, 1.6
    >>> wx  # exp(-0.8) across the depth edge
    tensor([[[[1.0000, 1.0000, 0.4493]]]])
    """
    _check("depth", depth, "B,1,H,W")
    if not tau > 0:
        raise ValueError(f"tau must be positive, got {tau}")
    d = mean_normalize(depth)
    return torch.exp(-gradient_x(d).abs() / tau), torch.exp(-gradient_y(d).abs() / tau)


def motion_smoothness_loss(residual: torch.Tensor, depth: torch.Tensor, tau: float = TAU, norm: str = "l2") -> torch.Tensor:
    """L_ms (Eq. 7): `sum (grad T_res * exp(-grad D / tau))^2` per pixel -> scalar.

    residual [B,3,H,W], depth [B,1,H,W] (mean-normalised here, then |forward difference|). For each axis
    the squared weighted gradient is summed over the 3 translation components and averaged over pixels;
    the x and y terms are added. The depth is detached: the edge weights guide the motion field, L_ms does
    not train depth. `norm` "l1" (a departure, `loss.ms_norm`): the absolute instead of the squared weighted
    gradient (an edge-aware total variation, whose minimisers are piecewise constant: one vector per object);
    "l2" is Eq. 7.

    >>> residual = torch.zeros(1, 3, 2, 4)
    >>> residual[:, 0, :, 2:] = 1.0  # a step of 1 in x between columns 1 and 2
    >>> round(float(motion_smoothness_loss(residual, torch.ones(1, 1, 2, 4))), 4)  # flat depth: 2 of 6 differences
    0.3333
    >>> depth = torch.ones(1, 1, 2, 4)
    >>> depth[..., 2:] = 2.0  # a depth edge at the step: weight exp(-(2/3) / 0.1)
    >>> float(motion_smoothness_loss(residual, depth)) < 1e-6
    True
    """
    dims = _check("residual", residual, "B,3,H,W")
    _check("depth", depth, "B,1,H,W", dims)
    if norm not in MS_NORMS:
        raise ValueError(f"norm must be one of {MS_NORMS}, got {norm!r}")
    wx, wy = motion_edge_weights(depth.detach(), tau)
    gx, gy = gradient_x(residual) * wx, gradient_y(residual) * wy
    if norm == "l1":
        return gx.abs().sum(dim=1).mean() + gy.abs().sum(dim=1).mean()
    return gx.square().sum(dim=1).mean() + gy.square().sum(dim=1).mean()


def blur(image: torch.Tensor, sigma: float) -> torch.Tensor:
    """Gaussian blur of [B,C,H,W] with standard deviation `sigma` pixels (kernel +-3 sigma, reflected borders).

    >>> impulse = torch.zeros(1, 1, 9, 9)
    >>> impulse[..., 4, 4] = 1.0
    >>> out = blur(impulse, sigma=1.0)
    >>> round(float(out.sum()), 4), round(float(out[0, 0, 4, 4]), 4)  # the mass kept; the peak about 1 / (2 pi)
    (1.0, 0.1592)
    """
    size = 2 * math.ceil(3 * sigma) + 1
    return gaussian_blur2d(image, (size, size), (sigma, sigma), border_type="reflect")


def sample_at(image: torch.Tensor, pixels: torch.Tensor) -> torch.Tensor:
    """Bilinear samples of image [B,C,H,W] at pixel positions [B,2,H',W'] (u, v) -> [B,C,H',W'], 0 outside.

    >>> image = torch.arange(6.0).view(1, 1, 2, 3)  # rows [0, 1, 2] and [3, 4, 5]
    >>> sample_at(image, torch.tensor([[[[0.5, 2.0, 5.0]], [[0.0, 0.5, 0.0]]]]))  # (u, v) = (0.5, 0), (2, 0.5), (5, 0)
    tensor([[[[0.5000, 3.5000, 0.0000]]]])
    """
    grid = pixels_to_grid(pixels, *image.shape[-2:])
    return F.grid_sample(image, grid, mode="bilinear", padding_mode="zeros", align_corners=True)


def normalize_motion(residual: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """Li et al. 2020's `normalize_motion_map`: residual [B,3,H,W] / RMS of the total translation field -> [B,3,H,W].

    translation [B,3,H,W] (or [B,3,1,1]): the total translation `t + t_res` of each pixel; its root mean square
    over pixels (`sqrt(3 mean t^2)`, the mean Euclidean norm's scale) is detached here, so the normaliser is a
    unit, not something the loss can grow to shrink the penalty.

    >>> translation = torch.tensor([0.0, 0.0, 2.0]).view(1, 3, 1, 1)  # RMS sqrt(3 x 4 / 3) = 2
    >>> normalize_motion(torch.ones(1, 3, 1, 1), translation).flatten()
    tensor([0.5000, 0.5000, 0.5000])
    """
    rms = (3.0 * translation.detach().square().mean(dim=(1, 2, 3), keepdim=True)).sqrt()
    return residual / (rms + EPS)


def motion_sparsity_loss(residual: torch.Tensor) -> torch.Tensor:
    """L_mp (Li et al. 2020, `sqrt_sparsity`): `mean 2 m sqrt(|t| / m + 1)`, m = mean |t| per image, channel -> scalar.

    residual [B,3,H,W]. m is detached (as in Li et al.); the penalty behaves like L1 for |t| << m and like
    the sparser L^(1/2) for |t| >> m. A zero field gives exactly 0.

    >>> float(motion_sparsity_loss(torch.zeros(1, 3, 4, 4)))
    0.0
    >>> field = torch.zeros(1, 3, 4, 4)
    >>> field[:, 2, :2, :2] = 1.0  # one object moving 1 along z: m = 0.25 on that channel
    >>> round(float(motion_sparsity_loss(field)), 4)  # (4 x 2 m sqrt(1 / m + 1) + 12 x 2 m) / 48 entries
    0.2182
    """
    _check("residual", residual, "B,3,H,W")
    t = residual.abs()
    m = t.mean(dim=(2, 3), keepdim=True).detach()
    return (2.0 * m * torch.sqrt(t / (m + CYCLE_EPS) + 1.0)).mean()


def motion_consistency_loss(
    T_2_to_1: torch.Tensor,
    residual_2_to_1: torch.Tensor,
    T_1_to_2: torch.Tensor,
    residual_1_to_2: torch.Tensor,
    pixels: torch.Tensor,
    mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """L_mc (Gordon et al. 2019, motion field cycle consistency) -> scalar.

    Forward field on frame 2's grid: rotation R_21 (of T_2_to_1 [B,4,4]) and translation
    `tau_21(p) = t_21 + residual_2_to_1(p)` ([B,3,H,W]); a pixel p lands at `pixels(p)` = q in frame 1
    ([B,2,H,W], (u, v), e.g. `InverseWarpResult.pixels`, detached here). Backward field on frame 1's grid:
    R_12, `tau_12(q) = t_12 + residual_1_to_2(q)`, sampled bilinearly at q. Composing the two should give
    the identity:

        rotation:    e_R    = |R_12 R_21 - I|^2 / (|R_12 - I|^2 + |R_21 - I|^2 + 1e-24)
        translation: e_t(p) = |R_12 tau_21(p) + tau_12(q)|^2 / (|tau_21(p)|^2 + |tau_12(q)|^2 + 1e-24)
        L_mc = mean_b e_R + mean_{p in mask} e_t(p)

    (squared Frobenius / Euclidean norms). Both terms are 0 for consistent fields and scale-free.

    >>> from dacsac_lite.geometry import invert_pose, pose_vec2mat
    >>> T = pose_vec2mat(torch.tensor([[0.0, 0.0, 1.0, 0.0, 0.0, 0.0]]))  # 1 forward
    >>> zero = torch.zeros(1, 3, 2, 2)
    >>> pixels = torch.stack(torch.meshgrid(torch.arange(2.0), torch.arange(2.0), indexing="xy"))[None]
    >>> motion_consistency_loss(T, zero, invert_pose(T), zero, pixels)  # forward, then back: consistent
    tensor(0.)
    >>> motion_consistency_loss(T, zero, T, zero, pixels)  # forward twice: |1 + 1|^2 / (1 + 1)
    tensor(2.)
    """
    dims = _check("residual_2_to_1", residual_2_to_1, "B,3,H,W")
    _check("residual_1_to_2", residual_1_to_2, "B,3,H,W", dims)
    _check("pixels", pixels, "B,2,H,W", dims)
    check_shape(T_2_to_1, "B,4,4", "T_2_to_1", dims)
    check_shape(T_1_to_2, "B,4,4", "T_1_to_2", dims)
    B, _, H, W = residual_2_to_1.shape
    R_21, R_12 = T_2_to_1[:, :3, :3], T_1_to_2[:, :3, :3]
    eye = torch.eye(3, dtype=R_21.dtype, device=R_21.device)
    rot = (R_12 @ R_21 - eye).square().sum(dim=(1, 2))
    rot_scale = (R_12 - eye).square().sum(dim=(1, 2)) + (R_21 - eye).square().sum(dim=(1, 2))
    rotation_error = (rot / (rot_scale + CYCLE_EPS)).mean()

    tau_21 = T_2_to_1[:, :3, 3, None, None] + residual_2_to_1
    grid = pixels_to_grid(pixels.detach(), H, W)
    res_12 = F.grid_sample(residual_1_to_2, grid, mode="bilinear", padding_mode="border", align_corners=True)
    tau_12 = T_1_to_2[:, :3, 3, None, None] + res_12
    cycle = torch.einsum("bij,bjhw->bihw", R_12, tau_21) + tau_12
    scale = tau_21.square().sum(dim=1, keepdim=True) + tau_12.square().sum(dim=1, keepdim=True)
    translation_error = cycle.square().sum(dim=1, keepdim=True) / (scale + CYCLE_EPS)
    return rotation_error + masked_mean(translation_error, mask)

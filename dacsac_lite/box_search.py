"""Box search (a departure, `model.box_search`): each rigid box's motion along the optical axis found by trying it.

With `model.rigid_boxes` every detection box moves by one translation v_k (`pipeline.rigid_box_field`). A far
car's v_z is what descent does not find: a translation t at depth Z moves its pixels ~ f t / Z and the box has
~ 1 / Z^2 pixels. On the ladder's validation streets descent makes the far cars that drive towards the camera
move away from it, as the nearer traffic does (median cosine -0.98; benchmarks/bench_motion_ladder.py,
"Telling a far car which way it moves"). A search needs no gradient: keep the network's v_x and v_y, try
`SEARCH_STEPS` values of v_z on the pixels box k owns, and keep the one whose final warp costs least,

    cost_k(z) = mean over the box's kept pixels of  |I2 - I_hat(z)|_1 + w_g x D_diff(z),

an L1 photometric error and the depth inconsistency of the warp (Eq. 2 with the box moved by (v_x, v_y, z),
its mask ignored), w_g = `model.search_weight` (`GEOMETRIC_WEIGHT` by default). With the true depth D_diff
reads a box's motion along the optical axis directly; a learned depth that has not found the cars yet makes it
noise, and a small w_g leaves the search to the photometric error (the ladder's rung 3: w_g 3). The search runs
in the forward pass, in training and at inference; v_z then carries no gradient, v_x, v_y and the mask learn as
before.

`model.search_mask` (a departure) also takes the mask from the search, 0 or 1 per pixel. The seed: a box pixel
whose cheapest candidate warp costs at least a margin (`model.search_margin`, in the cost's units;
`SEARCH_MARGIN` by default) less than the warp with no object motion (a per-pixel test, Monodepth2's auto-mask
with the box's motions as the alternatives). A textureless car body
shows its motion nowhere, so the seed misses it; Assumption 1 fills it in: each pixel of the box joins the
group, seed or rest, whose mean log depth is nearer its own (`depth_groups`). CSAC's inliers (Eq. 4) need a
pixel's vector within about 7 % of the hypothesis on every axis, so a learned soft mask that varies by more
than that inside a car splits it; a 0-or-1 mask does not.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from dacsac_lite.csac_kernels import BoxPixels, box_mean
from dacsac_lite.geometry import backproject, sample_source, transform_points
from dacsac_lite.losses import geometric_inconsistency
from dacsac_lite.shapes import check_shape

SEARCH_STEPS = torch.linspace(-3.0, 3.0, 13)  # candidate v_z, in units of the batch's mean camera translation length
GEOMETRIC_WEIGHT = 100.0  # D_diff against the L1 error: the ladder recipe's lambda_g 30 / (lambda_p 1 x gamma1 0.3)
SEARCH_MARGIN = 0.3  # model.search_mask: how much cheaper than no motion a pixel's best candidate must be to move


class BoxSearch(NamedTuple):
    """What `search_z` finds: each box's v_z and, for `model.search_mask`, which of its pixels move."""

    z: torch.Tensor  # [K] the lowest-cost v_z of every box (depth units)
    moving: torch.Tensor | None  # [Q] bool at the owned rows `px.pixel[own]`: the seed and its depth group
    # (`depth_groups`); None unless `search_z(..., with_mask=True)`


def ego_scale(T_2_to_1: torch.Tensor) -> torch.Tensor:
    """The batch's mean camera translation length (the unit of `SEARCH_STEPS`): T [N,4,4] -> scalar (>= 1e-6)."""
    return T_2_to_1[:, :3, 3].norm(dim=1).mean().clamp_min(1e-6)


class RowGrid(NamedTuple):
    """Packed rows laid out per image: row q is slot `slot[q]` of image `image[q]`; `pixel` [N,L] the flat
    in-image index of each slot (0 in the padding slots of images with fewer than L rows)."""

    image: torch.Tensor  # [Q] long
    slot: torch.Tensor  # [Q] long
    pixel: torch.Tensor  # [N,L] long


def row_grid(rows: torch.Tensor, N: int, HW: int) -> RowGrid:
    """Flat indices `n*HW + p` [Q] -> `RowGrid` (L = the most rows of any image, at least 1).

    >>> grid = row_grid(torch.tensor([5, 1, 7]), N=2, HW=4)  # image 1 pixel 1, image 0 pixel 1, image 1 pixel 3
    >>> grid.image.tolist(), grid.slot.tolist(), grid.pixel.tolist()
    ([1, 0, 1], [0, 0, 1], [[1, 0], [1, 3]])
    """
    image, pixel = rows // HW, rows % HW
    order = torch.argsort(image, stable=True)
    counts = torch.bincount(image, minlength=N)
    starts = torch.cumsum(counts, 0) - counts
    slot = torch.empty_like(rows)
    slot[order] = torch.arange(len(rows), device=rows.device) - starts[image[order]]
    table = torch.zeros(N, max(int(counts.max()) if len(rows) else 0, 1), dtype=torch.long, device=rows.device)
    table[image, slot] = pixel
    return RowGrid(image, slot, table)


def candidate_points(points: torch.Tensor, offsets: torch.Tensor, grid: RowGrid) -> torch.Tensor:
    """The rows' rigidly moved points plus each candidate's object motion, laid out per image.

    points [N,3,H*W] (T X of every target pixel), offsets [M,Q,3] (candidate m's motion of row q) -> [N,3,M,L]
    (the padding slots unmoved).
    """
    N, _, L = *points.shape[:2], grid.pixel.shape[1]
    base = points.gather(2, grid.pixel[:, None].expand(N, 3, L))  # [N,3,L]
    moved = base[:, :, None].repeat(1, 1, len(offsets), 1)  # [N,3,M,L]
    moved[grid.image, :, :, grid.slot] += offsets.permute(1, 2, 0)  # [Q,3,M]
    return moved


def depth_groups(seed: torch.Tensor, depth: torch.Tensor, box: torch.Tensor, num_boxes: int) -> torch.Tensor:
    """The seed and every pixel of its box nearer in log depth to the seed's mean than to the rest's -> bool [Q].

    seed [Q] bool, depth [Q] (> 0), box [Q] (the box of each pixel, < num_boxes). A box without seed pixels
    keeps none moving, a box of seed pixels only keeps all.

    >>> depth_groups(torch.tensor([True, False, False, False]), torch.tensor([10.0, 11.0, 30.0, 32.0]),
    ...              torch.zeros(4, dtype=torch.long), 1).tolist()
    [True, True, False, False]
    """
    log_depth = depth.clamp_min(1e-6).log()
    seed_f = seed.to(log_depth.dtype)
    seed_mean = box_mean(log_depth, seed_f, box, num_boxes)[box]
    rest_mean = box_mean(log_depth, 1 - seed_f, box, num_boxes)[box]
    nearer = (log_depth - seed_mean).abs() < (log_depth - rest_mean).abs()
    has_seed = seed_f.new_zeros(num_boxes).index_add(0, box, seed_f)[box] > 0
    return seed | (nearer & has_seed)


@torch.no_grad()
def search_z(
    vectors: torch.Tensor, px: BoxPixels, own: torch.Tensor, I1: torch.Tensor, D1: torch.Tensor, I2: torch.Tensor,
    D2: torch.Tensor, T_2_to_1: torch.Tensor, K: torch.Tensor, keep: torch.Tensor, with_mask: bool = False,
    geometric_weight: float = GEOMETRIC_WEIGHT, margin: float = SEARCH_MARGIN,
) -> BoxSearch:
    """The lowest-cost v_z of every box and, `with_mask`, the pixels that move (module docstring) -> `BoxSearch`.

    vectors [K,3] (the boxes of `px`, in its order); own [P] (`owned_rows`); I1, I2 [N,3,H,W]; D1, D2
    [N,1,H,W]; T_2_to_1 [N,4,4]; K [N,3,3]; keep [N,1,H,W] bool (pixels the stage-1 warp reached). A box
    with no kept pixel keeps its own v_z; a pixel not kept does not move. `with_mask` adds a last warp with no
    object motion (the reference of `moving`). `geometric_weight`: w_g of the cost; `margin`: the seeds' margin.
    Wrong shapes raise ValueError. Only the box pixels are warped (`sample_source`).
    """
    dims = check_shape(I2, "N,3,H,W", "I2")
    check_shape(I1, "N,3,H,W", "I1", dims)
    for name, x in (("D1", D1), ("D2", D2), ("keep", keep)):
        check_shape(x, "N,1,H,W", name, dims)
    check_shape(T_2_to_1, "N,4,4", "T_2_to_1", dims)
    check_shape(vectors, "K,3", "vectors", {"K": len(px.count)})
    N, _, H, W = I2.shape
    J, rows = len(SEARCH_STEPS), px.pixel[own]
    z = SEARCH_STEPS.to(I2) * ego_scale(T_2_to_1)
    offsets = torch.cat([vectors[px.box[own], None, :2].expand(-1, J, 2), z[None, :, None].expand(len(rows), J, 1)], 2)
    offsets = offsets.transpose(0, 1)  # [J,Q,3]: candidate j moves box k's pixels by (v_x, v_y, z_j)
    if with_mask:
        offsets = torch.cat([offsets, offsets.new_zeros(1, len(rows), 3)])  # + no object motion
    grid = row_grid(rows, N, H * W)
    points = transform_points(T_2_to_1, backproject(D2, K)).flatten(2)
    warp = sample_source(I1, candidate_points(points, offsets, grid), K, src_depth=D1)  # fields on [N,C,M,L]

    def at_rows(x: torch.Tensor) -> torch.Tensor:  # [N,C,M,L] -> [M,Q,C] at the owned box pixels
        return x[grid.image, :, :, grid.slot].permute(2, 0, 1)

    target = I2.permute(0, 2, 3, 1).reshape(N * H * W, 3)[rows]  # [Q,3]
    inconsistency = geometric_inconsistency(warp.computed_depth, warp.projected_depth)
    cost = (at_rows(warp.image) - target).abs().mean(-1) + geometric_weight * at_rows(inconsistency)[..., 0]  # [M,Q]
    valid = at_rows(warp.valid)[..., 0] & keep.reshape(-1)[rows]  # [M,Q]
    kept = valid[:J].to(cost.dtype)
    total = cost.new_zeros(J, len(vectors)).index_add(1, px.box[own], cost[:J] * kept)
    count = cost.new_zeros(J, len(vectors)).index_add(1, px.box[own], kept)
    best = z[torch.where(count > 0, total / count.clamp_min(1), torch.full_like(total, float("inf"))).argmin(0)]
    moving = None
    if with_mask:
        cheapest = torch.where(valid[:J], cost[:J], torch.full_like(cost[:J], float("inf"))).amin(0)  # [Q]
        seed = valid[J] & (cheapest <= cost[J] - margin)
        moving = depth_groups(seed, D2.reshape(-1)[rows], px.box[own], len(vectors))
    return BoxSearch(torch.where((count > 0).all(0), best, vectors[:, 2]), moving)

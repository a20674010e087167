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
from dacsac_lite.geometry import inverse_warp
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


def candidate_fields(vectors: torch.Tensor, z: torch.Tensor, owner: torch.Tensor, shape: tuple[int, ...]) -> torch.Tensor:
    """Every box's pixels moved by (v_x, v_y, z_j): vectors [K,3], z [J], owner [N*H*W] (the box that owns a
    pixel, -1 outside every box), shape (N, 3, H, W) -> J fields [J*N,3,H,W] (candidate-major)."""
    N, _, H, W = shape
    inside = owner >= 0
    fields = vectors.new_zeros(len(z), N * H * W, 3)
    fields[:, inside, :2] = vectors[owner[inside], :2]
    fields[:, inside, 2] = z[:, None]
    return fields.view(len(z), N, H, W, 3).permute(0, 1, 4, 2, 3).flatten(0, 1)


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
    Wrong shapes raise ValueError (the poses and K: `inverse_warp`).
    """
    dims = check_shape(I2, "N,3,H,W", "I2")
    check_shape(I1, "N,3,H,W", "I1", dims)
    for name, x in (("D1", D1), ("D2", D2), ("keep", keep)):
        check_shape(x, "N,1,H,W", name, dims)
    check_shape(vectors, "K,3", "vectors", {"K": len(px.count)})
    N, _, H, W = I2.shape
    J, rows = len(SEARCH_STEPS), px.pixel[own]
    owner = torch.full((N * H * W,), -1, dtype=torch.long, device=I2.device)
    owner[rows] = px.box[own]
    z = SEARCH_STEPS.to(I2) * ego_scale(T_2_to_1)
    fields = candidate_fields(vectors, z, owner, I2.shape)
    if with_mask:
        fields = torch.cat([fields, I2.new_zeros(N, 3, H, W)])  # + no object motion
    M = len(fields) // N  # warps: J candidates (+ 1)
    warp = inverse_warp(I1.repeat(M, 1, 1, 1), D2.repeat(M, 1, 1, 1), T_2_to_1.repeat(M, 1, 1), K.repeat(M, 1, 1),
                        residual=fields, src_depth=D1.repeat(M, 1, 1, 1))

    def at_rows(x: torch.Tensor) -> torch.Tensor:  # [M*N,C,H,W] -> [M,Q,C] at the owned box pixels
        return x.view(M, N, x.shape[1], H * W).permute(0, 1, 3, 2).reshape(M, N * H * W, -1)[:, rows]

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

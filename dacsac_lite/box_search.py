"""Box search (a departure, `loss.box_search`): each box's motion along the optical axis found by trying it.

With `model.rigid_boxes` every detection box moves by one translation v_k. L_p's gradient on v_k is weak for
a far car: a translation t at depth Z moves its pixels ~ f t / Z, and the box has ~ 1 / Z^2 pixels. On the
synthetic world the far cars that drive towards the camera end up moving away with it (benchmarks/
bench_motion_ladder.py, "Which cars the rigid field loses") although the objective prefers their truth.
A search does not need the gradient: keep v_k's x and y, try `SEARCH_STEPS` values of its z on the box's
own pixels, and take the one with the lowest cost (lambda_p x the L1 part of L_p + lambda_g x D_diff, the
objective's own terms and weights). The loss pulls v_k's z to that value (L1, in units of the batch's mean ego
translation). On the ladder's validation cars with the true x and y this search gives the true sign of
t_z for 89 % of the approaching cars under 150 px (63 % with x = y = 0, 68 % with L_p's SSIM in the cost); the
network gave it for about 10 %.
"""

from __future__ import annotations

import torch

from dacsac_lite.csac_kernels import box_pixels, owned_rows
from dacsac_lite.geometry import inverse_warp
from dacsac_lite.losses import geometric_inconsistency
from dacsac_lite.pipeline import PipelineOutput, _frames
from dacsac_lite.valuecheck import internal

SEARCH_STEPS = torch.linspace(-3.0, 3.0, 13)  # candidate t_z, in units of the batch's mean ego translation length
SEARCH_MODES = ("l1", "sign")  # loss.box_search_mode: pull v_z to z*, or only across zero to z*'s side


def ego_scale(T_2_to_1: torch.Tensor) -> torch.Tensor:
    """The batch's mean camera translation length (the unit of `SEARCH_STEPS`): T [N,4,4] -> scalar (>= 1e-6)."""
    return T_2_to_1[:, :3, 3].norm(dim=1).mean().clamp_min(1e-6)


def candidate_fields(vectors: torch.Tensor, z: torch.Tensor, owner: torch.Tensor, shape: tuple[int, ...]) -> torch.Tensor:
    """Every box's pixels moved by (v_x, v_y, z_j), mask ignored: vectors [K,3], z [J], owner [N*H*W] (the box that
    owns a pixel, -1 outside every box) -> J fields [J*N,3,H,W] (candidate-major)."""
    N, _, H, W = shape
    inside = owner >= 0
    fields = vectors.new_zeros(len(z), N * H * W, 3)
    moved = vectors[owner[inside]]  # [Q,3]
    fields[:, inside, :2] = moved[None, :, :2]
    fields[:, inside, 2] = z[:, None].expand(-1, int(inside.sum()))
    return fields.view(len(z), N, H, W, 3).permute(0, 1, 4, 2, 3).flatten(0, 1)


@torch.no_grad()
def search_targets(
    outputs: PipelineOutput, boxes: list[torch.Tensor], lambda_p: float, lambda_g: float, gammas: tuple[float, float],
    window: int,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The lowest-cost z of every box -> (z* [K] in depth units, found [K] bool: the box kept a valid pixel).

    `boxes`: the targets' boxes, pair-major (as the pipeline's `rigid_boxes` took them); cost of candidate j on box
    k: the mean over the pixels k owns that the warp keeps of `lambda_p gamma1 |I2 - I_hat|_1 + lambda_g D_diff` (L_p's
    L1 part: its SSIM over every candidate image would cost several training steps).
    """
    f, vectors = outputs.stacked, outputs.box_vectors
    sources, targets = [a for a, _ in outputs.pair_keys], [b for _, b in outputs.pair_keys]
    I1, D1 = _frames(outputs.images, sources), _frames(outputs.depths, sources)
    I2, D2 = _frames(outputs.images, targets), _frames(outputs.depths, targets)
    N, _, H, W = I2.shape
    px = box_pixels(boxes, H, W, I2.device)
    if len(px.count) != len(vectors):
        raise ValueError(f"{len(vectors)} box vectors for {len(px.count)} boxes: give the boxes the pipeline moved")
    own = owned_rows(px, N * H * W)
    owner = torch.full((N * H * W,), -1, dtype=torch.long, device=I2.device)
    owner[px.pixel[own]] = px.box[own]
    scale = ego_scale(f.T_2_to_1)
    z = SEARCH_STEPS.to(I2) * scale
    J, rows = len(z), px.pixel[own]
    with internal():  # shapes only: the inputs are the pipeline's own, already checked
        warp = inverse_warp(I1.repeat(J, 1, 1, 1), D2.repeat(J, 1, 1, 1), f.T_2_to_1.repeat(J, 1, 1),
                            outputs.K.repeat(len(sources) * J, 1, 1),
                            residual=candidate_fields(vectors, z, owner, I2.shape), src_depth=D1.repeat(J, 1, 1, 1))
    at_rows = lambda x: x.view(J, N, -1, H * W).permute(0, 1, 3, 2).reshape(J, N * H * W, -1)[:, rows]  # noqa: E731
    target = I2.permute(0, 2, 3, 1).reshape(N * H * W, 3)[rows]  # [Q,3]
    cost = lambda_p * gammas[0] * (at_rows(warp.image) - target).abs().mean(-1)  # [J,Q]
    with internal():
        inconsistency = geometric_inconsistency(warp.computed_depth, warp.projected_depth)
    cost = cost + lambda_g * at_rows(inconsistency)[..., 0]
    keep = (at_rows(warp.valid)[..., 0] & f.ego_valid.reshape(-1)[rows]).to(cost.dtype)  # [J,Q]
    K = len(vectors)
    total = cost.new_zeros(J, K).index_add(1, px.box[own], cost * keep)
    count = cost.new_zeros(J, K).index_add(1, px.box[own], keep)
    mean = torch.where(count > 0, total / count.clamp_min(1), torch.full_like(total, float("inf")))
    return z[mean.argmin(0)], (count > 0).all(0)


def box_search_loss(
    outputs: PipelineOutput, boxes: list[torch.Tensor], lambda_p: float, lambda_g: float, gammas: tuple[float, float],
    window: int, mode: str = "l1",
) -> torch.Tensor:
    """`loss.box_search`'s term, in units of the batch's ego translation length s -> scalar.

    mode "l1": mean over the boxes of |v_z - z*| / s; "sign": mean of relu(-sign(z*) v_z) / s over the boxes whose
    z* is not 0 (a v_z on z*'s side of zero costs nothing: the search only says which way a box moves).
    """
    if mode not in SEARCH_MODES:
        raise ValueError(f"loss.box_search_mode must be one of {SEARCH_MODES}, got {mode!r}")
    if outputs.box_vectors is None:
        raise ValueError("loss.box_search needs one vector per box: set model.rigid_boxes")
    vectors = outputs.box_vectors
    if len(vectors) == 0:
        return vectors.sum() * 0.0
    target, found = search_targets(outputs, boxes, lambda_p, lambda_g, gammas, window)
    scale = ego_scale(outputs.stacked.T_2_to_1).detach()
    if mode == "l1":
        error = (vectors[:, 2] - target).abs() / scale
    else:
        found = found & (target != 0)
        error = torch.relu(-torch.sign(target) * vectors[:, 2]) / scale
    return (error * found).sum() / found.sum().clamp_min(1)

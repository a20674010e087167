"""Contrastive sample consensus (CSAC, paper §3.3, Algorithm 1, Eqs. 3-5) and motion segmentation from its inliers.

Inside every detection box the residual (object) motion vectors are split into a foreground set (near pixels)
and a background set (far pixels) by Otsu's method on depth (Assumption 1). For each set a RANSAC-like search
finds the motion most vectors agree with (Eq. 3 scores with the soft inlier count of Eq. 4), refines it as the
inlier-weighted mean, and the penalty of Eq. 5 pushes foreground magnitudes up to the refined foreground motion
and background magnitudes down to the refined background motion (Assumption 2: two groups, small and large).

Two implementations with one result (`CSACResult`), held equal by the tests:

- `algorithm1`: the paper's loop, box by box, set by set, hypothesis by hypothesis, written to be read next
  to Algorithm 1 (each step names its line);
- `csac_loss`: the same on every box of the batch at once (no Python loop over boxes or hypotheses), built
  from the kernels of `dacsac_lite.csac_kernels`; the one to train with.

Conventions and edge cases (both implementations; all finite, all differentiable in `residual`):

- boxes follow DESIGN §2 (pixel `(u, v)` is in the box when `x1 <= u < x2`, `y1 <= v < y2`), are clipped to
  the image, and boxes with no pixel left are skipped; a box with `x2 < x1` or `y2 < y1` is an error;
- relative distances divide by `|v_h|` per axis clamped to at least `EPS` (and Eq. 5 by `|v_bar|` clamped
  to `EPS`): `EPS = 1e-3` scene units (1 mm per frame on metric data), so an axis on which the hypothesis
  does not move measures the absolute difference in millimetres instead of dividing by zero;
- a box whose depths cannot be split (one pixel, or constant depth) is all foreground (Assumption 1: the box
  holds an object) with an empty background set; an empty set has no hypothesis, its refined vector is 0 and
  it adds nothing to the loss; a batch without box pixels has loss 0;
- all-zero motion: every hypothesis scores the same, the lowest index wins, refined vectors are 0;
- where boxes overlap, `inlier_map` and `fg_mask` take the maximum over the boxes covering a pixel;
- NaN or inf in `residual`, `depth` or `boxes` raises `ValueError`.

`num_hypotheses` (N of Algorithm 1, line 8) is not given by the paper; `DEFAULT_NUM_HYPOTHESES` = 32 is the
knee of the trade-off between the loss's dependence on the draw and time measured in benchmarks/bench_csac.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from kornia.filters import otsu_threshold

from dacsac_lite.csac_kernels import (
    DEFAULT_CHUNK_SIZE,
    PenaltySum,
    block_scores,
    box_pixels,
    checked_boxes,
    draw_hypotheses,
    gather_vectors,
    hypothesis_scores,
    magnitude,
    otsu_foreground,
    penalty_sides,
    refine,
    relative_denominator,
    set_blocks,
    vector_index,
)
from dacsac_lite.shapes import check_shape

EPS = 1e-3  # scene units: lower bound of |v_h| per axis (Eq. 3) and of |v_bar| (Eq. 5)
DEFAULT_NUM_HYPOTHESES = 32  # hypotheses per set, chosen from the measurement in benchmarks/bench_csac.py


# ----------------------------------------------------------------------------------------------
# The paper's equations, per vector
# ----------------------------------------------------------------------------------------------


def inlier_score(x: torch.Tensor, alpha: float = 30.0, beta: float = 0.2) -> torch.Tensor:
    """Eq. 4, soft inlier count: `1 - sigmoid(alpha * (x - beta))` = `sigmoid(alpha * (beta - x))` -> same shape as x.

    >>> inlier_score(torch.tensor([0.0, 0.2, 1.0]))  # beta = 0.2 is the half-way point
    tensor([9.9753e-01, 5.0000e-01, 3.7751e-11])
    """
    return torch.sigmoid(alpha * (beta - x))  # the second form: no cancellation in 1 - sigmoid near 0


def relative_l1(v_h: torch.Tensor, v_q: torch.Tensor, eps: float = EPS, relative_floor: float = 0.0) -> torch.Tensor:
    """Eq. 3 distance `|(v_h - v_q) / v_h|_1`: vectors [...,3] (broadcast) -> [...].

    Summed over the 3 translation axes, each divided by `max(|v_h|, eps)` of that axis. `relative_floor` > 0
    (a departure, `loss.csac_relative_floor`): each axis is divided by at least `relative_floor * |v_h|` (the
    vector's norm), so an axis on which the hypothesis hardly moves does not turn millimetres of disagreement
    into outliers; 0 is the paper's Eq. 3.

    >>> v_h = torch.tensor([1.0, 0.0, 2.0])
    >>> relative_l1(v_h, torch.tensor([1.1, 0.0, 2.0]))  # 10 % off on x
    tensor(0.1000)
    >>> relative_l1(v_h, torch.tensor([1.0, 0.01, 2.0]))  # 1 cm on an axis the hypothesis does not move on
    tensor(10.0000)
    >>> relative_l1(v_h, torch.tensor([1.0, 0.01, 2.0]), relative_floor=0.3)  # that axis divided by 0.3 |v_h|
    tensor(0.0149)
    """
    return ((v_h - v_q).abs() / relative_denominator(v_h, eps, relative_floor)).sum(-1)


def contrastive_penalty(
    v: torch.Tensor,
    refined_magnitude: torch.Tensor,
    is_fg: torch.Tensor | bool,
    alpha: float,
    beta: float,
    eps: float = EPS,
) -> torch.Tensor:
    """Eq. 5 per vector: `1 - F(max(0, (|v_f| - |v_q|)/|v_f|))` on fg, `1 - F(max(0, (|v_q| - |v_b|)/|v_b|))` on bg.

    v [...,3] (differentiable), refined_magnitude [...] `|v_bar|` of each vector's set (detached here, clamped
    to at least `eps` in the denominator), is_fg [...] bool or one bool (both broadcast against `v[..., 0]`)
    -> [...].

    >>> v = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 0.5], [0.0, 0.0, 2.0]])  # |v| = 1, 0.5, 2 against |v_bar| = 1
    >>> contrastive_penalty(v, torch.tensor(1.0), is_fg=True, alpha=30.0, beta=0.2)  # fg: the slower one pays
    tensor([0.0025, 0.9999, 0.0025])
    >>> contrastive_penalty(v, torch.tensor(1.0), is_fg=False, alpha=30.0, beta=0.2)  # bg: the faster one pays
    tensor([0.0025, 0.0025, 1.0000])
    """
    m, m_bar = magnitude(v), refined_magnitude.detach()
    gap = torch.where(torch.as_tensor(is_fg, device=m.device), m_bar - m, m - m_bar) / m_bar.clamp_min(eps)
    return 1 - inlier_score(gap.clamp_min(0), alpha, beta)


# ----------------------------------------------------------------------------------------------
# Algorithm 1, box by box, and the same for the whole batch at once
# ----------------------------------------------------------------------------------------------


@dataclass
class CSACResult:
    """Output of `csac_loss` and `algorithm1`. Boxes are numbered k = 0..K-1 in batch order, skipping boxes
    empty after clipping."""

    loss: torch.Tensor  # scalar: sum of Eq. 5 over fg and bg of every box / number of box pixels in the batch
    inlier_map: torch.Tensor  # [B,1,H,W] Eq. 4 score under the box's best fg hypothesis (max over boxes), 0 outside
    fg_mask: torch.Tensor  # [B,1,H,W] bool: Otsu foreground of any box covering the pixel
    fg_motion: torch.Tensor  # [K,3] refined foreground vector per box (0 for an empty set), detached
    bg_motion: torch.Tensor  # [K,3] refined background vector per box (0 for an empty set), detached
    fg_hypothesis: torch.Tensor  # [K,3] best foreground hypothesis per box (0 for an empty set)
    bg_hypothesis: torch.Tensor  # [K,3] best background hypothesis per box (0 for an empty set)
    box_index: torch.Tensor  # [K,2] long: (image in the batch, index of the box in boxes[image])
    fg_count: torch.Tensor  # [K] long: pixels in each box's fg set
    bg_count: torch.Tensor  # [K] long: pixels in each box's bg set
    num_pixels: int  # number of box pixels in the batch (pixels in two boxes count twice)


def _check_inputs(
    residual: torch.Tensor, depth: torch.Tensor, boxes: list[torch.Tensor], num_hypotheses: int | None,
    fg_weight: torch.Tensor | None = None,
) -> None:
    """residual [B,3,H,W] and depth [B,1,H,W], finite floats; boxes a list of B; num_hypotheses None or >= 1;
    fg_weight None or a finite [B,1,H,W]."""
    dims = check_shape(residual, "B,3,H,W", "residual")
    check_shape(depth, "B,1,H,W", "depth", dims)
    if fg_weight is not None:
        check_shape(fg_weight, "B,1,H,W", "fg_weight", dims)
    B = dims["B"]
    if not residual.is_floating_point() or not depth.is_floating_point():
        raise ValueError("residual and depth must be floating-point tensors")
    weights = () if fg_weight is None else (("fg_weight", fg_weight),)
    for name, x in (("residual", residual), ("depth", depth), *weights):
        # a finite sum (one pass, no temporary) proves every value finite; otherwise check value by value
        if not torch.isfinite(x.sum()) and not torch.isfinite(x).all():
            raise ValueError(f"{name} contains NaN or inf")
    if not isinstance(boxes, (list, tuple)) or len(boxes) != B:
        raise ValueError(f"boxes must be a list of {B} tensors [N,4] (one per image)")
    if num_hypotheses is not None and num_hypotheses < 1:
        raise ValueError(f"num_hypotheses must be a positive int or None, got {num_hypotheses}")


def _box_windows(boxes: list[torch.Tensor], height: int, width: int) -> list[tuple[int, int, int, int, int, int]]:
    """`(b, i, v0, v1, u0, u1)` of every box `boxes[b][i]` clipped to the image, in batch order, skipping empty ones.

    The box's pixels are rows `v0 <= v < v1` and columns `u0 <= u < u1` (`x1 <= u < x2`: `u0 = ceil(x1)`).
    """
    windows = []
    for b, image_boxes in enumerate(checked_boxes(boxes)):
        for i, (x1, y1, x2, y2) in enumerate(image_boxes.tolist()):
            u0, u1 = (min(max(math.ceil(x), 0), width) for x in (x1, x2))
            v0, v1 = (min(max(math.ceil(y), 0), height) for y in (y1, y2))
            if u1 > u0 and v1 > v0:
                windows.append((b, i, v0, v1, u0, u1))
    return windows


def algorithm1(
    residual: torch.Tensor,
    depth: torch.Tensor,
    boxes: list[torch.Tensor],
    alpha: float = 30.0,
    beta: float = 0.2,
    num_hypotheses: int | None = DEFAULT_NUM_HYPOTHESES,
    generator: torch.Generator | None = None,
    eps: float = EPS,
    relative_floor: float = 0.0,
    fg_weight: torch.Tensor | None = None,
) -> CSACResult:
    """Algorithm 1 and Eq. 5 as the paper writes them, one box, one set, one hypothesis at a time -> CSACResult.

    The arguments and the result of `csac_loss` (see there), without its speed: Python loops over the boxes,
    their two sets and the hypotheses; only the scores of one hypothesis are vectorised, over its set. Otsu's
    split is kornia's, box by box. The random hypotheses of line 9 are read from one `torch.rand` table
    `[2K, num_hypotheses]` for the K boxes (row k: fg set of box k, row K + k: its bg set), the table
    `csac_loss` draws, so that with the same generator both take the same hypotheses. (One difference: with
    no box pixel in the batch the loss 0 is not attached to `residual`.)

    >>> depth = torch.full((1, 1, 4, 4), 10.0)
    >>> depth[..., 1:3, 1:3] = 2.0  # a near object in the middle of the box
    >>> field = torch.zeros(1, 3, 4, 4)
    >>> field[:, 2, 1:3, 1:3] = 1.0  # it moves 1 along z, the background does not
    >>> result = algorithm1(field, depth, [torch.tensor([[0.0, 0.0, 4.0, 4.0]])], num_hypotheses=None)
    >>> result.fg_count, result.bg_count  # Otsu's split on depth
    (tensor([4]), tensor([12]))
    >>> result.fg_motion, result.bg_motion
    (tensor([[0., 0., 1.]]), tensor([[0., 0., 0.]]))
    >>> round(float(result.loss), 4)  # every vector at its set's refined motion: 1 - sigmoid(alpha beta) each
    0.0025
    """
    _check_inputs(residual, depth, boxes, num_hypotheses, fg_weight)
    B, _, H, W = residual.shape
    windows = _box_windows(boxes, H, W)
    K, device = len(windows), residual.device
    if num_hypotheses is not None:
        draw_device = generator.device if generator is not None else device
        draws = torch.rand((2 * K, num_hypotheses), generator=generator, device=draw_device).to(device)
    total = residual.new_zeros(())  # line 2 (here for every box of the batch)
    refined, hypothesis = residual.new_zeros(2 * K, 3), residual.new_zeros(2 * K, 3)  # set k: fg of box k, K + k: bg
    count = torch.zeros(2 * K, dtype=torch.long, device=device)
    inlier_map = residual.new_zeros(B, 1, H, W)
    fg_mask = torch.zeros(B, 1, H, W, dtype=torch.bool, device=device)
    for k, (b, _, v0, v1, u0, u1) in enumerate(windows):
        V = residual[b, :, v0:v1, u0:u1].reshape(3, -1).T  # Input: the box's n motion vectors [n,3], row-major
        far, _ = otsu_threshold(depth[b, 0, v0:v1, u0:u1].reshape(-1).detach(), return_mask=True)
        M_f = ~far  # line 3: FgMask(D), the near class of Otsu's split
        for s, members, is_fg in ((k, M_f, True), (K + k, ~M_f, False)):  # line 6: V_f, then V_b
            V_set = V[members]  # line 4 (V_f) or line 5 (V_b), [n,3]
            n = len(V_set)
            count[s] = n
            if n == 0:  # an empty set: no hypothesis, refined vector 0, no penalty
                continue
            with torch.no_grad():  # the search needs no gradient (the paper runs it on the CPU)
                S_max = -math.inf  # line 7 (the paper's 0: a set whose scores are all 0 still keeps a hypothesis)
                if num_hypotheses is None:
                    candidates = range(n)  # every vector, in order: ties go to the lowest index
                else:
                    candidates = (draws[s] * n).long().clamp(max=n - 1).tolist()  # uniform over the set
                for i in candidates:  # line 8
                    v_h = V_set[i]  # line 9: a hypothesis from the set
                    S = inlier_score(relative_l1(v_h, V_set, eps, relative_floor), alpha, beta)  # line 10: Eqs. 3-4
                    S_i = float(S.sum())  # line 11
                    if S_max < S_i:  # line 12
                        S_max, hypothesis[s] = S_i, v_h  # line 13
                        refined[s] = (S[:, None] * V_set).sum(0) / S.sum() if S_i > 0 else v_h  # line 14: RefineVec
            penalty = contrastive_penalty(V_set, magnitude(refined[s]), is_fg, alpha, beta, eps)  # line 17: Eq. 5
            if is_fg and fg_weight is not None:
                penalty = penalty * fg_weight[b, 0, v0:v1, u0:u1].detach().reshape(-1)[members]
            total = total + penalty.sum()
        with torch.no_grad():  # §4.4: every pixel of the box scored under its best fg hypothesis
            box_map = inlier_score(relative_l1(hypothesis[k], V, eps, relative_floor), alpha, beta)
            window = inlier_map[b, 0, v0:v1, u0:u1]
            window.copy_(torch.maximum(window, box_map.view(v1 - v0, u1 - u0)))
        fg_mask[b, 0, v0:v1, u0:u1] |= M_f.view(v1 - v0, u1 - u0)
    P = sum((v1 - v0) * (u1 - u0) for _, _, v0, v1, u0, u1 in windows)
    return CSACResult(
        loss=total / max(P, 1),
        inlier_map=inlier_map,
        fg_mask=fg_mask,
        fg_motion=refined[:K],
        bg_motion=refined[K:],
        fg_hypothesis=hypothesis[:K],
        bg_hypothesis=hypothesis[K:],
        box_index=torch.tensor([w[:2] for w in windows], dtype=torch.long, device=device).view(K, 2),
        fg_count=count[:K],
        bg_count=count[K:],
        num_pixels=P,
    )


def csac_loss(
    residual: torch.Tensor,
    depth: torch.Tensor,
    boxes: list[torch.Tensor],
    alpha: float = 30.0,
    beta: float = 0.2,
    num_hypotheses: int | None = DEFAULT_NUM_HYPOTHESES,
    generator: torch.Generator | None = None,
    eps: float = EPS,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    relative_floor: float = 0.0,
    fg_weight: torch.Tensor | None = None,
) -> CSACResult:
    """Algorithm 1 on every box of the batch at once, and Eq. 5 summed over fg and bg, per box pixel (L_mr).

    residual [B,3,H,W] (object motion field), depth [B,1,H,W], boxes: list of B tensors [N,4] (x1, y1, x2, y2).
    `num_hypotheses`: random hypotheses per set (drawn with `generator`), `None` = every vector (exhaustive,
    deterministic, ties to the lowest index); default `DEFAULT_NUM_HYPOTHESES`. `eps`: see `EPS`.
    `relative_floor`: see `relative_l1` (0 = the paper's Eq. 3). `fg_weight` [B,1,H,W] (a departure,
    `loss.mr_gate`; None = the paper): Eq. 5's foreground term of each pixel times its weight (detached: a
    weight, not trained; e.g. 0 where the residual does not explain the image better than the ego-motion
    alone). `chunk_size`: score entries computed at a time (memory, not the result). The hypothesis search runs without gradient; `loss` is differentiable in
    `residual` (not in depth: Otsu's split is a hard decision), and is 0 but attached to `residual` when no
    box has a pixel. Equal to `algorithm1` with the same arguments (and generator state).

    >>> depth = torch.full((1, 1, 4, 4), 10.0)
    >>> depth[..., 1:3, 1:3] = 2.0
    >>> field = torch.zeros(1, 3, 4, 4)
    >>> field[:, 2, 1:3, 1:3] = 1.0  # the example of `algorithm1`, the same result
    >>> result = csac_loss(field, depth, [torch.tensor([[0.0, 0.0, 4.0, 4.0]])], num_hypotheses=None)
    >>> result.fg_motion, result.bg_motion, round(float(result.loss), 4)
    (tensor([[0., 0., 1.]]), tensor([[0., 0., 0.]]), 0.0025)
    """
    _check_inputs(residual, depth, boxes, num_hypotheses, fg_weight)
    B, _, H, W = residual.shape
    px = box_pixels(boxes, H, W, residual.device)
    blocks = set_blocks(otsu_foreground(depth.reshape(-1).index_select(0, px.pixel), px), px)  # lines 3-5
    K, P, box_index = len(px.count), len(px.pixel), px.box_index
    del px  # the packed rows are in the blocks now: their memory goes back before the search
    nfg = blocks.fg_blocks  # blocks [0, nfg) hold the fg sets 0..K-1, the rest the bg sets K..2K-1
    block_image = box_index[:, 0].index_select(0, blocks.set_of % max(K, 1))[:, None]  # [nb, 1]
    index = vector_index(blocks.pixel, H, W, block_image)
    q = gather_vectors(residual, index)  # [nb, BLOCK, 3]
    present = blocks.present.to(q.dtype)  # [nb, BLOCK]: 1 on rows, 0 on padding
    with torch.no_grad():
        hypothesis_pixel, valid = draw_hypotheses(blocks, num_hypotheses, generator)  # lines 8-9
        hypotheses = gather_vectors(residual, vector_index(hypothesis_pixel, H, W))  # [S, M, 3]
        scores = hypothesis_scores(q, present, blocks.set_of, hypotheses, alpha, beta, eps, chunk_size, relative_floor)
        best_column = scores.masked_fill(~valid, float("-inf")).argmax(1)  # lines 12-13: the first best
        best = hypotheses.gather(1, best_column.view(-1, 1, 1).expand(-1, 1, 3)).squeeze(1)
        best = best * (blocks.count > 0)[:, None]
        own = block_scores(q, present, best[blocks.set_of], alpha, beta, eps, relative_floor)  # [nb, BLOCK]
        refined = refine(q, own, blocks.set_of, best)  # line 14
        # the inlier map scores every pixel under its box's fg hypothesis: fg blocks have it, bg blocks are scored
        bg_score = block_scores(q[nfg:], present[nfg:], best[blocks.set_of[nfg:] - K], alpha, beta, eps, relative_floor)
    sides = penalty_sides(magnitude(refined)[blocks.set_of][:, None], (blocks.set_of < K)[:, None], eps)
    weight = present  # Eq. 5's weight per entry: 1 on rows, 0 on padding, times fg_weight on the fg blocks
    if fg_weight is not None:
        weight = torch.cat([present[:nfg] * fg_weight.detach().reshape(-1)[blocks.pixel[:nfg]], present[nfg:]])
    loss = PenaltySum.apply(residual, index, q, *sides, weight, alpha, beta) / max(P, 1)  # line 17, Eq. 5
    inlier_map = residual.new_zeros(B * H * W)
    inlier_map.scatter_reduce_(0, blocks.pixel[:nfg].reshape(-1), own[:nfg].reshape(-1), "amax")
    inlier_map.scatter_reduce_(0, blocks.pixel[nfg:].reshape(-1), bg_score.reshape(-1), "amax")
    fg_mask = torch.zeros(B * H * W, dtype=torch.bool, device=residual.device)
    fg_mask.index_fill_(0, blocks.pixel[:nfg].reshape(-1), True)  # padding repeats a pixel of its own set
    count = blocks.count.view(2, K)
    return CSACResult(
        loss=loss,
        inlier_map=inlier_map.view(B, 1, H, W),
        fg_mask=fg_mask.view(B, 1, H, W),
        fg_motion=refined[:K],
        bg_motion=refined[K:],
        fg_hypothesis=best[:K],
        bg_hypothesis=best[K:],
        box_index=box_index,
        fg_count=count[0],
        bg_count=count[1],
        num_pixels=P,
    )


def motion_segmentation(
    result: CSACResult, threshold: float = 0.5, min_motion: float = 0.0, boxes: list[torch.Tensor] | None = None
) -> torch.Tensor:
    """§4.4: moving-object mask from the inlier scores of the best fg hypothesis -> bool [B,1,H,W].

    `min_motion` > 0 (needs the `boxes` given to `csac_loss`): only pixels inside a box whose refined fg motion
    has at least that magnitude count, so a box whose field shows no motion yields no moving pixel (with a zero
    field every pixel is an inlier of the zero hypothesis).

    >>> depth = torch.full((1, 1, 4, 4), 10.0)
    >>> depth[..., 1:3, 1:3] = 2.0
    >>> field = torch.zeros(1, 3, 4, 4)
    >>> field[:, 2, 1:3, 1:3] = 1.0  # the moving object of the `algorithm1` example
    >>> boxes = [torch.tensor([[0.0, 0.0, 4.0, 4.0]])]
    >>> result = csac_loss(field, depth, boxes, num_hypotheses=None)
    >>> motion_segmentation(result)[0, 0].int().tolist()  # the inliers of the fg motion (0, 0, 1)
    [[0, 0, 0, 0], [0, 1, 1, 0], [0, 1, 1, 0], [0, 0, 0, 0]]
    >>> bool(motion_segmentation(result, min_motion=2.0, boxes=boxes).any())  # the box moves 1 < 2: nothing
    False
    """
    seg = result.inlier_map > threshold
    if min_motion <= 0:
        return seg
    if boxes is None:
        raise ValueError("min_motion > 0 needs the boxes given to csac_loss")
    B, _, H, W = seg.shape
    px = box_pixels(boxes, H, W, seg.device)
    moving = magnitude(result.fg_motion) >= min_motion  # [K], K in the order of box_pixels
    allowed = torch.zeros(B * H * W, dtype=torch.bool, device=seg.device)
    allowed[px.pixel[moving[px.box]]] = True
    return seg & allowed.view(B, 1, H, W)

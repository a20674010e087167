"""Contrastive sample consensus (CSAC, paper §3.3, Algorithm 1, Eqs. 3-5) and motion segmentation from its inliers.

Inside every detection box the residual (object) motion vectors are split into a foreground set (near pixels)
and a background set (far pixels) by Otsu's method on depth (Assumption 1). For each set a RANSAC-like search
finds the motion most vectors agree with (Eq. 3 scores with the soft inlier count of Eq. 4), refines it as the
inlier-weighted mean, and the penalty of Eq. 5 pushes foreground magnitudes up to the refined foreground motion
and background magnitudes down to the refined background motion (Assumption 2: two groups, small and large).

How the batch is laid out (no Python loop over boxes or hypotheses):

- every pixel of every box is one row of a packed list of `P` box pixels, box after box, row-major inside a
  box (a pixel in two boxes is two rows); `P` is "the number of box pixels in the batch" that normalises
  the loss; Otsu's split runs on this list with one histogram per box;
- with K boxes, box `k` owns two sets, foreground `k` and background `K + k`; a counting sort (cumulative
  sums, no sort, no padding to the largest set) puts the rows of each set, in their order in the box, into
  blocks of `BLOCK` slots of one set (only the last block of a set is padded, and masked), so every per-set
  computation is a broadcast of one vector per block against `[blocks, BLOCK]` vectors, and the blocks of
  all foreground sets come before those of the background sets;
- motion vectors are gathered once from `residual` and kept axis by axis (`[3, ...]` storage seen as
  `[..., 3]`), so that the broadcasts of Eq. 3 read contiguous memory; the loss is one autograd node
  (`_PenaltySum`) whose backward adds the gradient of Eq. 5 axis by axis straight into that of `residual`;
- hypotheses are a dense `[sets, M]` table; the scores of a chunk of blocks are one `[blocks, M, BLOCK]`
  tensor, summed over the block (a batched mat-vec) and added to the block's set. Chunks bound the memory
  of that, the only quadratic part, to about `chunk_size` score entries at a time.

Conventions and edge cases (all finite, all differentiable in `residual`):

- boxes follow DESIGN §2 (pixel `(u, v)` is in the box when `x1 <= u < x2`, `y1 <= v < y2`), are clipped to
  the image, and boxes with no pixel left are skipped; a box with `x2 < x1` or `y2 < y1` is an error;
- relative distances divide by `|v_h|` per axis clamped to at least `EPS` (and Eq. 5 by `|v_bar|` clamped
  to `EPS`): `EPS = 1e-3` scene units (1 mm per frame on metric data), so an axis on which the hypothesis
  does not move measures the absolute difference in millimetres instead of dividing by zero;
- a box whose depths cannot be split (one pixel, or constant depth) is all foreground (Assumption 1: the box
  holds an object) with an empty background set; an empty set has no hypothesis, its refined vector is 0 and
  it adds nothing to the loss; a batch without box pixels has loss 0 (still attached to `residual`);
- all-zero motion: every hypothesis scores the same, the lowest index wins, refined vectors are 0;
- where boxes overlap, `inlier_map` and `fg_mask` take the maximum over the boxes covering a pixel;
- NaN or inf in `residual`, `depth` or `boxes` raises `ValueError`.

`num_hypotheses` default: the paper does not give it. `DEFAULT_NUM_HYPOTHESES` = 32 is taken from the measured
trade-off of `benchmarks/bench_csac.py` (loss spread over generator seeds and gap to the exhaustive search
against run time, 8 to 128 hypotheses): see the docstring of `csac_loss`.

On CUDA, `index_add_` sums with atomics, so two hypotheses whose scores tie to the last bit may be ordered
differently from run to run; identical hypotheses give identical refinements, so the result does not change.
The gradient's sums at pixels covered by two boxes (`scatter_add_`) may likewise differ in the last bit.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

EPS = 1e-3  # scene units: lower bound of |v_h| per axis (Eq. 3) and of |v_bar| (Eq. 5)
# sigmoid arguments are clamped to +-SIGMOID_LIMIT: beyond it the float32 sigmoid is 0 or 1 to within 2e-35,
# and CPU kernels take a slow overflow path for |z| > ~88 (6-10x slower per entry, measured)
SIGMOID_LIMIT = 80.0
OTSU_BINS = 256  # histogram bins of Otsu's method, as kornia.filters.otsu_threshold
BLOCK = 64  # query vectors per block of the score computation
DEFAULT_NUM_HYPOTHESES = 32  # chosen from the measurement in benchmarks/bench_csac.py (see csac_loss)
DEFAULT_CHUNK_SIZE = 2**17  # score entries ([blocks, hypotheses, BLOCK]) computed at a time (measured, see csac_loss)


# ----------------------------------------------------------------------------------------------
# The two functions of the paper's equations
# ----------------------------------------------------------------------------------------------


def inlier_score(x: torch.Tensor, alpha: float = 30.0, beta: float = 0.2) -> torch.Tensor:
    """Eq. 4, soft inlier count: `1 - sigmoid(alpha * (x - beta))` -> same shape as x.

    >>> inlier_score(torch.tensor([0.0, 0.2, 1.0]))  # beta = 0.2 is the half-way point
    tensor([9.9753e-01, 5.0000e-01, 3.7751e-11])
    """
    return scaled_inlier_score(alpha * x, alpha, beta)


def scaled_inlier_score(ax: torch.Tensor, alpha: float = 30.0, beta: float = 0.2) -> torch.Tensor:
    """Eq. 4 from `ax = alpha * x`: `sigmoid(alpha * beta - ax)` (= 1 - sigmoid(alpha * (x - beta)), no cancellation).

    Taking the distance already multiplied by alpha (`relative_l1(..., scale=alpha)`) saves a pass over the
    largest tensors of the module, the `[blocks, hypotheses, BLOCK]` scores. The argument is clamped to
    `SIGMOID_LIMIT` (see there): most vectors are outliers of most hypotheses, with arguments far below -88.
    """
    return torch.rsub(ax, alpha * beta).clamp_(-SIGMOID_LIMIT, SIGMOID_LIMIT).sigmoid_()


def relative_l1(
    v_h: torch.Tensor, v_q: torch.Tensor, eps: float = EPS, scale: float = 1.0, relative_floor: float = 0.0
) -> torch.Tensor:
    """Eq. 3 distance `|(v_h - v_q) / v_h|_1` (times `scale`): vectors [...,3] (broadcast) -> [...].

    Summed over the 3 translation axes, each axis divided by `max(|v_h|, eps)` of that axis (as a product with
    `scale` times its reciprocal, computed once per hypothesis: `v_h` is the small side of the broadcast).
    `relative_floor` > 0 (a departure, `loss.csac_relative_floor`): each axis is divided by at least
    `relative_floor * |v_h|` (the vector's norm), so an axis on which the hypothesis hardly moves does not turn
    millimetres of disagreement into outliers; 0 is the paper's Eq. 3.

    >>> v_h = torch.tensor([1.0, 0.0, 2.0])
    >>> relative_l1(v_h, torch.tensor([1.1, 0.0, 2.0]))  # 10 % off on x
    tensor(0.1000)
    >>> relative_l1(v_h, torch.tensor([1.0, 0.01, 2.0]))  # 1 cm on an axis the hypothesis does not move on
    tensor(10.0000)
    >>> relative_l1(v_h, torch.tensor([1.0, 0.01, 2.0]), relative_floor=0.3)  # that axis divided by 0.3 |v_h|
    tensor(0.0149)
    """
    denominator = v_h.abs()
    if relative_floor > 0:
        denominator = torch.maximum(denominator, relative_floor * magnitude(v_h)[..., None])
    inverse_scale = denominator.clamp_min(eps).reciprocal().mul_(scale)
    x = (v_h[..., 0] - v_q[..., 0]).abs_().mul_(inverse_scale[..., 0])
    for a in (1, 2):
        x.addcmul_((v_h[..., a] - v_q[..., a]).abs_(), inverse_scale[..., a])  # in place: no temporary
    return x


def magnitude(v: torch.Tensor) -> torch.Tensor:
    """Euclidean magnitude `|v|` of vectors [...,3] -> [...] (gradient 0 at the zero vector).

    `sqrt(max(v . v, tiny))`: the clamp makes the gradient 0 (not NaN) at the zero vector, whose magnitude is
    then `sqrt(tiny)` (1e-19 in float32) instead of 0. A sum of squares axis by axis, not
    `torch.linalg.vector_norm`, which reduces 3-vectors stored axis by axis (see `gather_vectors`) about 10x
    slower on CPU.
    """
    square = v[..., 0] * v[..., 0]
    for a in (1, 2):
        square.addcmul_(v[..., a], v[..., a])  # in place on a fresh tensor (autograd keeps v, not square)
    return square.clamp_min(torch.finfo(v.dtype).tiny).sqrt_()


# ----------------------------------------------------------------------------------------------
# Box pixels and the foreground mask (Algorithm 1, lines 1-5)
# ----------------------------------------------------------------------------------------------


@dataclass
class BoxPixels:
    """Every pixel of every (clipped, non-empty) box of a batch, as one packed list of `P` rows."""

    box_index: torch.Tensor  # [K,2] long: (image in the batch, index of the box in boxes[image])
    count: torch.Tensor  # [K] long: pixels of each box
    box: torch.Tensor  # [P] long: which of the K boxes a row belongs to
    pixel: torch.Tensor  # [P] long: flat index `b*H*W + v*W + u` of the row's pixel


def box_pixels(boxes: list[torch.Tensor], height: int, width: int, device: torch.device | str = "cpu") -> BoxPixels:
    """Clip boxes `(x1, y1, x2, y2)` (list of B tensors [N,4]) to the image and list their pixels, row-major.

    Pixel `(u, v)` is in a box when `x1 <= u < x2` and `y1 <= v < y2`; boxes with no pixel left are skipped.
    """
    rows, index = [], []
    for b, bx in enumerate(boxes):
        if not isinstance(bx, torch.Tensor):
            raise TypeError(f"boxes[{b}] must be a torch.Tensor [N,4], got {type(bx).__name__}")
        bx = bx.detach().to("cpu", torch.float64)
        bx = bx.reshape(0, 4) if bx.numel() == 0 else bx
        if bx.dim() != 2 or bx.shape[1] != 4:
            raise ValueError(f"boxes[{b}] must have shape [N,4] (x1, y1, x2, y2), got {list(bx.shape)}")
        if not torch.isfinite(bx).all():
            raise ValueError(f"boxes[{b}] contains NaN or inf")
        bad = (bx[:, 2] < bx[:, 0]) | (bx[:, 3] < bx[:, 1])
        if bad.any():
            i = int(bad.nonzero()[0])
            raise ValueError(f"boxes[{b}][{i}] = {bx[i].tolist()} is malformed: need x1 <= x2 and y1 <= y2")
        rows.append(bx)
        index.append(torch.stack([torch.full((len(bx),), b), torch.arange(len(bx))], 1))
    all_boxes = torch.cat(rows) if rows else torch.zeros(0, 4, dtype=torch.float64)
    box_index = torch.cat(index) if index else torch.zeros(0, 2, dtype=torch.long)
    u0 = all_boxes[:, 0].ceil().clamp(0, width).long()
    u1 = all_boxes[:, 2].ceil().clamp(0, width).long()
    v0 = all_boxes[:, 1].ceil().clamp(0, height).long()
    v1 = all_boxes[:, 3].ceil().clamp(0, height).long()
    keep = (u1 > u0) & (v1 > v0)
    box_index, u0, v0, w, h = box_index[keep], u0[keep], v0[keep], (u1 - u0)[keep], (v1 - v0)[keep]
    count = w * h
    # one entry per image row of every box (small), then every pixel of those rows, without integer division
    row_box = torch.repeat_interleave(torch.arange(len(count)), h)
    row = v0[row_box] + torch.arange(len(row_box)) - (torch.cumsum(h, 0) - h)[row_box]
    row_start = ((box_index[row_box, 0] * height + row) * width + u0[row_box]).to(device)
    row_len, count, box_index = w[row_box].to(device), count.to(device), box_index.to(device)
    P = int(count.sum())
    # consecutive pixels of an image row are +1 apart; the first of each row jumps from the end of the previous
    # row to its start: one cumulative sum of these steps gives every pixel (faster on CPU than repeat_interleave)
    first = torch.cumsum(row_len, 0) - row_len
    step = torch.ones(P, dtype=torch.long, device=device)
    step[first] = row_start - torch.cat([row_start.new_ones(1), row_start[:-1] + row_len[:-1]]) + 1
    pixel = step.cumsum_(0)
    box = torch.zeros(P, dtype=torch.long, device=device)  # the same trick: +1 at the first row of each box
    box[(torch.cumsum(count, 0) - count)[1:]] = 1
    box = box.cumsum_(0)
    return BoxPixels(box_index, count, box, pixel)


def per_row(table: torch.Tensor, px: BoxPixels) -> torch.Tensor:
    """Look up a per-box table [K,...] for every packed row -> [P,...]."""
    return table.index_select(0, px.box)


def otsu_foreground(depth: torch.Tensor, px: BoxPixels, bins: int = OTSU_BINS) -> torch.Tensor:
    """Algorithm 1, line 3 (FgMask): Otsu's split of each box's depths, foreground = nearer -> bool [P].

    depth [P]: the depth of every packed box pixel. The method and its conventions are those of
    `kornia.filters.otsu_threshold`: `bins` equal bins over each box's own [min, max], the split with the
    largest between-class variance among the splits after a non-empty bin, the first one on ties; a box that
    cannot be split (one pixel, constant depth) has no background, so it is all foreground here. kornia's
    function thresholds planes of one common size (an `[n, N]` row per plane); boxes differ in size, padding
    would put the pad values into the histograms, and one call per box is the Python loop this module avoids.
    So this is the same method on the packed layout, one histogram per box by `index_add_`; the tests check it
    against kornia box by box (foreground here = not kornia's `x > threshold`).
    """
    d, K = depth.detach(), len(px.count)
    lo = d.new_full((K,), float("inf")).scatter_reduce(0, px.box, d, "amin")
    hi = d.new_full((K,), float("-inf")).scatter_reduce(0, px.box, d, "amax")
    width = hi - lo
    width = torch.where(width > 0, width, torch.ones_like(width))
    lo_row = per_row(lo, px)
    # the bin of each row is floor(level)
    level = torch.sub(d, lo_row, out=lo_row).mul_(bins).div_(per_row(width, px)).clamp_(0, bins - 1)
    ones = d.new_ones(1).expand_as(d)  # a histogram by index_add_ (faster on CPU than bincount of int64)
    key = level.long().add_(px.box, alpha=bins)  # bin + bins * box
    hist = d.new_zeros(K * bins).index_add_(0, key, ones).view(K, bins)
    hist = hist / hist.sum(1, keepdim=True)
    bin_value = torch.arange(bins, device=d.device, dtype=d.dtype)
    w0 = torch.cumsum(hist, 1)[:, :-1]  # weight of the near class of the split after each bin
    s0 = torch.cumsum(hist * bin_value, 1)[:, :-1]
    w1 = hist.sum(1, keepdim=True) - w0
    s1 = (hist * bin_value).sum(1, keepdim=True) - s0
    valid = (w0 > 0) & (w1 > 0) & (hist[:, :-1] > 0)
    mean0 = s0 / torch.where(w0 > 0, w0, torch.ones_like(w0))
    mean1 = s1 / torch.where(w1 > 0, w1, torch.ones_like(w1))
    variance = torch.where(valid, w0 * w1 * (mean0 - mean1) ** 2, torch.full_like(w0, -1.0))
    best_variance, split = variance.max(1)
    split = torch.where(best_variance > 0, split, bins)  # no split: every bin is foreground
    return level < per_row((split + 1).to(d.dtype), px)  # floor(level) <= split


# ----------------------------------------------------------------------------------------------
# The fg/bg sets in blocks (Algorithm 1, lines 4-5)
# ----------------------------------------------------------------------------------------------


@dataclass
class Blocks:
    """Rows of sets in blocks of `BLOCK` slots of one set: set `s` fills slots `first[s]` .. `first[s] + count[s] - 1`.

    With K boxes, set `k` is the foreground of box k and set `K + k` its background, so the blocks of all
    foreground sets come first (`fg_blocks` of them) and every per-kind step works on a slice. The last block
    of a set is padded; padding slots repeat the set's first pixel (masked by `present` where it matters).
    """

    pixel: torch.Tensor  # [nb, BLOCK] long: flat pixel `b*H*W + v*W + u` of each slot
    present: torch.Tensor  # [nb, BLOCK] bool: False on padding
    set_of: torch.Tensor  # [nb] long: set of each block
    count: torch.Tensor  # [S] long: rows of each set (S = 2K)
    first: torch.Tensor  # [S] long: slot of the first row of each set (slots = blocks.pixel.view(-1))

    @property
    def fg_blocks(self) -> int:
        """Number of blocks of the foreground sets (blocks `[0, fg_blocks)`; the background sets follow)."""
        return int(self.first[len(self.count) // 2]) // BLOCK if len(self.count) else 0


def block_grid(count: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Blocks for sets of `count` [S] rows -> (set of each block [nb], rows of its set before each block [nb],
    present [nb, BLOCK], first slot of each set [S])."""
    n_blocks = (count + BLOCK - 1) // BLOCK
    first_block = torch.cumsum(n_blocks, 0) - n_blocks
    set_of = torch.repeat_interleave(torch.arange(len(count), device=count.device), n_blocks)
    before = (torch.arange(len(set_of), device=count.device) - first_block[set_of]) * BLOCK
    filled = count[set_of] - before  # rows in each block (BLOCK, or fewer in the last block of its set)
    present = torch.arange(BLOCK, device=count.device) < filled[:, None]
    return set_of, before, present, first_block * BLOCK


def set_blocks(is_fg: torch.Tensor, px: BoxPixels) -> Blocks:
    """Algorithm 1, lines 4-5: the foreground and background motion sets of every box, in blocks.

    The rows of each set keep their order in the box (a stable counting sort, by one cumulative sum): a row's
    slot is its set's first slot plus the number of earlier rows of its set in the box. Sets: fg of box k is
    set k, bg of box k is set K + k.
    """
    K, P = len(px.count), len(is_fg)
    upto = is_fg.long().cumsum_(0)  # [P] fg rows up to and including each row
    start = torch.cumsum(px.count, 0) - px.count  # [K] first row of each box (boxes are never empty)
    fg_before = upto[start] - is_fg[start].long()  # fg rows before each box
    fg_count = upto[start + px.count - 1] - fg_before
    count = torch.cat([fg_count, px.count - fg_count])
    set_of, _, present, first = block_grid(count)
    # row i of box k: fg slot first[k] + (upto[i] - fg_before[k]) - 1 (its rank among the box's fg rows), bg slot
    # first[K + k] + (i - start[k]) - (upto[i] - fg_before[k]) (its rank among the box's bg rows)
    bg_slot = torch.arange(P, device=is_fg.device).add_((first[K:] - start + fg_before).index_select(0, px.box))
    bg_slot.sub_(upto)
    fg_slot = upto.add_((first[:K] - fg_before - 1).index_select(0, px.box))  # upto is not needed any more
    slot = torch.where(is_fg, fg_slot, bg_slot, out=fg_slot)
    pixel = px.pixel.new_empty(present.numel()).scatter_(0, slot, px.pixel).view_as(present)
    # padding (only in the last block of a set, not written above) repeats the set's first pixel: a scatter over
    # whole fg blocks then touches fg pixels only
    filled = count > 0
    last_block = (first + count - 1).div(BLOCK, rounding_mode="floor")[filled]
    pixel[last_block] = torch.where(present[last_block], pixel[last_block], pixel.view(-1)[first[filled]][:, None])
    return Blocks(pixel, present, set_of, count, first)


def vector_index(pixel: torch.Tensor, height: int, width: int, image: torch.Tensor | None = None) -> torch.Tensor:
    """Where the vector of each flat pixel `b*H*W + v*W + u` [...] starts in `residual.view(-1)` -> long [...].

    Axis 0 of pixel `(b, v, u)` of a `[B,3,H,W]` field is at `b*3*H*W + v*W + u`; axis `a` is `a*H*W` further.
    `image`: the image `b` of each pixel (broadcast against `pixel`) where the caller knows it (one per block),
    which saves an integer division per pixel.
    """
    image = pixel // (height * width) if image is None else image
    return torch.add(pixel, image, alpha=2 * height * width)


def gather_vectors(residual: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """The motion vectors of residual [B,3,H,W] at `index = vector_index(...)` [...] -> [...,3], no gradient.

    Three gathers with one index (an offset view per axis), stored axis by axis (a view of a `[3, ...]`
    tensor), so that each `v[..., a]` is contiguous: the broadcasts of Eq. 3 run over contiguous memory. The
    loss takes its gradient to `residual` itself (`scatter_vectors_`, in `_PenaltySum`).
    """
    plane = residual.shape[2] * residual.shape[3]
    flat, axis0 = residual.detach().reshape(-1), index.reshape(-1)
    out = residual.new_empty(3, len(axis0))
    for a in range(3):
        torch.index_select(flat[a * plane :], 0, axis0, out=out[a])
    return out.view(3, *index.shape).movedim(0, -1)


def scatter_vectors_(out: torch.Tensor, index: torch.Tensor, values: Callable[[int], torch.Tensor]) -> torch.Tensor:
    """The adjoint of `gather_vectors`: adds `values(a)` [...] to axis `a` of the vectors at `index` of
    `out` [B,3,H,W], in place (a pixel gathered twice gets both) -> out.

    `values` gives one axis at a time, so that a gradient `dL/dv_q` never exists as a whole `[..., 3]` tensor.
    """
    plane, flat, axis0 = out.shape[2] * out.shape[3], out.view(-1), index.reshape(-1)
    for a in range(3):  # scatter_add_: the same sums as index_add_, faster on CPU (measured 0.8 vs 1.4 ms)
        flat[a * plane :].scatter_add_(0, axis0, values(a).reshape(-1))
    return out


def select_blocks(v: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """`v[index]` for vectors [n,...,3] stored axis by axis (as `gather_vectors` gives), keeping that storage."""
    return v.movedim(-1, 0)[:, index].movedim(0, -1)


# ----------------------------------------------------------------------------------------------
# Hypotheses, scores and refinement (Algorithm 1, lines 6-16), without gradient
# ----------------------------------------------------------------------------------------------


def _uniform_index(count: torch.Tensor, size: tuple[int, ...], generator: torch.Generator | None) -> torch.Tensor:
    """Uniform random integers in [0, count) for each entry of `count` [S] -> [S, *size] (0 where count is 0)."""
    device = generator.device if generator is not None else count.device
    u = torch.rand((len(count), *size), generator=generator, device=device).to(count.device)
    top = count.view(-1, *([1] * len(size)))
    return torch.minimum((u * top).long(), (top - 1).clamp_min(0))


def _slot_pixel(blocks: Blocks, set_index: torch.Tensor, local: torch.Tensor) -> torch.Tensor:
    """Pixel of row `local` of set `set_index` (same shapes) -> long, same shape (clamped to the slots)."""
    slot = blocks.first.index_select(0, set_index.reshape(-1)).view_as(set_index) + local
    return blocks.pixel.view(-1)[slot.clamp(max=max(blocks.pixel.numel() - 1, 0))]


def draw_hypotheses(
    blocks: Blocks, num_hypotheses: int | None, generator: torch.Generator | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Algorithm 1, line 9: hypotheses of every set -> (pixel of each hypothesis [S,M], valid [S,M]).

    `num_hypotheses` draws per set, uniformly with replacement (each iteration of the loop draws anew);
    `None` takes every vector of the set once, in order (M = the largest set; missing ones are invalid).
    """
    count = blocks.count
    if num_hypotheses is None:
        largest = max(int(count.max()) if len(count) else 0, 1)
        local = torch.arange(largest, device=count.device).expand(len(count), -1)
        valid = local < count[:, None]
    else:
        local = _uniform_index(count, (num_hypotheses,), generator)
        valid = (count > 0)[:, None].expand_as(local)
    sets = torch.arange(len(count), device=count.device)[:, None].expand_as(local)
    return _slot_pixel(blocks, sets, local), valid


def draw_queries(blocks: Blocks, num_queries: int, generator: torch.Generator | None = None) -> Blocks:
    """Query vectors for an estimate of the Eq. 3 sums, in blocks of their own -> Blocks.

    Sets larger than `num_queries` are scored on `num_queries` vectors drawn uniformly with replacement (an
    unbiased estimate of the mean inlier score, which ranks the hypotheses of a set as the exact sum does,
    in expectation); smaller sets use every vector.
    """
    count = blocks.count.clamp(max=num_queries)
    set_of, before, present, first = block_grid(count)
    place = before[:, None] + torch.arange(BLOCK, device=count.device)  # [nb, BLOCK] row of its set in each slot
    set_size = blocks.count[set_of][:, None].expand_as(place)[present]  # one entry per query, grouped by set
    drawn = torch.where(set_size > num_queries, _uniform_index(set_size, (), generator), place[present])
    local = place.masked_scatter(present, drawn)
    pixel = _slot_pixel(blocks, set_of[:, None].expand_as(place), local)
    return Blocks(pixel, present, set_of, count, first)


def hypothesis_scores(
    q: torch.Tensor,
    present: torch.Tensor,
    block_set: torch.Tensor,
    hypotheses: torch.Tensor,
    alpha: float,
    beta: float,
    eps: float = EPS,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    relative_floor: float = 0.0,
) -> torch.Tensor:
    """Eq. 3 and Algorithm 1, lines 10-11: the score `S_i` of every hypothesis of every set -> [S,M].

    q [nb,BLOCK,3] query vectors in blocks of one set, present [nb,BLOCK] (bool, or 0/1 in q's dtype), block_set
    [nb], hypotheses [S,M,3] (both fastest stored axis by axis, as `gather_vectors` gives them). A chunk of
    blocks is scored as one `[blocks, M, BLOCK]` tensor (alpha folded into the distance, see
    `scaled_inlier_score`), summed over BLOCK (a batched mat-vec) and added to its sets.
    """
    S, M, _ = hypotheses.shape
    weight = present.to(q.dtype).unsqueeze(-1)  # [nb, BLOCK, 1]: 0 on padding
    per_block_hypotheses = select_blocks(hypotheses, block_set)  # [nb, M, 3]
    scores = q.new_zeros(S, M)
    step = max(1, chunk_size // (M * BLOCK))
    for lo in range(0, len(block_set), step):
        h, v = per_block_hypotheses[lo : lo + step, :, None, :], q[lo : lo + step, None, :, :]
        ax = relative_l1(h, v, eps, alpha, relative_floor)
        per_block = torch.bmm(scaled_inlier_score(ax, alpha, beta), weight[lo : lo + step]).squeeze(-1)  # sum over BLOCK
        scores.index_add_(0, block_set[lo : lo + step], per_block)
    return scores


def block_scores(
    q: torch.Tensor, present: torch.Tensor, hypothesis: torch.Tensor, alpha: float, beta: float, eps: float = EPS,
    relative_floor: float = 0.0,
) -> torch.Tensor:
    """Eqs. 3-4: the inlier score of every vector of a block under one hypothesis per block -> [nb,BLOCK].

    q [nb,BLOCK,3], present [nb,BLOCK] (scores 0 on padding), hypothesis [nb,3].
    """
    ax = relative_l1(hypothesis[:, None, :], q, eps, alpha, relative_floor)
    return scaled_inlier_score(ax, alpha, beta).mul_(present)


def refine(q: torch.Tensor, weight: torch.Tensor, block_set: torch.Tensor, best: torch.Tensor) -> torch.Tensor:
    """Algorithm 1, line 14 (RefineVec): the inlier-score-weighted mean of each set -> [S,3].

    q [nb,BLOCK,3] the vectors of each set in blocks, weight [nb,BLOCK] their scores under the set's best
    hypothesis (0 on padding), best [S,3]. A set whose weights are all 0 (empty, or extreme alpha, beta)
    keeps its hypothesis.
    """
    S = len(best)
    total = best.new_zeros(S).index_add_(0, block_set, weight.sum(1))
    per_block = torch.stack([(q[..., a] * weight).sum(1) for a in range(3)], 1)  # [nb,3]: sum of w q per block
    weighted = best.new_zeros(S, 3).index_add_(0, block_set, per_block)
    mean = weighted / total.clamp_min(torch.finfo(best.dtype).tiny)[:, None]
    return torch.where((total > 0)[:, None], mean, best)


# ----------------------------------------------------------------------------------------------
# The penalty (Eq. 5) and the whole loss
# ----------------------------------------------------------------------------------------------


def _eq5(
    v: torch.Tensor, m_bar: torch.Tensor, side: torch.Tensor, alpha: float, beta: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Eq. 5 per vector and the factor of its gradient -> (p [...], slope [...]), dp/dv_q = p (1 - p) slope v_q.

    With m = |v_q|, gap = side * (|v_bar| - m) and p = sigmoid(alpha * (max(gap, 0) - beta)) = 1 - F(gap):
    dp/dv_q = -alpha * p * (1 - p) * side * [gap >= 0] * v_q / m, so slope = -alpha * side * [gap >= 0] / m (0
    where the hinge is closed; at v_q = 0, m is tiny and v_q = 0, so the gradient is 0). z = alpha * (gap - beta)
    takes one pass (`side`, `m_bar` are small broadcasts) and p = sigmoid(max(z, -alpha * beta)), the hinge moved
    inside: the same value, and no 1 - F cancellation (z is also clamped to `SIGMOID_LIMIT` above, where p = 1 in
    float32 anyway).
    """
    m = magnitude(v)
    scale = side * alpha
    z = torch.addcmul(scale * m_bar - alpha * beta, scale, m, value=-1.0)  # alpha * (gap - beta)
    slope = torch.where(z >= -alpha * beta, -scale, 0.0).div_(m)  # gap >= 0: the hinge is open
    return z.clamp_(-alpha * beta, max(SIGMOID_LIMIT, -alpha * beta)).sigmoid_(), slope


def _eq5_coefficient(p: torch.Tensor, slope: torch.Tensor, grad: torch.Tensor) -> torch.Tensor:
    """`grad * dp/dv_q / v_q` = grad * p (1 - p) * slope (chain rule through `_eq5`) -> [...]."""
    return torch.addcmul(p, p, p, value=-1.0).mul_(slope).mul_(grad)


class _Eq5Penalty(torch.autograd.Function):
    """Eq. 5 per vector with its gradient in closed form (`_eq5`): a few passes instead of autograd's ~15 steps."""

    @staticmethod
    def forward(ctx, v: torch.Tensor, m_bar: torch.Tensor, side: torch.Tensor, alpha: float, beta: float):
        p, slope = _eq5(v, m_bar, side, alpha, beta)
        ctx.save_for_backward(v, p, slope)
        return p

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        v, p, slope = ctx.saved_tensors
        coef = _eq5_coefficient(p, slope, grad)
        return torch.mul(v, coef.unsqueeze(-1)).sum_to_size(v.shape), None, None, None, None


class _PenaltySum(torch.autograd.Function):
    """`sum_q weight_q * Eq. 5(v_q)` with `v_q` gathered from `residual` at `index`, differentiable in `residual`.

    The value of `(weight * contrastive_penalty(v, ...)).sum()`, as one autograd node whose backward adds
    `dL/dv_q` axis by axis straight into the gradient of `residual` (`scatter_vectors_`): the `[..., 3]` gradient
    of the gathered vectors and the weighted gradient of the penalties are never formed (on CPU these fresh
    tensors cost page faults as well as passes).
    """

    @staticmethod
    def forward(ctx, residual, index, v, m_bar, side, weight, alpha: float, beta: float):
        p, slope = _eq5(v, m_bar, side, alpha, beta)
        ctx.save_for_backward(index, v, _eq5_coefficient(p, slope, weight))  # one tensor kept instead of three
        ctx.residual_shape = residual.shape
        return torch.dot(p.reshape(-1), weight.reshape(-1))

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        index, v, coef = ctx.saved_tensors
        coef = coef * grad
        out = v.new_zeros(ctx.residual_shape)
        return scatter_vectors_(out, index, lambda a: v[..., a] * coef), None, None, None, None, None, None, None


def _penalty_sides(
    refined_magnitude: torch.Tensor, is_fg: torch.Tensor, eps: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """`|v_bar|` detached and `side` = +-1 / max(|v_bar|, eps) of Eq. 5 (fg: (|v_f| - |v_q|)/|v_f|, bg: the opposite)."""
    m_bar = refined_magnitude.detach()
    return m_bar, torch.where(is_fg, 1.0, -1.0) / m_bar.clamp_min(eps)


def contrastive_penalty(
    v: torch.Tensor, refined_magnitude: torch.Tensor, is_fg: torch.Tensor, alpha: float, beta: float, eps: float = EPS
) -> torch.Tensor:
    """Eq. 5 per vector: `1 - F(max(0, (|v_f| - |v_q|)/|v_f|))` on fg, `1 - F(max(0, (|v_q| - |v_b|)/|v_b|))` on bg.

    v [...,3] (differentiable), refined_magnitude [...] `|v_bar|` of each vector's set (detached here, clamped
    to at least `eps` in the denominator), is_fg [...] (both broadcast against `v[..., 0]`) -> [...].
    """
    return _Eq5Penalty.apply(v, *_penalty_sides(refined_magnitude, is_fg, eps), alpha, beta)


@dataclass
class CSACResult:
    """Output of `csac_loss`. Boxes are numbered k = 0..K-1 in batch order, skipping boxes empty after clipping."""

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


def _check_inputs(residual: torch.Tensor, depth: torch.Tensor, boxes: list[torch.Tensor]) -> None:
    if not isinstance(residual, torch.Tensor) or residual.dim() != 4 or residual.shape[1] != 3:
        raise ValueError(f"residual must be a tensor [B,3,H,W], got {getattr(residual, 'shape', type(residual))}")
    B, _, H, W = residual.shape
    if not isinstance(depth, torch.Tensor) or tuple(depth.shape) != (B, 1, H, W):
        raise ValueError(f"depth must be a tensor [{B},1,{H},{W}], got {getattr(depth, 'shape', type(depth))}")
    if not residual.is_floating_point() or not depth.is_floating_point():
        raise ValueError("residual and depth must be floating-point tensors")
    for name, x in (("residual", residual), ("depth", depth)):
        # a finite sum (one pass, no temporary) proves every value finite; otherwise check value by value
        if not torch.isfinite(x.sum()) and not torch.isfinite(x).all():
            raise ValueError(f"{name} contains NaN or inf")
    if not isinstance(boxes, (list, tuple)) or len(boxes) != B:
        raise ValueError(f"boxes must be a list of {B} tensors [N,4] (one per image)")


def csac_loss(
    residual: torch.Tensor,
    depth: torch.Tensor,
    boxes: list[torch.Tensor],
    alpha: float = 30.0,
    beta: float = 0.2,
    num_hypotheses: int | None = DEFAULT_NUM_HYPOTHESES,
    generator: torch.Generator | None = None,
    num_queries: int | None = None,
    eps: float = EPS,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    relative_floor: float = 0.0,
) -> CSACResult:
    """Algorithm 1 on every box of the batch at once, and Eq. 5 summed over fg and bg, per box pixel (L_mr).

    residual [B,3,H,W] (object motion field), depth [B,1,H,W], boxes: list of B tensors [N,4] (x1, y1, x2, y2).
    `num_hypotheses`: random hypotheses per set (drawn with `generator`), `None` = every vector (exhaustive,
    deterministic, ties to the lowest index). `relative_floor`: see `relative_l1` (0 = the paper's Eq. 3). `num_queries`: score each hypothesis on that many random
    vectors of the set instead of all (an approximation of Eq. 3; refinement, inlier map and loss always use
    every vector); `None` = exact. The hypothesis search runs without gradient; `loss` is differentiable in
    `residual` (not in depth: Otsu's split is a hard decision).

    Default `num_hypotheses = 32` (the paper does not give it): the knee of the trade-off between the loss's
    dependence on the draw and time. Measured by benchmarks/bench_csac.py on 5 scenes of 4 images x 8
    car-like boxes at 416x128, 40 seeds each (relative std of the loss, mean relative gap to the exhaustive
    loss, CPU time of forward + backward relative to 32 hypotheses, median of paired rounds, 1 thread, range
    of three runs): 8: 8.7 %, 13.8 %, 0.62-0.64; 16: 6.3 %, 7.1 %, 0.74-0.75; 32: 3.0 %, 3.4 %, 1; 64: 2.0 %,
    2.2 %, 1.46-1.50; 128: 1.3 %, 1.5 %, 2.29-2.46. From 16 to 32 the spread halves for about 1.35x the time;
    from 32 to 64 it falls by only a third for about 1.5x the time.

    `num_queries` is not recommended for training: on one such scene it changes the chosen hypothesis of
    52-86 % of the sets and the loss by 18-39 % (256 down to 32 queries), for about 2x speed on CPU.
    `chunk_size` default 2^17: 27.7 ms at 416x128 against 30.5 (2^16) and 28.8 (2^18); 127.8 ms at 832x256,
    2^18 and 2^19 within 0.5 % of it (forward + backward, exact scores, median of 12, 1 thread).
    """
    _check_inputs(residual, depth, boxes)
    if num_hypotheses is not None and num_hypotheses < 1:
        raise ValueError(f"num_hypotheses must be a positive int or None, got {num_hypotheses}")
    if num_queries is not None and num_queries < 1:
        raise ValueError(f"num_queries must be a positive int or None, got {num_queries}")
    B, _, H, W = residual.shape
    px = box_pixels(boxes, H, W, residual.device)
    blocks = set_blocks(otsu_foreground(depth.reshape(-1).index_select(0, px.pixel), px), px)
    K, P, box_index = len(px.count), len(px.pixel), px.box_index
    del px  # the packed rows are in the blocks now: their memory goes back before the search
    nfg = blocks.fg_blocks  # blocks [0, nfg) hold the fg sets 0..K-1, the rest the bg sets K..2K-1
    block_image = box_index[:, 0].index_select(0, blocks.set_of % max(K, 1))[:, None]  # [nb, 1]
    index = vector_index(blocks.pixel, H, W, block_image)
    q = gather_vectors(residual, index)  # [nb, BLOCK, 3]
    present = blocks.present.to(q.dtype)  # [nb, BLOCK]: 1 on rows, 0 on padding
    with torch.no_grad():
        hypothesis_pixel, valid = draw_hypotheses(blocks, num_hypotheses, generator)
        hypotheses = gather_vectors(residual, vector_index(hypothesis_pixel, H, W))  # [S, M, 3]
        query_vectors, query_present, query_set = q, present, blocks.set_of  # exact: every vector of the set
        if num_queries is not None:
            query_blocks = draw_queries(blocks, num_queries, generator)
            query_vectors = gather_vectors(residual, vector_index(query_blocks.pixel, H, W))
            query_present, query_set = query_blocks.present, query_blocks.set_of
        scores = hypothesis_scores(
            query_vectors, query_present, query_set, hypotheses, alpha, beta, eps, chunk_size, relative_floor
        )
        best_column = scores.masked_fill(~valid, float("-inf")).argmax(1)
        best = hypotheses.gather(1, best_column.view(-1, 1, 1).expand(-1, 1, 3)).squeeze(1)
        best = best * (blocks.count > 0)[:, None]
        own = block_scores(q, present, best[blocks.set_of], alpha, beta, eps, relative_floor)  # [nb, BLOCK]
        refined = refine(q, own, blocks.set_of, best)
        # the inlier map scores every pixel under its box's fg hypothesis: fg blocks have it, bg blocks are scored
        bg_score = block_scores(q[nfg:], present[nfg:], best[blocks.set_of[nfg:] - K], alpha, beta, eps, relative_floor)
    sides = _penalty_sides(magnitude(refined)[blocks.set_of][:, None], (blocks.set_of < K)[:, None], eps)
    loss = _PenaltySum.apply(residual, index, q, *sides, present, alpha, beta) / max(P, 1)  # 0 if no box pixel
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

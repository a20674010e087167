"""The fast path of CSAC (`csac.csac_loss`): Algorithm 1 on every box of a batch at once, no Python loop over boxes.

`csac.algorithm1` is the same computation written as the paper's loop, box by box; the tests hold the two
equal. This module holds the data layout and the kernels that make the batched version fast:

- every pixel of every box is one row of a packed list of `P` box pixels (`box_pixels`), box after box,
  row-major inside a box (a pixel in two boxes is two rows); `P` is "the number of box pixels in the batch"
  that normalises the loss; Otsu's split runs on this list with one histogram per box (`otsu_foreground`);
- with K boxes, box `k` owns two sets, foreground `k` and background `K + k`; a counting sort (cumulative
  sums, no sort, no padding to the largest set) puts the rows of each set, in their order in the box, into
  blocks of `BLOCK` slots of one set (only the last block of a set is padded, and masked), so every per-set
  computation is a broadcast of one vector per block against `[blocks, BLOCK]` vectors, and the blocks of
  all foreground sets come before those of the background sets (`set_blocks`);
- motion vectors are gathered once from `residual` and kept axis by axis (`[3, ...]` storage seen as
  `[..., 3]`), so that the broadcasts of Eq. 3 read contiguous memory (`gather_vectors`); the loss is one
  autograd node (`PenaltySum`) whose backward adds the gradient of Eq. 5 axis by axis straight into that of
  `residual`;
- hypotheses are a dense `[sets, M]` table; the scores of a chunk of blocks are one `[blocks, M, BLOCK]`
  tensor, summed over the block (a batched mat-vec) and added to the block's set (`hypothesis_scores`).
  Chunks bound the memory of that, the only quadratic part, to about `chunk_size` score entries at a time.

Eqs. 3-4 appear here fused (`scaled_relative_l1`, `scaled_inlier_score`: alpha folded into the distance, in
place); `csac.relative_l1` and `csac.inlier_score` are the same formulas as the paper writes them. The CPU
measurements behind the choices here (chunk size, sigmoid clamp, scatter vs index_add) are in the docstring of
benchmarks/bench_csac.py.

On CUDA, `index_add_` sums with atomics, so two hypotheses whose scores tie to the last bit may be ordered
differently from run to run; identical hypotheses give identical refinements, so the result does not change.
The gradient's sums at pixels covered by two boxes (`scatter_add_`) may likewise differ in the last bit.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from dacsac_lite.shapes import check_shape

# sigmoid arguments are clamped to +-SIGMOID_LIMIT: beyond it the float32 sigmoid is 0 or 1 to within 2e-35,
# and CPU kernels take a slow overflow path for |z| > ~88
SIGMOID_LIMIT = 80.0
OTSU_BINS = 256  # histogram bins of Otsu's method, as kornia.filters.otsu_threshold
BLOCK = 64  # vectors per block of the score computation
DEFAULT_CHUNK_SIZE = 2**17  # score entries ([blocks, hypotheses, BLOCK]) computed at a time


# ----------------------------------------------------------------------------------------------
# Eqs. 3-4 fused, and magnitudes
# ----------------------------------------------------------------------------------------------


def scaled_inlier_score(ax: torch.Tensor, alpha: float, beta: float) -> torch.Tensor:
    """Eq. 4 from `ax = alpha * x`: `sigmoid(alpha * beta - ax)` (= `csac.inlier_score(x)`) -> same shape as ax.

    Taking the distance already multiplied by alpha (`scaled_relative_l1(..., scale=alpha)`) saves a pass over
    the largest tensors of the module, the `[blocks, hypotheses, BLOCK]` scores. The argument is clamped to
    `SIGMOID_LIMIT` (see there): most vectors are outliers of most hypotheses, with arguments far below -88.
    """
    return torch.rsub(ax, alpha * beta).clamp_(-SIGMOID_LIMIT, SIGMOID_LIMIT).sigmoid_()


def relative_denominator(v_h: torch.Tensor, eps: float, relative_floor: float = 0.0) -> torch.Tensor:
    """Eq. 3's per-axis denominator `max(|v_h|, relative_floor * ||v_h||, eps)`: [...,3] -> [...,3].

    `relative_floor` 0 is the paper's `|v_h|` (floored at `eps`); see `csac.relative_l1`.
    """
    denominator = v_h.abs()
    if relative_floor > 0:
        denominator = torch.maximum(denominator, relative_floor * magnitude(v_h)[..., None])
    return denominator.clamp_min(eps)


def scaled_relative_l1(
    v_h: torch.Tensor, v_q: torch.Tensor, eps: float, scale: float, relative_floor: float = 0.0
) -> torch.Tensor:
    """Eq. 3 distance times `scale` (= `scale * csac.relative_l1(v_h, v_q, eps, relative_floor)`): [...,3] -> [...].

    Each axis is multiplied by `scale` times the reciprocal of its denominator, computed once per hypothesis
    (`v_h` is the small side of the broadcast), and the three axes are summed in place (no temporary).
    """
    inverse_scale = relative_denominator(v_h, eps, relative_floor).reciprocal().mul_(scale)
    x = (v_h[..., 0] - v_q[..., 0]).abs_().mul_(inverse_scale[..., 0])
    for a in (1, 2):
        x.addcmul_((v_h[..., a] - v_q[..., a]).abs_(), inverse_scale[..., a])  # in place: no temporary
    return x


def magnitude(v: torch.Tensor) -> torch.Tensor:
    """Euclidean magnitude `|v|` of vectors [...,3] -> [...] (gradient 0 at the zero vector).

    `sqrt(max(v . v, tiny))`: the clamp makes the gradient 0 (not NaN) at the zero vector, whose magnitude is
    then `sqrt(tiny)` (1e-19 in float32) instead of 0. A sum of squares axis by axis, not
    `torch.linalg.vector_norm`, which reduces 3-vectors stored axis by axis (see `gather_vectors`) much
    slower on CPU.
    """
    square = v[..., 0] * v[..., 0]
    for a in (1, 2):
        square.addcmul_(v[..., a], v[..., a])  # in place on a fresh tensor (autograd keeps v, not square)
    return square.clamp_min(torch.finfo(v.dtype).tiny).sqrt_()


# ----------------------------------------------------------------------------------------------
# Box pixels and the foreground mask (Algorithm 1, lines 1-3)
# ----------------------------------------------------------------------------------------------


def checked_boxes(boxes: list[torch.Tensor]) -> list[torch.Tensor]:
    """The boxes `(x1, y1, x2, y2)` (list of B tensors [N,4]) as float64 CPU tensors, after checking them.

    A box that is not [N,4], holds NaN or inf, or has `x2 < x1` or `y2 < y1` is an error.
    """
    checked = []
    for b, bx in enumerate(boxes):
        if isinstance(bx, torch.Tensor) and bx.numel() == 0:
            bx = bx.reshape(0, 4)  # no box, whatever the shape (e.g. `torch.zeros(0)`)
        check_shape(bx, "N,4", f"boxes[{b}]")
        bx = bx.detach().to("cpu", torch.float64)
        if not torch.isfinite(bx).all():
            raise ValueError(f"boxes[{b}] contains NaN or inf")
        bad = (bx[:, 2] < bx[:, 0]) | (bx[:, 3] < bx[:, 1])
        if bad.any():
            i = int(bad.nonzero()[0])
            raise ValueError(f"boxes[{b}][{i}] = {bx[i].tolist()} is malformed: need x1 <= x2 and y1 <= y2")
        checked.append(bx)
    return checked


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
    rows = checked_boxes(boxes)
    index = [torch.stack([torch.full((len(bx),), b), torch.arange(len(bx))], 1) for b, bx in enumerate(rows)]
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


def owned_rows(px: BoxPixels, num_pixels: int, depth: torch.Tensor | None = None) -> torch.Tensor:
    """Which packed rows own their pixel -> bool [P]: a pixel in several boxes belongs to the largest of them
    (the nearer object occludes the farther, smaller one), between boxes of one size to the later one.
    `num_pixels`: B*H*W, the length of the flat pixel index. `depth` [P] (the rows' depths; `model.box_owner`
    "depth"): a pixel belongs to the box whose foreground depth is nearest its own (`depth_distance`), the
    size rule breaking ties."""
    K = len(px.count)
    key = px.count[px.box] * max(K, 1) + px.box
    if depth is not None:
        distance = depth_distance(depth, px)
        nearest = distance.new_full((num_pixels,), float("inf")).scatter_reduce(0, px.pixel, distance, "amin")
        key = torch.where(distance == nearest[px.pixel], key, -1)
    owner = torch.full((num_pixels,), -1, dtype=torch.long, device=px.pixel.device)
    return (key >= 0) & (key == owner.scatter_reduce(0, px.pixel, key, "amax")[px.pixel])


def box_mean(values: torch.Tensor, weight: torch.Tensor, box: torch.Tensor, num_boxes: int) -> torch.Tensor:
    """Weighted mean of `values` [P] per box: weight [P] (>= 0), box [P] (< num_boxes) -> [num_boxes] (0: no weight)."""
    total = values.new_zeros(num_boxes).index_add(0, box, weight * values)
    return total / values.new_zeros(num_boxes).index_add(0, box, weight).clamp_min(1e-12)


def depth_distance(depth: torch.Tensor, px: BoxPixels) -> torch.Tensor:
    """|log d_p - mean log depth of its box's Otsu foreground| of every packed row: depth [P] (> 0) -> [P]."""
    check_shape(depth, "P", "depth", {"P": len(px.pixel)})
    log_depth = depth.detach().clamp_min(1e-6).log()
    fg = otsu_foreground(depth.detach(), px).to(log_depth.dtype)
    return (log_depth - box_mean(log_depth, fg, px.box, len(px.count))[px.box]).abs()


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


def block_grid(count: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Blocks for sets of `count` [S] rows -> (set of each block [nb], present [nb,BLOCK], first slot of each set [S])."""
    n_blocks = (count + BLOCK - 1) // BLOCK
    first_block = torch.cumsum(n_blocks, 0) - n_blocks
    set_of = torch.repeat_interleave(torch.arange(len(count), device=count.device), n_blocks)
    before = (torch.arange(len(set_of), device=count.device) - first_block[set_of]) * BLOCK
    filled = count[set_of] - before  # rows in each block (BLOCK, or fewer in the last block of its set)
    present = torch.arange(BLOCK, device=count.device) < filled[:, None]
    return set_of, present, first_block * BLOCK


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
    set_of, present, first = block_grid(count)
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
    loss takes its gradient to `residual` itself (`scatter_vectors_`, in `PenaltySum`).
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
    for a in range(3):  # scatter_add_: the same sums as index_add_, faster on CPU
        flat[a * plane :].scatter_add_(0, axis0, values(a).reshape(-1))
    return out


def select_blocks(v: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """`v[index]` for vectors [n,...,3] stored axis by axis (as `gather_vectors` gives), keeping that storage."""
    return v.movedim(-1, 0)[:, index].movedim(0, -1)


# ----------------------------------------------------------------------------------------------
# Hypotheses, scores and refinement (Algorithm 1, lines 6-16), without gradient
# ----------------------------------------------------------------------------------------------


def _uniform_index(count: torch.Tensor, m: int, generator: torch.Generator | None) -> torch.Tensor:
    """Uniform random integers in [0, count) for each entry of `count` [S] -> [S, m] (0 where count is 0).

    `floor(u * count)` of one `torch.rand((S, m))` table (float32, on the generator's device): `csac.algorithm1`
    draws the same table, so that with the same generator both take the same hypotheses.
    """
    device = generator.device if generator is not None else count.device
    u = torch.rand((len(count), m), generator=generator, device=device).to(count.device)
    top = count[:, None]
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
        local = _uniform_index(count, num_hypotheses, generator)
        valid = (count > 0)[:, None].expand_as(local)
    sets = torch.arange(len(count), device=count.device)[:, None].expand_as(local)
    return _slot_pixel(blocks, sets, local), valid


def hypothesis_scores(
    q: torch.Tensor,
    present: torch.Tensor,
    block_set: torch.Tensor,
    hypotheses: torch.Tensor,
    alpha: float,
    beta: float,
    eps: float,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    relative_floor: float = 0.0,
) -> torch.Tensor:
    """Eq. 3 and Algorithm 1, lines 10-11: the score `S_i` of every hypothesis of every set -> [S,M].

    q [nb,BLOCK,3] the vectors of the sets in blocks of one set, present [nb,BLOCK] (bool, or 0/1 in q's dtype),
    block_set [nb], hypotheses [S,M,3] (both fastest stored axis by axis, as `gather_vectors` gives them). A
    chunk of blocks is scored as one `[blocks, M, BLOCK]` tensor (alpha folded into the distance, see
    `scaled_inlier_score`), summed over BLOCK (a batched mat-vec) and added to its sets.
    """
    S, M, _ = hypotheses.shape
    weight = present.to(q.dtype).unsqueeze(-1)  # [nb, BLOCK, 1]: 0 on padding
    per_block_hypotheses = select_blocks(hypotheses, block_set)  # [nb, M, 3]
    scores = q.new_zeros(S, M)
    step = max(1, chunk_size // (M * BLOCK))
    for lo in range(0, len(block_set), step):
        h, v = per_block_hypotheses[lo : lo + step, :, None, :], q[lo : lo + step, None, :, :]
        ax = scaled_relative_l1(h, v, eps, alpha, relative_floor)
        per_block = torch.bmm(scaled_inlier_score(ax, alpha, beta), weight[lo : lo + step]).squeeze(-1)  # sum over BLOCK
        scores.index_add_(0, block_set[lo : lo + step], per_block)
    return scores


def block_scores(
    q: torch.Tensor, present: torch.Tensor, hypothesis: torch.Tensor, alpha: float, beta: float, eps: float,
    relative_floor: float = 0.0,
) -> torch.Tensor:
    """Eqs. 3-4: the inlier score of every vector of a block under one hypothesis per block -> [nb,BLOCK].

    q [nb,BLOCK,3], present [nb,BLOCK] (scores 0 on padding), hypothesis [nb,3].
    """
    ax = scaled_relative_l1(hypothesis[:, None, :], q, eps, alpha, relative_floor)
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
# The penalty (Eq. 5, Algorithm 1, line 17) as one autograd node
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


def penalty_sides(
    refined_magnitude: torch.Tensor, is_fg: torch.Tensor, eps: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """`|v_bar|` detached and `side` = +-1 / max(|v_bar|, eps) of Eq. 5 (fg: (|v_f| - |v_q|)/|v_f|, bg: the opposite)."""
    m_bar = refined_magnitude.detach()
    return m_bar, torch.where(is_fg, 1.0, -1.0) / m_bar.clamp_min(eps)


class PenaltySum(torch.autograd.Function):
    """`sum_q weight_q * Eq. 5(v_q)` with `v_q` gathered from `residual` at `index`, differentiable in `residual`.

    The value of `(weight * csac.contrastive_penalty(v, ...)).sum()`, as one autograd node whose backward adds
    `dL/dv_q` (in closed form, `_eq5`) axis by axis straight into the gradient of `residual`
    (`scatter_vectors_`): the `[..., 3]` gradient of the gathered vectors and the weighted gradient of the
    penalties are never formed (on CPU these fresh tensors cost page faults as well as passes).
    `m_bar`, `side`: `penalty_sides`.
    """

    @staticmethod
    def forward(ctx, residual, index, v, m_bar, side, weight, alpha: float, beta: float):
        p, slope = _eq5(v, m_bar, side, alpha, beta)
        coef = torch.addcmul(p, p, p, value=-1.0).mul_(slope).mul_(weight)  # weight * p (1 - p) * slope
        ctx.save_for_backward(index, v, coef)  # one tensor kept instead of three
        ctx.residual_shape = residual.shape
        return torch.dot(p.reshape(-1), weight.reshape(-1))

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        index, v, coef = ctx.saved_tensors
        coef = coef * grad
        out = v.new_zeros(ctx.residual_shape)
        return scatter_vectors_(out, index, lambda a: v[..., a] * coef), None, None, None, None, None, None, None

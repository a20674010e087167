"""Tests of dacsac_lite.csac and its kernels: hand-computed values, kornia's Otsu, and `csac_loss` against the
per-box loop `algorithm1`."""

import math

import pytest
import torch
from kornia.filters import otsu_threshold

from dacsac_lite.csac import (
    algorithm1,
    box_pixels,
    contrastive_penalty,
    csac_loss,
    inlier_score,
    motion_segmentation,
    otsu_foreground,
    relative_l1,
)
from dacsac_lite.csac_kernels import (
    BLOCK,
    PenaltySum,
    depth_distance,
    gather_vectors,
    owned_rows,
    penalty_sides,
    scaled_inlier_score,
    scaled_relative_l1,
    scatter_vectors_,
    set_blocks,
    vector_index,
)

F0 = 1.0 / (1.0 + math.exp(-30.0 * 0.2))  # inlier score of a perfect match, F(0) = 1 - sigmoid(-6)


def _F(x: float) -> float:
    return 1.0 - 1.0 / (1.0 + math.exp(-30.0 * (x - 0.2)))


def _random_case(seed: int, B=2, H=24, W=32, n=3, dtype=torch.float64):
    """Random fields and boxes, some overlapping, some partly outside the image."""
    g = torch.Generator().manual_seed(seed)
    residual = torch.randn(B, 3, H, W, generator=g, dtype=dtype)
    depth = (torch.rand(B, 1, H, W, generator=g) + 0.5).to(dtype)
    boxes = []
    for _ in range(B):
        xy = torch.rand(n, 2, generator=g) * torch.tensor([W, H]) - 3
        wh = torch.rand(n, 2, generator=g) * torch.tensor([W, H]) * 0.6 + 1
        boxes.append(torch.cat([xy, xy + wh], 1))
    return residual, depth, boxes


def _object_scene(fluctuate: bool = False, seed: int = 0, dtype=torch.float32):
    """One box holding a near object moving rigidly (t) on a far, static background with small noise."""
    g = torch.Generator().manual_seed(seed)
    H, W = 32, 48
    depth = 20.0 + torch.rand(1, 1, H, W, generator=g)
    mask = torch.zeros(1, 1, H, W, dtype=torch.bool)
    mask[..., 10:24, 12:36] = True
    depth[mask] = 5.0 + 0.2 * torch.rand(int(mask.sum()), generator=g)
    residual = 0.01 * torch.randn(1, 3, H, W, generator=g)
    t = torch.tensor([0.5, -0.1, 1.0])
    n = int(mask.sum())
    gain = 1.0 + 0.02 * torch.randn(n, generator=g)
    if fluctuate:  # strong on some parts, weak on others (the paper's Fig. 4)
        gain = 0.3 + 0.7 * torch.rand(n, generator=g)
    residual.permute(0, 2, 3, 1)[mask[:, 0]] = t * gain[:, None]
    boxes = [torch.tensor([[8.0, 6.0, 40.0, 28.0]])]
    return residual.to(dtype), depth.to(dtype), boxes, mask


def _iou(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a & b).sum()) / float((a | b).sum())


# ----------------------------------------------------------------------------------------------
# Eqs. 3-4 and box pixels
# ----------------------------------------------------------------------------------------------


def test_inlier_score_values():
    x = torch.tensor([0.0, 0.2, 1.0], dtype=torch.float64)
    expected = torch.tensor([F0, 0.5, _F(1.0)], dtype=torch.float64)
    assert torch.allclose(inlier_score(x), expected, atol=1e-12)
    assert inlier_score(torch.tensor(0.1), alpha=10.0, beta=0.5).item() == pytest.approx(1 - 1 / (1 + math.exp(4)))


def test_scaled_inlier_score_is_eq4_and_saturates_without_nan():
    x = torch.tensor([0.0, 0.2, 1.0, 50.0, 1e30], dtype=torch.float64)
    expected = torch.tensor([_F(0.0), 0.5, _F(1.0), 0.0, 0.0], dtype=torch.float64)
    assert torch.allclose(scaled_inlier_score(30.0 * x, 30.0, 0.2), expected, atol=1e-12)
    assert torch.allclose(scaled_inlier_score(30.0 * x, 30.0, 0.2), inlier_score(x), atol=1e-12)
    far = scaled_inlier_score(torch.tensor([1e4, 1e38]), 30.0, 0.2)  # float32, far past the overflow of exp
    assert torch.isfinite(far).all() and far.max() < 1e-30


@pytest.mark.parametrize("relative_floor", [0.0, 0.3])
def test_scaled_relative_l1_is_scale_times_relative_l1(relative_floor):
    g = torch.Generator().manual_seed(2)
    h = torch.randn(4, 1, 3, generator=g, dtype=torch.float64)
    q = torch.randn(1, 6, 3, generator=g, dtype=torch.float64)
    h[0, 0, 1] = 0.0  # an axis divided by eps (or by the floor)
    fused = scaled_relative_l1(h, q, 0.01, 30.0, relative_floor)
    assert fused.shape == (4, 6)
    assert torch.allclose(fused, 30.0 * relative_l1(h, q, 0.01, relative_floor), rtol=1e-12)


def test_gather_vectors_by_hand_and_scatter_is_its_adjoint():
    residual = torch.arange(2 * 3 * 2 * 3, dtype=torch.float64).view(2, 3, 2, 3)
    pixel = torch.tensor([[0, 4], [6, 11]])  # (b, v, u) = (0,0,0), (0,1,1), (1,0,0), (1,1,2)
    assert vector_index(pixel, 2, 3).tolist() == [[0, 4], [18, 23]]  # b * 3*H*W + v*W + u
    assert torch.equal(vector_index(pixel, 2, 3, torch.tensor([[0], [1]])), vector_index(pixel, 2, 3))
    v = gather_vectors(residual, vector_index(pixel, 2, 3))
    assert v.shape == (2, 2, 3)
    assert v[0, 1].tolist() == residual[0, :, 1, 1].tolist() and v[1, 1].tolist() == residual[1, :, 1, 2].tolist()
    # scatter: a pixel listed twice gets both values, axis a of pixel 3 = (0,1,0) and of pixel 7 = (1,0,1)
    out = scatter_vectors_(torch.zeros(2, 3, 2, 3), vector_index(torch.tensor([3, 3, 7]), 2, 3),
                           lambda a: torch.tensor([1.0, 2.0, 5.0]) * (a + 1))
    expected = torch.zeros(2, 3, 2, 3)
    expected[0, :, 1, 0] = torch.tensor([3.0, 6.0, 9.0])
    expected[1, :, 0, 1] = torch.tensor([5.0, 10.0, 15.0])
    assert torch.equal(out, expected)
    # the adjoint: <gather(r), g> = <r, scatter(g)> for any r, g
    g = torch.Generator().manual_seed(0)
    r, w = torch.randn(2, 3, 2, 3, generator=g, dtype=torch.float64), torch.randn(5, 3, generator=g, dtype=torch.float64)
    index = vector_index(torch.tensor([3, 3, 7, 0, 11]), 2, 3)
    back = scatter_vectors_(torch.zeros_like(r), index, lambda a: w[:, a])
    assert (gather_vectors(r, index) * w).sum().item() == pytest.approx((r * back).sum().item(), rel=1e-12)


def test_penalty_sum_is_the_sum_of_contrastive_penalty_with_its_gradient():
    """The fused Eq. 5 sum: value and gradient those of the weighted sum of `contrastive_penalty` through autograd."""
    g = torch.Generator().manual_seed(4)
    residual = torch.randn(2, 3, 2, 3, generator=g, dtype=torch.float64, requires_grad=True)
    pixel = torch.tensor([[3, 3, 7], [0, 11, 11]])  # pixels gathered twice
    index = vector_index(pixel, 2, 3)
    m_bar = torch.tensor([[1.2], [0.6]], dtype=torch.float64)
    is_fg = torch.tensor([[True], [False]])
    weight = torch.tensor([[1.0, 1.0, 0.0], [1.0, 1.0, 1.0]], dtype=torch.float64)  # 0: a padding slot

    def total(r):
        sides = penalty_sides(m_bar, is_fg, 1e-3)
        return PenaltySum.apply(r, index, gather_vectors(r, index), *sides, weight, 3.0, 0.2)

    v = residual.permute(0, 2, 3, 1).reshape(-1, 3)[pixel]  # the same vectors, gathered with autograd
    plain = (weight * contrastive_penalty(v, m_bar, is_fg, 3.0, 0.2)).sum()
    assert total(residual).item() == pytest.approx(plain.item(), rel=1e-12)
    (grad_fused,) = torch.autograd.grad(total(residual), residual)
    (grad_plain,) = torch.autograd.grad(plain, residual)
    assert torch.allclose(grad_fused, grad_plain, atol=1e-12)
    assert torch.autograd.gradcheck(total, (residual,))


def test_relative_l1_values_and_eps():
    v_h = torch.tensor([1.0, 2.0, -4.0])
    v_q = torch.tensor([0.5, 2.0, -2.0])
    assert relative_l1(v_h, v_q).item() == pytest.approx(0.5 + 0.0 + 0.5)
    # an axis where the hypothesis does not move divides by eps = 1e-3
    assert relative_l1(torch.tensor([0.0, 1.0, 1.0]), torch.tensor([0.002, 1.0, 1.0])).item() == pytest.approx(2.0)


def test_box_pixels_half_open_and_clipped():
    boxes = [torch.tensor([[1.5, 0.2, 4.0, 2.0], [-2.0, -1.0, 10.0, 10.0]]), torch.tensor([[6.0, 0.0, 8.0, 2.0]])]
    px = box_pixels(boxes, height=3, width=5)
    assert px.box_index.tolist() == [[0, 0], [0, 1]]  # the third box lies right of the image: skipped
    assert px.count.tolist() == [2, 15]
    assert px.pixel[:2].tolist() == [1 * 5 + 2, 1 * 5 + 3]  # (u, v) = (2, 1), (3, 1)
    assert px.pixel[2:].tolist() == list(range(15))
    assert len(box_pixels([torch.tensor([[2.0, 1.0, 2.0, 3.0]])], 3, 5).pixel) == 0  # zero width


def test_owned_rows_by_size_and_by_depth():
    """A 1 x 7 image: the big box (columns 0-4) holds a near car (depth 5) on columns 0-2 and the far car of the
    small box (columns 3-6, depth 20) shows in its columns 3-4. By size the big box owns columns 3-4; by depth
    the small one does (each box's foreground is its near side: the big box's mean log depth is log 5, the
    small box's log 20)."""
    boxes = [torch.tensor([[0.0, 0.0, 5.0, 1.0], [3.0, 0.0, 7.0, 1.0]])]
    px = box_pixels(boxes, height=1, width=7)
    depth = torch.tensor([5.0, 5.0, 5.0, 20.0, 20.0, 40.0, 40.0])[px.pixel]
    owner = lambda own: {int(p): int(b) for p, b, o in zip(px.pixel, px.box, own) if o}  # noqa: E731
    by_size = owned_rows(px, 7)
    assert owner(by_size) == {0: 0, 1: 0, 2: 0, 3: 0, 4: 0, 5: 1, 6: 1}
    assert owner(owned_rows(px, 7, depth)) == {0: 0, 1: 0, 2: 0, 3: 1, 4: 1, 5: 1, 6: 1}
    distance = depth_distance(depth, px)
    assert torch.allclose(distance[:5], torch.tensor([0.0, 0.0, 0.0, math.log(4), math.log(4)]))
    assert torch.allclose(distance[5:], torch.tensor([0.0, 0.0, math.log(2), math.log(2)]))
    assert torch.equal(owned_rows(px, 7, torch.full_like(depth, 7.0)), by_size)  # all distances 0: size decides
    with pytest.raises(ValueError, match="depth"):
        owned_rows(px, 7, depth[:-1])


@pytest.mark.parametrize("csac", [csac_loss, algorithm1])
def test_box_errors(csac):
    r, d = torch.zeros(1, 3, 4, 4), torch.ones(1, 1, 4, 4)
    with pytest.raises(ValueError, match="malformed"):
        csac(r, d, [torch.tensor([[3.0, 0.0, 1.0, 2.0]])])
    with pytest.raises(ValueError, match="NaN"):
        csac(r, d, [torch.tensor([[0.0, 0.0, float("nan"), 2.0]])])
    with pytest.raises(ValueError, match=r"\[N,4\]"):
        csac(r, d, [torch.zeros(2, 3)])
    with pytest.raises(ValueError, match="list of 1"):
        csac(r, d, [])
    with pytest.raises(ValueError, match="num_hypotheses"):
        csac(r, d, [torch.zeros(0, 4)], num_hypotheses=0)


@pytest.mark.parametrize("name", ["residual", "depth"])
@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_input_is_an_error(name, bad):
    inputs = {"residual": torch.zeros(1, 3, 4, 4), "depth": torch.ones(1, 1, 4, 4)}
    inputs[name][0, 0, 1, 1] = bad
    with pytest.raises(ValueError, match=f"{name} contains NaN or inf"):
        csac_loss(inputs["residual"], inputs["depth"], [torch.tensor([[0.0, 0.0, 4.0, 4.0]])])


def test_shape_errors():
    with pytest.raises(ValueError, match="residual"):
        csac_loss(torch.zeros(1, 2, 4, 4), torch.ones(1, 1, 4, 4), [torch.zeros(0, 4)])
    with pytest.raises(ValueError, match="depth"):
        csac_loss(torch.zeros(1, 3, 4, 4), torch.ones(1, 1, 4, 5), [torch.zeros(0, 4)])


# ----------------------------------------------------------------------------------------------
# Otsu (Algorithm 1, line 3)
# ----------------------------------------------------------------------------------------------


def test_otsu_matches_kornia_box_by_box():
    g = torch.Generator().manual_seed(3)
    residual, depth, boxes = _random_case(3, dtype=torch.float32)
    depth = depth + 4.0 * (torch.rand(depth.shape, generator=g) > 0.6)  # bimodal depths
    px = box_pixels(boxes, 24, 32)
    fg = otsu_foreground(depth.reshape(-1)[px.pixel], px)
    start = 0
    for n in px.count.tolist():
        far, _ = otsu_threshold(depth.reshape(-1)[px.pixel[start : start + n]], return_mask=True)
        assert torch.equal(fg[start : start + n], ~far)
        start += n


def test_otsu_near_is_foreground_and_constant_box_is_all_foreground():
    depth = torch.tensor([1.0, 1.1, 9.0, 9.2, 1.05, 8.8])
    px = box_pixels([torch.tensor([[0.0, 0.0, 6.0, 1.0], [0.0, 1.0, 6.0, 2.0]])], 2, 6)
    d = torch.cat([depth, torch.full((6,), 3.0)])
    assert otsu_foreground(d, px).tolist() == [True, True, False, False, True, False] + [True] * 6


# ----------------------------------------------------------------------------------------------
# The fg/bg sets in blocks (Algorithm 1, lines 4-5) and the closed-form gradient of Eq. 5
# ----------------------------------------------------------------------------------------------


def test_set_blocks_keep_row_order_and_pad_only_the_last_block():
    # box 0: a 1x5 row, fg at u = 0, 2, 3; box 1: a 1x70 row (more than one block), all fg
    px = box_pixels([torch.tensor([[0.0, 0.0, 5.0, 1.0], [0.0, 1.0, 70.0, 2.0]])], height=2, width=70)
    is_fg = torch.tensor([True, False, True, True, False] + [True] * 70)
    blocks = set_blocks(is_fg, px)
    # sets: fg of box 0, fg of box 1, bg of box 0, bg of box 1 (the fg blocks come first)
    assert blocks.count.tolist() == [3, 70, 2, 0]
    assert blocks.set_of.tolist() == [0, 1, 1, 2] and blocks.fg_blocks == 3
    assert blocks.first.tolist() == [0, BLOCK, 3 * BLOCK, 4 * BLOCK]
    assert blocks.pixel[0, :3].tolist() == [0, 2, 3] and blocks.pixel[3, :2].tolist() == [1, 4]
    assert blocks.pixel[1].tolist() == list(range(70, 70 + BLOCK))
    assert blocks.pixel[2, : 70 - BLOCK].tolist() == list(range(70 + BLOCK, 140))
    assert blocks.present.sum(1).tolist() == [3, BLOCK, 70 - BLOCK, 2]
    # padding repeats the first pixel of its set
    assert set(blocks.pixel[0, 3:].tolist()) == {0} and set(blocks.pixel[3, 2:].tolist()) == {1}
    assert set(blocks.pixel[2, 70 - BLOCK :].tolist()) == {70}


def test_inlier_score_leaves_its_input_alone():
    x = torch.tensor([0.0, 0.5])
    inlier_score(x)
    assert x.tolist() == [0.0, 0.5]


def test_contrastive_penalty_by_hand():
    """Eq. 5 with |v_bar| = 1: fg |v| = 0.5, 2 (gaps 0.5, 0), bg |v| = 3 (gap 2); 1 - F(x) = sigmoid(30 (x - 0.2))."""
    v = torch.tensor([[0.5, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 3.0]], dtype=torch.float64, requires_grad=True)
    is_fg = torch.tensor([True, True, False])
    p = contrastive_penalty(v, torch.tensor(1.0, dtype=torch.float64), is_fg, 30.0, 0.2)
    sigmoid = [1 / (1 + math.exp(-30.0 * (gap - 0.2))) for gap in (0.5, 0.0, 2.0)]
    assert p.tolist() == pytest.approx(sigmoid, rel=1e-12)
    (grad,) = torch.autograd.grad(p.sum(), v)
    # slow fg vector: dp/dv_x = p (1 - p) * 30 * d(gap)/d|v| = -30 p (1 - p); the fast fg vector: hinge closed
    assert grad[0].tolist() == pytest.approx([-30.0 * sigmoid[0] * (1 - sigmoid[0]), 0.0, 0.0], rel=1e-12)
    assert grad[1].abs().max() == 0
    assert grad[2].tolist() == pytest.approx([0.0, 0.0, 30.0 * sigmoid[2] * (1 - sigmoid[2])], abs=1e-12)
    zero = torch.zeros(1, 3, dtype=torch.float64, requires_grad=True)
    (grad_zero,) = torch.autograd.grad(contrastive_penalty(zero, torch.tensor(0.5), True, 30.0, 0.2).sum(), zero)
    assert grad_zero.abs().max() == 0  # the zero vector: gradient 0, not NaN


# ----------------------------------------------------------------------------------------------
# Algorithm 1 + Eq. 5: hand-computed, and csac_loss against the per-box loop algorithm1
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("csac", [csac_loss, algorithm1])
def test_hand_computed_box(csac):
    """A 1x4 box: fg = three near pixels (1,0,0), (1,0,0), (0.5,0,0), bg = one far pixel (0.2,0,0)."""
    residual = torch.tensor([[1.0, 1.0, 0.5, 0.2], [0.0] * 4, [0.0] * 4], dtype=torch.float64).view(1, 3, 1, 4)
    residual.requires_grad_()
    depth = torch.tensor([1.0, 1.0, 1.0, 9.0], dtype=torch.float64).view(1, 1, 1, 4)
    out = csac(residual, depth, [torch.tensor([[0.0, 0.0, 4.0, 1.0]])], num_hypotheses=None)
    # best fg hypothesis (1,0,0): scores F(0) + F(0) + F(0.5) against 2 F(1) + F(0) for (0.5,0,0)
    w = _F(0.5)
    m_f = (2 * F0 + 0.5 * w) / (2 * F0 + w)
    assert out.fg_hypothesis[0].tolist() == [1.0, 0.0, 0.0]
    assert out.fg_motion[0].tolist() == pytest.approx([m_f, 0.0, 0.0], abs=1e-12)
    assert out.bg_motion[0].tolist() == pytest.approx([0.2, 0.0, 0.0], abs=1e-12)
    gap = (m_f - 0.5) / m_f  # only the slow fg pixel is penalised beyond the floor 1 - F(0)
    expected = (3 * (1 - F0) + (1 - _F(gap))) / 4
    assert out.loss.item() == pytest.approx(expected, rel=1e-10)
    assert out.fg_mask.view(-1).tolist() == [True, True, True, False]
    assert out.inlier_map.view(-1).tolist() == pytest.approx([F0, F0, _F(0.5), _F(0.8)], abs=1e-12)
    out.loss.backward()
    assert residual.grad[0, 0, 0, 2] < 0  # descent raises the slow fg vector
    assert residual.grad[0, 0, 0, :2].abs().max() == 0  # fg vectors above |v_f| are not penalised


def _at_the_hinge(residual, depth, boxes, result) -> torch.Tensor:
    """Pixels [B,H,W] whose magnitude equals their set's refined magnitude: the kink of Eq. 5's hinge (gap = 0).

    A set whose other vectors are all outliers of its best vector refines to that vector, so its gap is 0 up to
    rounding; there the one-sided derivatives differ and each implementation takes one of them.
    """
    B, _, H, W = residual.shape
    px = box_pixels(boxes, H, W)
    blocks = set_blocks(otsu_foreground(depth.reshape(-1)[px.pixel], px), px)
    refined = torch.cat([result.fg_motion, result.bg_motion]).norm(dim=1)
    vectors = residual.detach().permute(0, 2, 3, 1).reshape(-1, 3)
    kink = torch.zeros(B * H * W, dtype=torch.bool)
    for s in range(len(blocks.count)):
        rows = blocks.pixel.view(-1)[blocks.first[s] : blocks.first[s] + blocks.count[s]]
        kink[rows] |= (vectors[rows].norm(dim=1) - refined[s]).abs() <= 1e-9 * refined[s]
    return kink.view(B, H, W)


def _assert_matches_algorithm1(residual, depth, boxes, map_atol=1e-5, same_hypotheses=True, **options):
    """csac_loss against algorithm1 (same options, same generator seed): loss, gradient (off the kink of the
    hinge) and refined vectors to 1e-5, inlier map to map_atol, masks, counts and box numbering exactly, and
    the same best hypotheses where `same_hypotheses`."""
    fast_field, loop_field = residual.detach().requires_grad_(), residual.detach().requires_grad_()
    fast = csac_loss(fast_field, depth, boxes, generator=torch.Generator().manual_seed(3), **options)
    loop = algorithm1(loop_field, depth, boxes, generator=torch.Generator().manual_seed(3), **options)
    assert abs(fast.loss.item() - loop.loss.item()) < 1e-5
    fast.loss.backward()
    loop.loss.backward()
    smooth = ~_at_the_hinge(residual, depth, boxes, fast)[:, None].expand_as(residual)
    assert torch.allclose(fast_field.grad[smooth], loop_field.grad[smooth], atol=1e-5)
    for name in ("fg_motion", "bg_motion"):
        assert torch.allclose(getattr(fast, name), getattr(loop, name), atol=1e-5), name
    if same_hypotheses:
        for name in ("fg_hypothesis", "bg_hypothesis"):
            assert torch.equal(getattr(fast, name), getattr(loop, name)), name
    assert torch.allclose(fast.inlier_map, loop.inlier_map, atol=map_atol)
    for name in ("fg_mask", "box_index", "fg_count", "bg_count"):
        assert torch.equal(getattr(fast, name), getattr(loop, name)), name
    assert fast.num_pixels == loop.num_pixels


@pytest.mark.parametrize("seed", range(4))
def test_exhaustive_equals_algorithm1(seed):
    residual, depth, boxes = _random_case(seed)
    _assert_matches_algorithm1(residual, depth, boxes, num_hypotheses=None)


@pytest.mark.parametrize("seed", range(3))
def test_random_hypotheses_equal_algorithm1(seed):
    """With the same generator both draw the same hypotheses (one `torch.rand` table), so all results agree."""
    residual, depth, boxes = _random_case(10 + seed)
    _assert_matches_algorithm1(residual, depth, boxes, num_hypotheses=8)


@pytest.mark.parametrize(
    "options",
    [dict(alpha=10.0, beta=0.5, eps=0.05), dict(relative_floor=0.3), dict(num_hypotheses=5, relative_floor=0.3)],
)
def test_options_equal_algorithm1(options):
    residual, depth, boxes = _random_case(20)
    _assert_matches_algorithm1(residual, depth, boxes, **{"num_hypotheses": None, **options})


def test_exhaustive_equals_algorithm1_float32_object_scenes():
    """float32 on object scenes: loss and refined vectors to 1e-5.

    Near-identical object vectors give hypotheses whose float32 scores tie to rounding, so the two
    implementations may pick different (equally good) hypotheses: the inlier map agrees to 1e-3 only.
    """
    for fluctuate in (False, True):
        residual, depth, boxes, _ = _object_scene(fluctuate)
        boxes = [torch.cat([boxes[0], torch.tensor([[-4.0, 20.0, 10.0, 40.0]])])]
        _assert_matches_algorithm1(residual, depth, boxes, map_atol=1e-3, same_hypotheses=False, num_hypotheses=None)


def test_chunk_size_does_not_change_the_result():
    residual, depth, boxes = _random_case(7)
    a = csac_loss(residual, depth, boxes, num_hypotheses=None)
    b = csac_loss(residual, depth, boxes, num_hypotheses=None, chunk_size=1000)
    assert torch.allclose(a.loss, b.loss, atol=1e-12) and torch.allclose(a.inlier_map, b.inlier_map, atol=1e-12)


@pytest.mark.parametrize("csac", [csac_loss, algorithm1])
def test_ties_go_to_the_lowest_index(csac):
    """Two clusters of equal size and score: the one met first in the box (row-major) wins."""
    for first, second in ((0.5, -0.5), (-0.5, 0.5)):
        residual = torch.zeros(1, 3, 2, 4)
        residual[0, 0, :, :2] = first
        residual[0, 0, :, 2:] = second
        residual[0, 1:] = 1.0
        out = csac(residual, torch.ones(1, 1, 2, 4), [torch.tensor([[0.0, 0.0, 4.0, 2.0]])], num_hypotheses=None)
        assert out.fg_hypothesis[0, 0].item() == pytest.approx(first)


def test_random_hypotheses_reproducible_with_generator():
    residual, depth, boxes = _random_case(1, dtype=torch.float32)
    a = csac_loss(residual, depth, boxes, num_hypotheses=8, generator=torch.Generator().manual_seed(5))
    b = csac_loss(residual, depth, boxes, num_hypotheses=8, generator=torch.Generator().manual_seed(5))
    assert torch.equal(a.loss, b.loss) and torch.equal(a.fg_hypothesis, b.fg_hypothesis)
    # every drawn hypothesis is a vector of its set: on a random field it is one of the box's vectors
    px = box_pixels(boxes, 24, 32)
    vectors = residual.permute(0, 2, 3, 1).reshape(-1, 3)[px.pixel]
    assert all((vectors == h).all(1).any() for h in a.fg_hypothesis)


# ----------------------------------------------------------------------------------------------
# One rigid object on a static background (Assumptions 1-2)
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("mode", [dict(num_hypotheses=None), dict()])
def test_inlier_mask_matches_rigid_object(mode):
    residual, depth, boxes, mask = _object_scene()
    out = csac_loss(residual, depth, boxes, generator=torch.Generator().manual_seed(0), **mode)
    assert torch.equal(out.fg_mask, mask)
    assert _iou(motion_segmentation(out), mask) > 0.95
    assert out.fg_motion[0].tolist() == pytest.approx([0.5, -0.1, 1.0], abs=0.01)


def test_fluctuating_object_motion_raises_the_loss():
    rigid = csac_loss(*_object_scene(False)[:3], num_hypotheses=None).loss
    fluctuating = csac_loss(*_object_scene(True)[:3], num_hypotheses=None).loss
    assert fluctuating > 2 * rigid


def test_gradient_raises_small_fg_and_lowers_large_bg_magnitudes():
    residual, depth, boxes, mask = _object_scene(fluctuate=True)
    residual.requires_grad_()
    out = csac_loss(residual, depth, boxes, num_hypotheses=None)
    out.loss.backward()
    v = residual.detach().permute(0, 2, 3, 1)[0]  # [H,W,3]
    g = residual.grad.permute(0, 2, 3, 1)[0]
    m = v.norm(dim=-1)
    radial = -(g * v).sum(-1) / m.clamp_min(1e-12)  # d|v|/dt along the descent direction
    in_box = torch.zeros_like(mask[0, 0])
    in_box[6:28, 8:40] = True
    fg, bg = mask[0, 0], in_box & ~mask[0, 0]
    m_f, m_b = out.fg_motion[0].norm(), out.bg_motion[0].norm()
    small_fg = fg & (m < 0.9 * m_f)
    large_bg = bg & (m > 1.1 * m_b) & (m < 1.4 * m_b)  # far above |v_b| the sigmoid saturates: gradient ~ 0
    assert small_fg.sum() > 50 and large_bg.sum() > 10
    assert (radial[small_fg] > 0).all()
    assert (radial[large_bg] < 0).all()
    assert (radial[bg & (m > m_b)] <= 0).all()
    assert g[fg & (m > 1.01 * out.fg_motion[0].norm())].abs().max() == 0  # hinge: fast fg is left alone
    assert g[~in_box].abs().max() == 0


# ----------------------------------------------------------------------------------------------
# Edge cases: finite and differentiable
# ----------------------------------------------------------------------------------------------


def _finite_and_differentiable(residual, depth, boxes, **kw):
    residual = residual.clone().requires_grad_()
    out = csac_loss(residual, depth, boxes, **kw)
    out.loss.backward()
    assert torch.isfinite(out.loss) and torch.isfinite(residual.grad).all()
    for t in (out.inlier_map, out.fg_motion, out.bg_motion):
        assert torch.isfinite(t).all()
    return out


@pytest.mark.parametrize("num_hypotheses", [None, 4])
def test_edge_cases(num_hypotheses):
    g = torch.Generator().manual_seed(0)
    r, d = torch.randn(2, 3, 6, 8, generator=g), torch.rand(2, 1, 6, 8, generator=g) + 1.0
    kw = dict(num_hypotheses=num_hypotheses)
    # no box at all, and boxes that are empty after clipping: loss 0, zero gradient
    for boxes in ([torch.zeros(0, 4), torch.zeros(0, 4)], [torch.tensor([[9.0, 0.0, 12.0, 3.0]]), torch.zeros(0, 4)]):
        out = _finite_and_differentiable(r, d, boxes, **kw)
        assert out.loss.item() == 0.0 and out.num_pixels == 0 and out.fg_motion.shape == (0, 3)
    # a one-pixel box: all foreground, the vector itself, only the floor 1 - F(0)
    out = _finite_and_differentiable(r, d, [torch.tensor([[2.0, 3.0, 3.0, 4.0]]), torch.zeros(0, 4)], **kw)
    assert (out.fg_count.item(), out.bg_count.item()) == (1, 0)
    assert torch.allclose(out.fg_motion[0], r[0, :, 3, 2]) and out.bg_motion.abs().max() == 0
    assert out.loss.item() == pytest.approx(1 - F0, rel=1e-5)
    # constant depth: cannot be split, all foreground, empty background set
    out = _finite_and_differentiable(r, torch.ones_like(d), [torch.tensor([[0.0, 0.0, 8.0, 6.0]])] * 2, **kw)
    assert out.bg_count.tolist() == [0, 0] and out.fg_mask.all()
    # all-zero motion: every hypothesis ties, refined vectors are 0, the loss is the floor
    out = _finite_and_differentiable(torch.zeros_like(r), d, [torch.tensor([[0.0, 0.0, 8.0, 6.0]])] * 2, **kw)
    assert out.fg_motion.abs().max() == 0 and out.loss.item() == pytest.approx(1 - F0, rel=1e-5)


@pytest.mark.parametrize("num_hypotheses", [None, 4])
def test_edge_cases_equal_algorithm1(num_hypotheses):
    """No box, a box outside the image, a one-pixel box, constant depth, an all-zero field: the loop agrees."""
    g = torch.Generator().manual_seed(0)
    r, d = torch.randn(2, 3, 6, 8, generator=g), torch.rand(2, 1, 6, 8, generator=g) + 1.0
    whole = torch.tensor([[0.0, 0.0, 8.0, 6.0]])
    cases = [
        (r, d, [torch.zeros(0, 4), torch.zeros(0, 4)]),
        (r, d, [torch.tensor([[9.0, 0.0, 12.0, 3.0]]), torch.zeros(0, 4)]),
        (r, d, [torch.tensor([[2.0, 3.0, 3.0, 4.0]]), torch.zeros(0, 4)]),
        (r, torch.ones_like(d), [whole, whole]),
        (torch.zeros_like(r), d, [whole, whole]),
    ]
    for residual, depth, boxes in cases:
        fast, loop = (
            csac(residual, depth, boxes, num_hypotheses=num_hypotheses, generator=torch.Generator().manual_seed(1))
            for csac in (csac_loss, algorithm1)
        )
        assert fast.loss.item() == pytest.approx(loop.loss.item(), abs=1e-6) and fast.num_pixels == loop.num_pixels
        for name in ("fg_motion", "bg_motion", "fg_hypothesis", "bg_hypothesis", "inlier_map"):
            assert torch.allclose(getattr(fast, name), getattr(loop, name), atol=1e-6), name
        for name in ("fg_mask", "box_index", "fg_count", "bg_count"):
            assert torch.equal(getattr(fast, name), getattr(loop, name)), name


def test_overlapping_boxes_take_the_maximum():
    residual, depth, boxes = _random_case(4, B=1, n=2)
    both = csac_loss(residual, depth, boxes, num_hypotheses=None)
    single = [csac_loss(residual, depth, [b[None]], num_hypotheses=None) for b in boxes[0]]
    assert torch.equal(both.inlier_map, torch.maximum(single[0].inlier_map, single[1].inlier_map))
    assert torch.equal(both.fg_mask, single[0].fg_mask | single[1].fg_mask)
    n = [s.num_pixels for s in single]
    assert both.num_pixels == sum(n)
    assert both.loss.item() == pytest.approx(sum(s.loss.item() * k for s, k in zip(single, n)) / sum(n), rel=1e-12)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_matches_cpu():
    residual, depth, boxes = _random_case(5)
    cpu = csac_loss(residual, depth, boxes, num_hypotheses=None)
    gpu = csac_loss(residual.cuda(), depth.cuda(), [b.cuda() for b in boxes], num_hypotheses=None)
    assert abs(cpu.loss.item() - gpu.loss.item()) < 1e-5
    assert torch.allclose(cpu.inlier_map, gpu.inlier_map.cpu(), atol=1e-5)
    assert torch.allclose(cpu.fg_motion, gpu.fg_motion.cpu(), atol=1e-5)


def test_relative_floor_by_hand():
    h, q = torch.tensor([0.002, 0.0, 1.0]), torch.tensor([0.012, 0.01, 1.05])
    # paper: |0.01| / 0.002 + |0.01| / EPS + 0.05 / 1 = 5 + 10 + 0.05
    assert float(relative_l1(h, q)) == pytest.approx(15.05, rel=1e-5)
    # floor 0.1 |h| = 0.1000020: the small axes are divided by it
    floor = 0.1 * float(h.norm())
    assert float(relative_l1(h, q, relative_floor=0.1)) == pytest.approx(0.02 / floor + 0.05, rel=1e-5)


def test_min_motion_segmentation_zero_field_yields_nothing():
    residual, depth = torch.zeros(1, 3, 8, 10), torch.ones(1, 1, 8, 10)
    depth[..., 2:6, 2:6] = 0.5
    boxes = [torch.tensor([[1.0, 1.0, 7.0, 7.0], [7.0, 0.0, 10.0, 8.0]])]
    result = csac_loss(residual, depth, boxes, num_hypotheses=None)
    assert motion_segmentation(result).sum() == 36 + 24  # the zero hypothesis: every box pixel is an inlier
    assert motion_segmentation(result, min_motion=0.1, boxes=boxes).sum() == 0
    residual[0, 2, 2:6, 2:6] = 1.0  # the near square of box 0 moves 1 along z
    result = csac_loss(residual, depth, boxes, num_hypotheses=None)
    seg = motion_segmentation(result, min_motion=0.1, boxes=boxes)
    assert seg[0, 0, 2:6, 2:6].all() and seg.sum() == 16  # box 1 (no motion) adds nothing
    with pytest.raises(ValueError, match="needs the boxes"):
        motion_segmentation(result, min_motion=0.1)


def test_fg_weight_by_hand():
    """`fg_weight` (loss.mr_gate) scales Eq. 5's foreground term pixel by pixel and leaves the background's alone."""
    depth = torch.full((1, 1, 4, 4), 10.0)
    depth[..., 1:3, 1:3] = 2.0  # the Otsu foreground: 4 pixels
    field = torch.zeros(1, 3, 4, 4)
    field[:, 2, 1:3, 1:3] = 1.0
    field[:, 2, 1, 1] = 0.5  # one foreground vector half as fast: it pays about 1
    boxes = [torch.tensor([[0.0, 0.0, 4.0, 4.0]])]
    slow = 1.0 - _F(0.5)  # its gap (1 - 0.5) / 1 (the refined vector is (0, 0, 1) to 1e-4)
    weight = torch.ones(1, 1, 4, 4)
    weight[..., 1, 1] = 0.0
    for fn in (csac_loss, algorithm1):
        plain = fn(field, depth, boxes, num_hypotheses=None).loss
        assert float(plain) == pytest.approx((15 * (1 - F0) + slow) / 16, abs=1e-5)
        gated = fn(field, depth, boxes, num_hypotheses=None, fg_weight=weight).loss
        assert float(gated) == pytest.approx(15 * (1 - F0) / 16, abs=1e-5)
        bg_only = fn(field, depth, boxes, num_hypotheses=None, fg_weight=torch.zeros(1, 1, 4, 4)).loss
        assert float(bg_only) == pytest.approx(12 * (1 - F0) / 16, abs=1e-5)
    with pytest.raises(ValueError, match="fg_weight"):
        csac_loss(field, depth, boxes, fg_weight=torch.ones(1, 1, 4, 5))
    for fn in (csac_loss, algorithm1):
        with pytest.raises(ValueError, match="fg_weight contains NaN or inf"):
            fn(field, depth, boxes, fg_weight=torch.full((1, 1, 4, 4), float("nan")))


@pytest.mark.parametrize("seed", range(2))
def test_fg_weight_equals_algorithm1(seed):
    residual, depth, boxes = _random_case(30 + seed)
    weight = torch.rand(depth.shape, generator=torch.Generator().manual_seed(seed), dtype=depth.dtype)
    _assert_matches_algorithm1(residual, depth, boxes, num_hypotheses=None, fg_weight=weight)

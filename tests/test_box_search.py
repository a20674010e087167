"""model.box_search: the per-box search along z finds a known motion in the forward pass; its pieces by hand."""

import math

import pytest
import torch

from dacsac_lite.box_search import SEARCH_STEPS, candidate_points, depth_groups, ego_scale, row_grid, search_z
from dacsac_lite.csac_kernels import box_pixels, owned_rows
from dacsac_lite.geometry import backproject, inverse_warp, sample_source, transform_points
from dacsac_lite.pipeline import DacsacModel

H, W, Z = 40, 48, 10.0
BOX = torch.tensor([[16.0, 14.0, 30.0, 26.0]])  # columns 16-29, rows 14-25
K = torch.tensor([[[40.0, 0.0, W / 2], [0.0, 40.0, H / 2], [0.0, 0.0, 1.0]]])


def _scene(z_true: float, texture: bool = True):
    """Camera 1 m along x between frames, a plane at depth 10 (source depth 10 + z_true); the box's pixels
    also move z_true along z. The target is built from the source by Eq. 2 with the box's motion: at z = z_true
    the warp reproduces it exactly and the depths agree (D_diff 0)."""
    g = torch.Generator().manual_seed(0)
    source = torch.rand(1, 3, H, W, generator=g) if texture else torch.full((1, 3, H, W), 0.5)
    pose = torch.eye(4).repeat(1, 2, 1, 1)
    pose[0, 1, 0, 3] = 1.0  # T_1_to_0 = inverse(P_0) P_1: one unit along x
    D1, D2 = torch.full((1, 1, H, W), Z + z_true), torch.full((1, 1, H, W), Z)
    motion = torch.zeros(1, 3, H, W)
    motion[0, 2, 14:26, 16:30] = z_true
    target = inverse_warp(source, D2, pose[:, 1], K, residual=motion).image
    batch = {"images": torch.stack([source, target], 1), "K": K, "boxes": [[BOX, BOX]]}
    return batch, {"depth": torch.stack([D1, D2], 1), "pose": pose}, (source, D1, target, D2, pose[:, 1])


def test_row_grid_lays_the_rows_out_per_image():
    # rows: image 2 pixel 1, image 0 pixel 2, image 2 pixel 0, image 0 pixel 1
    grid = row_grid(torch.tensor([7, 2, 6, 1]), N=3, HW=3)
    assert grid.image.tolist() == [2, 0, 2, 0] and grid.slot.tolist() == [0, 0, 1, 1]
    assert grid.pixel.tolist() == [[2, 1], [0, 0], [1, 0]]  # image 1 has no rows: padding only
    assert row_grid(torch.zeros(0, dtype=torch.long), N=2, HW=4).pixel.shape == (2, 1)


def test_candidate_points_move_each_row_by_its_candidates_offset():
    points = torch.arange(2 * 3 * 4.0).view(2, 3, 4)  # two images of 4 pixels
    grid = row_grid(torch.tensor([5, 1]), N=2, HW=4)  # image 1 pixel 1, image 0 pixel 1
    offsets = torch.tensor([[[1.0, 2.0, 3.0], [0.0, 0.0, -1.0]], [[10.0, 0.0, 0.0], [0.0, 0.0, 0.0]]])  # [M=2,Q=2,3]
    moved = candidate_points(points, offsets, grid)
    assert moved.shape == (2, 3, 2, 1)
    assert moved[1, :, 0, 0].tolist() == [13.0 + 1, 17.0 + 2, 21.0 + 3]
    assert moved[1, :, 1, 0].tolist() == [23.0, 17.0, 21.0]
    assert moved[0, :, 0, 0].tolist() == [1.0, 5.0, 9.0 - 1] and moved[0, :, 1, 0].tolist() == [1.0, 5.0, 9.0]


def test_the_box_pixels_warp_as_the_full_image_warps():
    """The search warps only the box pixels (`sample_source` on the rows): the same samples as `inverse_warp` of
    the whole image with the candidate's field, at those pixels."""
    _, _, (I1, D1, I2, D2, T) = _scene(1.0)
    px = box_pixels([BOX], H, W)
    rows = px.pixel[owned_rows(px, H * W)]
    grid = row_grid(rows, 1, H * W)
    field = torch.zeros(1, 3, H, W)
    field[0, :, 14:26, 16:30] = torch.tensor([0.3, -0.2, 1.5])[:, None, None]
    full = inverse_warp(I1, D2, T, K, residual=field, src_depth=D1)
    points = transform_points(T, backproject(D2, K)).flatten(2)
    offsets = field.flatten(2)[0, :, rows].T[None]  # [1,Q,3]
    part = sample_source(I1, candidate_points(points, offsets, grid), K, src_depth=D1)
    assert torch.allclose(part.image[0, :, 0, grid.slot], full.image.flatten(2)[0, :, rows], atol=1e-6)
    assert torch.allclose(part.projected_depth[0, 0, 0, grid.slot], full.projected_depth.flatten()[rows], atol=1e-5)
    assert torch.equal(part.valid[0, 0, 0, grid.slot], full.valid.flatten()[rows])


@pytest.mark.parametrize("z_true", [1.0, -1.5])
def test_the_model_moves_the_box_by_the_searched_z(z_true):
    assert z_true in SEARCH_STEPS.tolist()  # the unit is the camera's 1 m
    torch.manual_seed(0)
    model = DacsacModel(preset="lite", rigid_boxes=True, box_search=True, splat_upscale=1)
    batch, overrides, _ = _scene(z_true)
    out = model(batch, overrides=overrides, pairs=[(0, 1)])
    assert float(ego_scale(out.stacked.T_2_to_1)) == pytest.approx(1.0)
    residual = out.pair(0, 1).residual[0]
    assert torch.allclose(residual[2, 14:26, 16:30], torch.tensor(z_true))
    assert residual[:, :14].abs().max() == 0 and residual[:, :, 30:].abs().max() == 0  # nothing outside the box
    plain = DacsacModel(preset="lite", rigid_boxes=True, splat_upscale=1)
    plain.load_state_dict(model.state_dict())
    assert plain(batch, overrides=overrides, pairs=[(0, 1)]).pair(0, 1).residual[0, 2, 14:26, 16:30].abs().max() < 0.5


def test_the_depth_inconsistency_alone_finds_z_on_a_flat_image():
    """A flat grey image: the L1 error sees nothing; D_diff = |10 + z - (10 + 0.5)| / (...) is least at z = 0.5."""
    _, _, (I1, D1, I2, D2, T) = _scene(0.5, texture=False)
    px = box_pixels([BOX], H, W)
    own = owned_rows(px, H * W)
    vectors = torch.tensor([[0.0, 0.0, -2.0]])
    keep = torch.ones(1, 1, H, W, dtype=torch.bool)
    assert search_z(vectors, px, own, I1, D1, I2, D2, T, K, keep).z.tolist() == pytest.approx([0.5])
    assert search_z(vectors, px, own, I1, D1, I2, D2, T, K, keep).moving is None  # no mask unless asked
    nothing_kept = torch.zeros_like(keep)  # no pixel to judge by: the box keeps its own v_z
    assert search_z(vectors, px, own, I1, D1, I2, D2, T, K, nothing_kept).z.tolist() == [-2.0]
    with pytest.raises(ValueError, match="vectors"):  # one vector per box of px
        search_z(torch.zeros(2, 3), px, own, I1, D1, I2, D2, T, K, keep)
    with pytest.raises(ValueError, match="D1"):
        search_z(vectors, px, own, I1, D1[..., :-1], I2, D2, T, K, keep)



def test_the_search_weight_trades_the_depth_against_the_image():
    """The box moves 1 m along z, but D1 is a depth that has not found it (10 everywhere, as D2): D_diff is least
    with no motion, the L1 error at z = 1. w_g 100 (the default) follows the depth, w_g 0 the image; through the
    model (`search_weight`) too."""
    batch, overrides, (I1, _, I2, D2, T) = _scene(1.0)
    px = box_pixels([BOX], H, W)
    own = owned_rows(px, H * W)
    vectors, keep = torch.zeros(1, 3), torch.ones(1, 1, H, W, dtype=torch.bool)
    assert search_z(vectors, px, own, I1, D2, I2, D2, T, K, keep).z.tolist() == [0.0]
    assert search_z(vectors, px, own, I1, D2, I2, D2, T, K, keep, geometric_weight=0.0).z.tolist() == [1.0]
    blind = {**overrides, "depth": torch.stack([D2, D2], 1)}
    torch.manual_seed(0)
    model = DacsacModel(preset="lite", rigid_boxes=True, box_search=True, splat_upscale=1, search_weight=0.0)
    assert torch.allclose(model(batch, overrides=blind, pairs=[(0, 1)]).pair(0, 1).residual[0, 2, 14:26, 16:30],
                          torch.tensor(1.0))


def test_the_search_cost_options_are_checked():
    with pytest.raises(ValueError, match="box_search"):
        DacsacModel(preset="lite", rigid_boxes=True, search_weight=3.0)
    with pytest.raises(ValueError, match="search_mask"):
        DacsacModel(preset="lite", rigid_boxes=True, box_search=True, search_margin=0.01)
    for bad in (-1.0, float("nan"), float("inf"), True):
        with pytest.raises(ValueError, match="search_weight"):
            DacsacModel(preset="lite", rigid_boxes=True, box_search=True, search_weight=bad)

def test_box_search_needs_rigid_boxes():
    with pytest.raises(ValueError, match="rigid_boxes"):
        DacsacModel(preset="lite", box_search=True)


def test_search_mask_moves_the_part_of_the_box_that_moves():
    """The left columns 16-22 of the box move 1 m along z, its right columns 23-29 do not: the source depth is
    the truth (11 where the moving pixels come from, 10 elsewhere). The search finds z = 1 for the box, and
    with `search_mask` the moving columns move by it and the static ones not at all (their best candidate is no
    cheaper than no motion); without it every box pixel moves."""
    g = torch.Generator().manual_seed(0)
    source = torch.rand(1, 3, H, W, generator=g)
    pose = torch.eye(4).repeat(1, 2, 1, 1)
    pose[0, 1, 0, 3] = 1.0
    D2 = torch.full((1, 1, H, W), Z)
    motion = torch.zeros(1, 3, H, W)
    motion[0, 2, 14:26, 16:23] = 1.0
    true_warp = inverse_warp(source, D2, pose[:, 1], K, residual=motion)
    D1 = torch.full((1, 1, H, W), Z)
    u, v = true_warp.pixels[0, :, 14:26, 16:23].flatten(1)
    for du in (0, 1):
        for dv in (0, 1):
            D1[0, 0, (v.floor() + dv).long(), (u.floor() + du).long()] = Z + 1.0
    batch = {"images": torch.stack([source, true_warp.image], 1), "K": K, "boxes": [[BOX, BOX]]}
    overrides = {"depth": torch.stack([D1, D2], 1), "pose": pose}
    torch.manual_seed(0)
    masked = DacsacModel(preset="lite", rigid_boxes=True, box_search=True, search_mask=True, splat_upscale=1)
    z = masked(batch, overrides=overrides, pairs=[(0, 1)]).pair(0, 1).residual[0, 2]
    inner_moving, inner_static = z[15:25, 17:22], z[15:25, 24:29]  # a pixel off the boundary
    assert (inner_moving == 1.0).float().mean() >= 0.9
    assert (inner_static == 0.0).float().mean() >= 0.9
    assert set(z[14:26, 16:30].unique().tolist()) <= {0.0, 1.0}  # a 0-or-1 mask times the box's v_z
    plain = DacsacModel(preset="lite", rigid_boxes=True, box_search=True, splat_upscale=1)
    plain.load_state_dict(masked.state_dict())
    assert (plain(batch, overrides=overrides, pairs=[(0, 1)]).pair(0, 1).residual[0, 2, 14:26, 16:30] > 0.5).all()


def test_search_mask_needs_box_search_and_box_owner_is_checked():
    with pytest.raises(ValueError, match="box_search"):
        DacsacModel(preset="lite", rigid_boxes=True, search_mask=True)
    with pytest.raises(ValueError, match="box_owner"):
        DacsacModel(preset="lite", rigid_boxes=True, box_owner="nearest")
    with pytest.raises(ValueError, match="rigid_boxes"):
        DacsacModel(preset="lite", box_owner="depth")


def test_depth_groups_fill_the_seed_by_depth_box_by_box():
    """Box 0: seed at depth 10 (log mean log 10), rest at 10.5, 30, 40 -> 10.5 joins (|log 1.05| < its distance
    to the rest's mean). Box 1 has no seed: nothing moves. Box 2 is all seed: all move."""
    seed = torch.tensor([True, False, False, False, False, False, True, True])
    depth = torch.tensor([10.0, 10.5, 30.0, 40.0, 5.0, 6.0, 7.0, 70.0])
    box = torch.tensor([0, 0, 0, 0, 1, 1, 2, 2])
    rest = (math.log(10.5) + math.log(30.0) + math.log(40.0)) / 3
    assert abs(math.log(10.5) - math.log(10.0)) < abs(math.log(10.5) - rest)  # the hand check of row 1
    assert depth_groups(seed, depth, box, 3).tolist() == [True, True, False, False, False, False, True, True]

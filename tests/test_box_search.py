"""loss.box_search: the per-box search along z finds a known motion; its loss by hand; clear errors."""

import dataclasses

import pytest
import torch

from dacsac_lite.box_search import SEARCH_STEPS, box_search_loss, candidate_fields, ego_scale, search_targets
from dacsac_lite.geometry import inverse_warp
from dacsac_lite.objective import LossOptions, objective
from dacsac_lite.pipeline import DacsacModel

H, W, Z = 40, 48, 10.0
BOX = torch.tensor([[16.0, 14.0, 30.0, 26.0]])  # columns 16-29, rows 14-25


def _scene(z_true: float, image_texture: bool = True):
    """Camera 1 m along x between frames, a plane at depth 10; the box's pixels also move z_true along z.

    Frame 0 is the source, frame 1 the target, built from frame 0 by Eq. 2 with the box's motion: at z = z_true
    the search's warp reproduces the target exactly."""
    K = torch.tensor([[[40.0, 0.0, W / 2], [0.0, 40.0, H / 2], [0.0, 0.0, 1.0]]])
    g = torch.Generator().manual_seed(0)
    source = torch.rand(1, 3, H, W, generator=g) if image_texture else torch.full((1, 3, H, W), 0.5)
    pose = torch.eye(4).repeat(1, 2, 1, 1)
    pose[0, 1, 0, 3] = 1.0  # T_1_to_0 = inverse(P_0) P_1: one unit along x
    D1, D2 = torch.full((1, 1, H, W), Z + z_true), torch.full((1, 1, H, W), Z)
    motion = torch.zeros(1, 3, H, W)
    motion[0, 2, 14:26, 16:30] = z_true
    target = inverse_warp(source, D2, pose[:, 1], K, residual=motion).image
    batch = {"images": torch.stack([source, target], 1), "K": K, "boxes": [[BOX, BOX]]}
    overrides = {"depth": torch.stack([D1, D2], 1), "pose": pose}
    return batch, overrides


def _outputs(z_true: float, image_texture: bool = True):
    torch.manual_seed(0)
    model = DacsacModel(preset="lite", rigid_boxes=True, splat_upscale=1)
    batch, overrides = _scene(z_true, image_texture)
    return model(batch, overrides=overrides, pairs=[(0, 1)]), batch, model


def test_candidate_fields_move_each_box_pixel_by_its_x_y_and_each_z():
    vectors = torch.tensor([[0.5, -0.25, 9.0]])
    owner = torch.full((2 * 3,), -1)
    owner[[1, 2]] = 0  # pixels 1 and 2 of a 2 x 3 image belong to box 0
    fields = candidate_fields(vectors, torch.tensor([-1.0, 2.0]), owner, (1, 3, 2, 3))
    assert fields.shape == (2, 3, 2, 3)
    assert fields[1, :, 0, 2].tolist() == [0.5, -0.25, 2.0] and fields[0, :, 0, 1].tolist() == [0.5, -0.25, -1.0]
    assert fields[:, :, 0, 0].abs().max() == 0 and fields[:, :, 1].abs().max() == 0


def test_search_finds_the_boxes_motion_along_z_from_the_photometric_error():
    out, batch, _ = _outputs(1.0)
    assert float(ego_scale(out.stacked.T_2_to_1)) == pytest.approx(1.0)
    assert 1.0 in SEARCH_STEPS.tolist()
    z, found = search_targets(out, [BOX], 1.0, 0.0, (0.3, 1.5), 3)
    assert z.tolist() == pytest.approx([1.0]) and found.tolist() == [True]
    z, _ = search_targets(_outputs(-1.5)[0], [BOX], 1.0, 0.0, (0.3, 1.5), 3)
    assert z.tolist() == pytest.approx([-1.5])


def test_search_finds_it_from_the_depth_inconsistency_alone():
    """A flat grey image: L1 sees nothing; D_diff = |10 + z - (10 + 0.5)| / (...) is least at z = 0.5."""
    out, _, _ = _outputs(0.5, image_texture=False)
    z, _ = search_targets(out, [BOX], 0.0, 1.0, (0.3, 1.5), 3)
    assert z.tolist() == pytest.approx([0.5])


def test_box_search_loss_by_hand_and_in_the_objective():
    out, batch, model = _outputs(1.0)
    v = out.box_vectors.detach()
    assert v.shape == (1, 3) and out.box_vectors.requires_grad
    loss = box_search_loss(out, [BOX], 1.0, 0.0, (0.3, 1.5), 3)
    assert float(loss.detach()) == pytest.approx(abs(float(v[0, 2]) - 1.0), rel=1e-5)  # |v_z - z*| / 1 m of ego motion
    _, terms = objective(out, batch, {"p": 1.0}, LossOptions(box_search=2.0))
    assert float(terms["bs"].detach()) == pytest.approx(2.0 * float(loss.detach()), rel=1e-5)
    _, plain = objective(out, batch, {"p": 1.0}, LossOptions())
    assert "bs" not in plain
    terms["bs"].backward()  # v_z < 1: the loss pulls it up through the residual decoder
    assert any(p.grad is not None and p.grad.abs().max() > 0 for p in model.motion_net.residual_decoder.parameters())


def test_box_search_errors():
    with pytest.raises(ValueError, match="box_search"):
        LossOptions(box_search=-1.0)
    torch.manual_seed(0)
    dense = DacsacModel(preset="lite", splat_upscale=1)
    batch, overrides = _scene(1.0)
    out = dense(batch, overrides=overrides, pairs=[(0, 1)])
    assert out.box_vectors is None
    with pytest.raises(ValueError, match="rigid_boxes"):
        objective(out, batch, {"p": 1.0}, LossOptions(box_search=1.0))
    rigid, _, _ = _outputs(1.0)
    with pytest.raises(ValueError, match="box vectors"):
        search_targets(rigid, [torch.zeros(0, 4)], 1.0, 0.0, (0.3, 1.5), 3)


def test_sign_mode_costs_nothing_on_the_searched_side_of_zero():
    out, _, _ = _outputs(1.0)  # z* = +1
    for v_z, want in ((-0.3, 0.3), (0.3, 0.0), (2.5, 0.0)):
        moved = dataclasses.replace(out, box_vectors=torch.tensor([[0.0, 0.0, v_z]]))
        assert float(box_search_loss(moved, [BOX], 1.0, 0.0, (0.3, 1.5), 3, mode="sign")) == pytest.approx(want)
        l1 = float(box_search_loss(moved, [BOX], 1.0, 0.0, (0.3, 1.5), 3, mode="l1"))
        assert l1 == pytest.approx(abs(v_z - 1.0))
    with pytest.raises(ValueError, match="box_search_mode"):
        LossOptions(box_search_mode="l2")

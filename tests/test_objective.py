"""Tests of dacsac_lite.objective: the options inside the losses against hand values, and the weight ramp."""

import dataclasses
import math

import pytest
import torch

from dacsac_lite.csac import csac_loss
from dacsac_lite.data.synthetic import render_sequence
from dacsac_lite.losses import (blur, height_prior_loss, min_reprojection_mask, motion_sparsity_loss, normalize_motion,
                                photometric_error, photometric_loss, sample_at)
from dacsac_lite.objective import LossOptions, objective, objective_profile, photometric_evidence, ramped_weights
from dacsac_lite.pipeline import DacsacModel, gt_residual_overrides


@pytest.fixture(scope="module")
def street():
    """A pair (source 1, target 0) of synthetic frames with moving cars, true depth and poses: the batch and the output."""
    seq = render_sequence(2, 48, 160, seed=3)
    batch = {"images": seq.images[None], "K": seq.K[None], "boxes": [seq.boxes]}
    torch.manual_seed(0)
    model = DacsacModel(preset="lite")
    with torch.no_grad():
        out = model(batch, overrides={"depth": seq.depth[None], "pose": seq.cam_to_world[None]}, pairs=[(1, 0)])
    return batch, out


def test_the_synthetic_road_lies_on_the_road_plane_of_the_camera_height(street):
    """L_rp of the true depth is ~0 at the synthetic camera's 1.65 m (a mean |log| of 6e-4: a few band pixels
    off the road) and log 2 at half of it."""
    batch, out = street
    _, terms = objective(out, batch, {"rp": 1.0})
    assert terms["rp"].item() < 1e-3
    _, half = objective(out, batch, {"rp": 1.0}, LossOptions(camera_height=1.65 / 2))
    assert abs(half["rp"].item() - math.log(2)) < 1e-3


def test_blurred_photometric_terms_are_averaged_with_the_full_resolution_term(street):
    batch, out = street
    pair = out.pair(1, 0)
    mask = pair.valid & pair.ego_valid
    options = LossOptions(photometric_blur=[2.0, 4.0])
    _, terms = objective(out, batch, {"p": 1.0}, options)
    by_hand = [photometric_loss(batch["images"][:, 0], pair.warped_image, mask, pair.inconsistency, None)]
    for sigma in (2.0, 4.0):
        source, target = blur(batch["images"][:, 1], sigma), blur(batch["images"][:, 0], sigma)
        by_hand.append(photometric_loss(target, sample_at(source, pair.pixels), mask, pair.inconsistency, None))
    assert torch.allclose(terms["p"], sum(by_hand) / 3, atol=1e-6)
    _, plain = objective(out, batch, {"p": 1.0})
    assert torch.allclose(plain["p"], by_hand[0], atol=1e-6)


def test_l1_only_photometric_and_ssim_window(street):
    batch, out = street
    pair = out.pair(1, 0)
    mask = pair.valid & pair.ego_valid
    weight = 1.0 - pair.inconsistency
    l1 = ((batch["images"][:, 0] - pair.warped_image).abs().mean(1, keepdim=True) * weight)[mask].sum() / mask.sum()
    _, terms = objective(out, batch, {"p": 1.0}, LossOptions(gammas=[1.0, 0.0]))
    assert torch.allclose(terms["p"], l1, atol=1e-6)
    _, w3 = objective(out, batch, {"p": 1.0})
    _, w7 = objective(out, batch, {"p": 1.0}, LossOptions(ssim_window=7))
    assert not torch.allclose(w3["p"], w7["p"])


def test_the_auto_mask_uses_the_ssim_window_of_l_p(street):
    batch, out = street
    pair = out.pair(1, 0)
    target, source, gammas = batch["images"][:, 0], batch["images"][:, 1], (0.3, 1.5)

    def masked(window):  # Monodepth2's comparison, written out with the window of L_p
        better = photometric_error(target, pair.warped_image, gammas, window) < photometric_error(target, source, gammas, window)
        return pair.valid & pair.ego_valid & better

    assert (masked(7) != masked(3)).any()  # the window changes which pixels the mask keeps
    _, terms = objective(out, batch, {"p": 1.0}, LossOptions(auto_mask=True, ssim_window=7))
    by_hand = photometric_loss(target, pair.warped_image, masked(7), pair.inconsistency, None, gammas, 7)
    assert torch.allclose(terms["p"], by_hand, atol=1e-6)


def test_min_reprojection_scores_each_target_pixel_by_its_better_source():
    """True depth and poses, target 1 seen from frames 0 and 2; frame 0's right half painted over (as a car that
    hides it would): the mean over the pairs counts the painted pixels, the minimum takes frame 2 there, and
    equals the mean over the target's pixels of the error of the source with the lower one (then weighted by
    1 - D_diff, as L_p is)."""
    seq = render_sequence(3, 48, 160, seed=3)
    images = seq.images.clone()
    images[0, :, :, 80:] = 0.5
    batch = {"images": images[None], "K": seq.K[None], "boxes": [seq.boxes]}
    torch.manual_seed(0)
    with torch.no_grad():
        out = DacsacModel(preset="lite")(batch, residual_enabled=False, pairs=[(0, 1), (2, 1)],
                                         overrides={"depth": seq.depth[None], "pose": seq.cam_to_world[None]})
    options = LossOptions(gammas=[1.0, 0.0], mask_disoccluded=False)
    _, mean = objective(out, batch, {"p": 1.0}, options)
    _, best = objective(out, batch, {"p": 1.0}, dataclasses.replace(options, min_reprojection=True))
    a, b = out.pair(0, 1), out.pair(2, 1)
    target = images[None, 1]
    inf = torch.tensor(float("inf"))
    l1 = [torch.where(p.valid, (target - p.warped_image).abs().mean(1, keepdim=True), inf) for p in (a, b)]
    weighted = [e * (1 - p.inconsistency) for e, p in zip(l1, (a, b))]  # L_p's weight, after the choice
    low = torch.where(l1[0] <= l1[1], weighted[0], weighted[1])
    by_hand = low[torch.isfinite(low)].mean()
    assert torch.allclose(best["p"], by_hand, atol=1e-6)
    assert best["p"] < 0.6 * mean["p"]  # 0.042 against 0.073
    keep = min_reprojection_mask(torch.cat(l1).nan_to_num(posinf=9.0), torch.cat([a.valid, b.valid]), [1, 1])
    seen_by_2 = b.valid[..., 80:]
    # the painted half: frame 2 on 95 % of the pixels it sees (frame 0's flat 0.5 gray fits some road pixels)
    assert keep[:1, ..., 80:][seen_by_2].float().mean() < 0.1


def test_translation_normalisation_of_the_sparsity_term(street):
    batch, out = street
    pair = out.pair(1, 0)
    field = torch.zeros_like(pair.residual)
    field[:, 2, 10:20, 30:60] = 0.5
    out = dataclasses.replace(out, stacked=dataclasses.replace(out.stacked, residual=field))  # one pair: P*B = B
    total = pair.T_2_to_1[:, :3, 3, None, None] + field
    rms = (3 * total.square().mean()).sqrt()
    _, terms = objective(out, batch, {"mp": 1.0}, LossOptions(motion_normalization="translation"))
    assert torch.allclose(terms["mp"], motion_sparsity_loss(field / rms), atol=1e-6)
    assert torch.allclose(normalize_motion(field, total), field / rms, atol=1e-6)
    _, plain = objective(out, batch, {"mp": 1.0})
    assert torch.allclose(plain["mp"], motion_sparsity_loss(field))


def test_ramped_weights_grow_linearly_then_stay():
    weights = {"p": 1.0, "mr": 0.2}
    assert ramped_weights(weights, {"mr": 4}, 0) == {"p": 1.0, "mr": pytest.approx(0.05)}
    assert ramped_weights(weights, {"mr": 4}, 1)["mr"] == pytest.approx(0.1)
    assert ramped_weights(weights, {"mr": 4}, 3)["mr"] == pytest.approx(0.2)
    assert ramped_weights(weights, {"mr": 4}, 100)["mr"] == pytest.approx(0.2)
    assert ramped_weights(weights, {}, 0) == weights
    with pytest.raises(ValueError, match="ramp_steps"):
        LossOptions(ramp_steps={"photo": 10})


def _boxed_residual(**model_options) -> tuple[torch.Tensor, torch.Tensor, list[list[float]], DacsacModel, dict]:
    """An untrained model's residual [3,H,W] of pair (1, 0) on a synthetic street, its boxes' pixels [H,W], boxes."""
    seq = render_sequence(2, 48, 160, seed=3)
    batch = {"images": seq.images[None], "K": seq.K[None], "boxes": [seq.boxes]}
    torch.manual_seed(0)
    model = DacsacModel(preset="lite", **model_options)
    with torch.no_grad():
        residual = model(batch, pairs=[(1, 0)]).pair(1, 0).residual[0]
    inside = torch.zeros(48, 160, dtype=torch.bool)
    for x1, y1, x2, y2 in seq.boxes[0].tolist():
        inside[int(y1):int(y2), int(x1):int(x2)] = True  # the synthetic boxes are integer pixel bounds
    return residual, inside, seq.boxes[0].tolist(), model, {"images": batch["images"], "K": batch["K"]}


def test_residual_in_boxes_zeroes_the_field_outside_the_boxes():
    residual, inside, _, model, no_boxes = _boxed_residual(residual_in_boxes=True)
    assert (residual[:, ~inside] == 0).all() and (residual[:, inside] != 0).any()
    with pytest.raises(KeyError, match="residual_in_boxes"):
        model(no_boxes, pairs=[(1, 0)])


def test_rigid_boxes_model_moves_each_box_by_one_vector():
    residual, inside, boxes, model, no_boxes = _boxed_residual(rigid_boxes=True)
    assert (residual[:, ~inside] == 0).all()
    x1, y1, x2, y2 = (int(c) for c in max(boxes, key=lambda b: (b[2] - b[0]) * (b[3] - b[1])))
    block = residual[:, y1:y2, x1:x2].flatten(1)  # the largest box: one vector on all its pixels, not zero
    assert block.abs().max() > 0 and torch.allclose(block, block[:, :1].expand_as(block))
    with pytest.raises(KeyError, match="rigid_boxes"):
        model(no_boxes, pairs=[(1, 0)])


def test_objective_profile_runs_from_no_motion_to_the_truth():
    seq = render_sequence(3, 48, 160, seed=3)
    batch = {"images": seq.images[None], "K": seq.K[None], "boxes": [seq.boxes], "gt_depth": seq.depth[None],
             "gt_pose": seq.cam_to_world[None], "gt_residual": seq.residual[None]}
    profile = objective_profile(DacsacModel(preset="lite"), batch, {"p": 1.0, "mp": 1.0, "mc": 1.0}, scales=(0.0, 1.0))
    assert list(profile) == [0.0, 1.0] and set(profile[0.0]) == {"p", "mp"}  # L_mc left out
    assert profile[0.0]["mp"] == 0.0 and profile[1.0]["mp"] > 0  # a zero field is not sparse-penalised
    assert profile[1.0]["p"] < profile[0.0]["p"]  # the true field aligns the moving cars


def test_photometric_evidence_gates_the_foreground_term_of_eq5():
    """loss.mr_gate: Eq. 5's fg term only where the residual warp beats the rigid one (none for a zero field)."""
    seq = render_sequence(2, 48, 160, seed=3)
    batch = {"images": seq.images[None], "K": seq.K[None], "boxes": [seq.boxes]}
    given = {"depth": seq.depth[None], "pose": seq.cam_to_world[None]}
    model = DacsacModel(preset="lite")
    truth = gt_residual_overrides(seq.residual[None])
    with torch.no_grad():
        still = model(batch, overrides={**given, "residual": {k: 0 * v for k, v in truth.items()}}, pairs=list(truth))
        moved = model(batch, overrides={**given, "residual": truth}, pairs=list(truth))
    assert not photometric_evidence(still).any()  # the final warp is the rigid warp: never better
    gate = photometric_evidence(moved)[0, 0].bool()
    car = seq.residual[0].norm(dim=0) > 0.05  # the truth moves these pixels of frame 0 (the target)
    near = torch.nn.functional.max_pool2d(car[None].float(), 3, 1, 1)[0].bool()  # SSIM's 3x3 window sees the car
    assert gate[car].float().mean() > 0.5 and not gate[~near].any()  # a static pixel warps as the rigid warp
    options = LossOptions(mr_gate="photometric", csac_hypotheses=None)
    _, gated = objective(still, batch, {"mr": 1.0}, options)
    result = csac_loss(still.pair(1, 0).residual, still.depths[:, 0], [seq.boxes[0]], num_hypotheses=None)
    bg = int(result.bg_count.sum())  # a zero field: every vector at its set's refined motion, 1 - F(0) each
    assert float(gated["mr"]) == pytest.approx((1 - 1 / (1 + math.exp(-6.0))) * bg / result.num_pixels, rel=1e-4)
    with pytest.raises(ValueError, match="mr_gate"):
        LossOptions(mr_gate="always")


def test_height_depth_reaches_l_h():
    """loss.height_depth: L_h from every box pixel (the paper's) or from the box's nearer pixels."""
    seq = render_sequence(2, 48, 160, seed=3)
    batch = {"images": seq.images[None], "K": seq.K[None], "boxes": [seq.boxes]}
    with torch.no_grad():
        out = DacsacModel(preset="lite")(batch, overrides={"depth": seq.depth[None], "pose": seq.cam_to_world[None]},
                                         residual_enabled=False)
    _, box = objective(out, batch, {"h": 1.0}, LossOptions())
    _, fg = objective(out, batch, {"h": 1.0}, LossOptions(height_depth="foreground"))
    frames = seq.depth  # [S,1,H,W]: the true depth, L_h of each frame's boxes by hand
    want = height_prior_loss(frames, list(seq.boxes), seq.K[None].repeat(2, 1, 1), out.height_prior.detach(), foreground=True)
    h_fg, h_box = fg["h"].item(), box["h"].item()
    assert h_fg == pytest.approx(want.item(), rel=1e-5) and h_fg != pytest.approx(h_box)
    with pytest.raises(ValueError, match="height_depth"):
        LossOptions(height_depth="mask")

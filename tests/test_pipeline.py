"""Tests of dacsac_lite.pipeline: shapes, the rigid special case, gradients, and the losses at the synthetic truth."""

import dataclasses

import pytest
import torch

from dacsac_lite.data.synthetic import render_sequence
from dacsac_lite.geometry import backproject, inverse_warp, invert_pose, pose_vec2mat
from dacsac_lite.losses import geometric_loss, motion_consistency_loss, photometric_loss
from dacsac_lite.objective import LOSS_KEYS, LossOptions, objective
from dacsac_lite.csac import csac_loss
from dacsac_lite.pipeline import (
    CSAC_SEED,
    DacsacModel,
    PairFields,
    default_pairs,
    evaluating,
    gt_residual_overrides,
    inverse_consistent_poses,
    rigid_box_field,
    segment,
)
from dacsac_lite.train.phases import LOSS_KEYS as PHASE_LOSS_KEYS
from dacsac_lite.train.phases import get_phase

ALL_WEIGHTS = {k: 1.0 for k in LOSS_KEYS}


def _random_batch(B=2, S=3, H=40, W=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    K = torch.tensor([[50.0, 0.0, (W - 1) / 2], [0.0, 50.0, (H - 1) / 2], [0.0, 0.0, 1.0]]).expand(B, 3, 3).clone()
    boxes = [[torch.tensor([[10.0, 12.0, 30.0, 30.0]]) for _ in range(S)] for _ in range(B)]  # fits 36x48
    return {"images": torch.rand(B, S, 3, H, W, generator=g), "K": K, "boxes": boxes}


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return DacsacModel(preset="lite")


@pytest.fixture(scope="module")
def world():
    """Three synthetic frames at the lite size with moving cars in view."""
    seq = render_sequence(3, 64, 208, seed=0)
    assert seq.moving_masks[1].sum() > 200  # the checks below need moving pixels
    return seq


def gt_residual(seq, a: int, b: int) -> torch.Tensor:
    """Residual of the pair (I1 = a, I2 = b) on frame b's grid, `X_a - T_b_to_a X_b`, from object poses: [3,H,W]."""
    cam_a, cam_b = seq.cam_to_world[a], seq.cam_to_world[b]
    X_b = backproject(seq.depth[b][None], seq.K[None])[0].reshape(3, -1)
    W_b = cam_b[:3, :3] @ X_b + cam_b[:3, 3:]
    step = seq.object_poses[a] @ torch.linalg.inv(seq.object_poses[b])  # [M,4,4], identity for parked cars
    ids = seq.instance_masks[b, 0].reshape(-1)
    W_a = W_b.clone()
    sel = ids > 0
    M = step[ids[sel] - 1]
    W_a[:, sel] = (M[:, :3, :3] @ W_b[:, sel].T[:, :, None])[:, :, 0].T + M[:, :3, 3].T
    return (cam_a[:3, :3].T @ (W_a - W_b)).reshape(seq.residual.shape[1:])


def _world_batch(seq):
    return {"images": seq.images[None], "K": seq.K[None], "boxes": [seq.boxes]}


def _gt_overrides(seq, pairs, with_residual=True):
    out = {"depth": seq.depth[None], "pose": seq.cam_to_world[None]}
    if with_residual:
        out["residual"] = {(a, b): gt_residual(seq, a, b)[None] for a, b in pairs}
    return out


# ----------------------------------------------------------------------------------------------


def test_default_pairs_and_loss_keys():
    assert default_pairs(3) == [(0, 1), (1, 0), (2, 1), (1, 2)]
    assert default_pairs(2) == [(0, 1), (1, 0)]
    assert LOSS_KEYS == PHASE_LOSS_KEYS


def test_output_shapes(model):
    B, S, H, W = 2, 3, 36, 48
    batch = _random_batch(B, S, H, W)
    out = model(batch)
    assert out.depths.shape == (B, S, 1, H, W) and (out.depths > 0).all()
    assert [(p.source, p.target) for p in out.pairs] == default_pairs(S)
    shapes = {
        "T_1_to_2": (B, 4, 4),
        "T_2_to_1": (B, 4, 4),
        "ego_image": (B, 3, H, W),
        "ego_depth": (B, 1, H, W),
        "ego_valid": (B, 1, H, W),
        "residual": (B, 3, H, W),
        "warped_image": (B, 3, H, W),
        "valid": (B, 1, H, W),
        "pixels": (B, 2, H, W),
        "computed_depth": (B, 1, H, W),
        "projected_depth": (B, 1, H, W),
        "inconsistency": (B, 1, H, W),
        "consistent": (B, 1, H, W),
    }
    for p in out.pairs:
        for name, shape in shapes.items():
            assert tuple(getattr(p, name).shape) == shape, name
        assert p.ego_valid.dtype == p.valid.dtype == p.consistent.dtype == torch.bool
        for mode in ("ego", "res"):
            assert set(p.attention[mode]) == {"layer2.1", "layer3.1", "layer4.1"}
            for m in p.attention[mode].values():
                assert m.shape[:2] == (B, 1)
                assert torch.allclose(m.sum(dim=(2, 3)), torch.ones(B, 1), atol=1e-4)  # softmax over positions
    # each ordered ego call is used twice: T_2_to_1 of (a, b) is T_1_to_2 of (b, a)
    assert torch.equal(out.pair(0, 1).T_2_to_1, out.pair(1, 0).T_1_to_2)


def test_pairs_are_views_of_the_stacked_fields(model):
    B, S = 2, 3
    out = model(_random_batch(B, S))
    P = len(out.pair_keys)
    assert out.pair_keys == default_pairs(S)
    for f in dataclasses.fields(PairFields):
        stacked = getattr(out.stacked, f.name)
        assert stacked.shape[0] == P * B, f.name  # pair-major: pair i is rows i*B:(i+1)*B
        for i, p in enumerate(out.pairs):
            view = getattr(p, f.name)
            assert view.untyped_storage().data_ptr() == stacked.untyped_storage().data_ptr(), f.name  # no copy
            assert torch.equal(view, stacked[i * B:(i + 1) * B])
    p = out.pair(2, 1)
    for mode in ("ego", "res"):
        for block, m in out.attention[mode].items():
            assert m.shape[0] == P * B
            assert p.attention[mode][block].untyped_storage().data_ptr() == m.untyped_storage().data_ptr()
            assert torch.equal(p.attention[mode][block], m[2 * B:3 * B])
    with pytest.raises(dataclasses.FrozenInstanceError):  # a field set on a view would not reach the objective
        p.residual = torch.zeros_like(p.residual)
    with pytest.raises(KeyError, match="no pair"):
        out.pair(0, 2)


def test_the_attention_maps_are_those_of_each_call(model):
    batch, pairs = _random_batch(), [(2, 1), (0, 1)]  # the ego calls (2,1), (1,2), (0,1), (1,0): not in pair order
    with evaluating(model), torch.no_grad():  # eval: BatchNorm treats every sample alone
        out = model(batch, pairs=pairs)
        for a, b in pairs:
            p = out.pair(a, b)
            I1, D1, I2, D2 = out.images[:, a], out.depths[:, a], out.images[:, b], out.depths[:, b]
            _, ego = model.motion_net.ego_vector(I1, D1, I2, D2, with_attention=True)
            _, res = model.motion_net.residual(p.ego_image, p.ego_depth, I2, D2, with_attention=True)
            for mode, maps in (("ego", ego), ("res", res)):
                assert set(p.attention[mode]) == set(maps) == {"layer2.1", "layer3.1", "layer4.1"}
                for block, m in maps.items():
                    torch.testing.assert_close(p.attention[mode][block], m, rtol=1e-4, atol=1e-6)
        assert model(batch, overrides={"pose": torch.eye(4).repeat(2, 3, 1, 1)}).attention["ego"] == {}


def test_residual_off_is_the_rigid_inverse_warp(model, monkeypatch):
    batch = _random_batch()

    def not_called(*args, **kwargs):
        raise AssertionError("the residual branch ran in phase 1")

    monkeypatch.setattr(model.motion_net, "residual", not_called)
    out = model(batch, residual_enabled=False)
    for p in out.pairs:
        assert torch.equal(p.residual, torch.zeros_like(p.residual))
        assert p.attention["res"] == {}
        rigid = inverse_warp(out.images[:, p.source], out.depths[:, p.target], p.T_2_to_1, out.K)
        assert torch.allclose(p.warped_image, rigid.image, atol=1e-6)
        assert torch.equal(p.valid, rigid.valid)


def test_gradients_reach_depth_ego_and_residual_branches(model):
    batch = _random_batch(B=1, S=2, H=36, W=48)
    model.zero_grad()
    total, terms = objective(model(batch), batch, get_phase(3).weights)
    assert set(terms) == set(get_phase(3).weights)
    total.backward()
    groups = {
        "depth_net": model.depth_net,
        "encoder": model.motion_net.encoder,
        "ego_decoder": model.motion_net.ego_decoder,
        "residual_decoder": model.motion_net.residual_decoder,
    }
    for name, module in groups.items():
        grads = [p.grad for p in module.parameters() if p.grad is not None]
        assert grads and all(torch.isfinite(g).all() for g in grads), name
        assert sum(g.abs().sum() for g in grads) > 0, f"no gradient reaches {name}"
    assert model.height_prior.grad is not None and model.height_prior.grad != 0
    model.zero_grad()


def test_objective_skips_zero_and_absent_weights(model, monkeypatch):
    batch = _random_batch(B=1)
    out = model(batch, residual_enabled=False)
    import dacsac_lite.objective as objective_module

    def not_computed(*args, **kwargs):
        raise AssertionError("a term of weight 0 was computed")

    motion_terms = ("motion_regularization_loss", "motion_smoothness_loss")
    for fn in motion_terms + ("motion_sparsity_loss", "motion_consistency_loss"):
        monkeypatch.setattr(objective_module, fn, not_computed)
    total, terms = objective(out, batch, {**get_phase(1).weights, "mr": 0.0})
    assert set(terms) == {"p", "g", "s", "h"}
    assert torch.allclose(total, sum(terms.values()))
    with pytest.raises(ValueError, match="unknown loss weight keys"):
        objective(out, batch, {"p": 1.0, "photo": 1.0})
    with pytest.raises(ValueError, match="must be a finite number"):
        objective(out, batch, {"p": -1.0})


def test_weighted_terms_scale_with_weights(model):
    batch = _random_batch(B=1)
    with torch.no_grad():
        out = model(batch)
        _, one = objective(out, batch, ALL_WEIGHTS, LossOptions(csac_hypotheses=None))
        _, two = objective(out, batch, {k: 2.0 for k in LOSS_KEYS}, LossOptions(csac_hypotheses=None))
    for k in LOSS_KEYS:
        assert torch.isfinite(one[k]) and torch.allclose(two[k], 2 * one[k]), k


def test_bad_overrides_and_batches(model):
    batch = _random_batch(B=1)
    with pytest.raises(ValueError, match="unknown override keys"):
        model(batch, overrides={"flow": None})
    with pytest.raises(ValueError, match="override 'depth' must have shape"):
        model(batch, overrides={"depth": torch.ones(1, 3, 1, 5, 5)})
    with pytest.raises(ValueError, match="strictly positive"):
        model(batch, overrides={"depth": torch.zeros(1, 3, 1, 40, 64)})
    with pytest.raises(ValueError, match=r"no field for pairs \[\(1, 0\)"):
        model(batch, overrides={"residual": {(0, 1): torch.zeros(1, 3, 40, 64)}}, pairs=[(0, 1), (1, 0)])
    with pytest.raises(ValueError, match="not two different frames"):
        model(batch, pairs=[(0, 3)])
    with pytest.raises(ValueError, match=r"images'\] must have shape \[B,S,3,H,W\], got \[1, 3, 40, 64\]"):
        model({"images": torch.rand(1, 3, 40, 64), "K": batch["K"]})
    with pytest.raises(KeyError, match="'K'"):
        model({"images": batch["images"]})


# ----------------------------------------------------------------------------------------------
# The losses at the synthetic truth
# ----------------------------------------------------------------------------------------------


def test_gt_residual_helper_matches_the_world(world):
    """The backward residual helper, run forwards, reproduces the world's own residual (target t, source t+1)."""
    for t in range(2):
        assert torch.allclose(gt_residual(world, t + 1, t), world.residual[t], atol=1e-4)
    assert torch.allclose(gt_residual_overrides(world.residual[None])[(2, 1)], world.residual[1][None])


def _region_losses(out, seq):
    """L_p and L_g (objective's masks) of every pair on static and on moving pixels of frame 2."""
    res = {}
    for p in out.pairs:
        moving = seq.moving_masks[p.target][None]
        mask = p.valid & p.ego_valid
        for region, m in (("static", mask & ~moving), ("moving", mask & moving)):
            lp = photometric_loss(out.images[:, p.target], p.warped_image, m, p.inconsistency, threshold=None)
            lg = geometric_loss(p.computed_depth, p.projected_depth, m)
            res[(p.source, p.target, region)] = (lp.item(), lg.item())
    return res


def test_photometric_and_geometric_losses_vanish_at_the_truth_only_with_the_residual(model, world):
    batch = _world_batch(world)
    pairs = default_pairs(3)
    with torch.no_grad():
        truth = model(batch, overrides=_gt_overrides(world, pairs))
        rigid = model(batch, overrides=_gt_overrides(world, pairs, with_residual=False), residual_enabled=False)
    at_truth, no_res = _region_losses(truth, world), _region_losses(rigid, world)
    for a, b in pairs:
        # baseline: the unwarped source as the prediction of the target
        unwarped = photometric_loss(world.images[b][None], world.images[a][None]).item()
        for region in ("static", "moving"):
            lp, lg = at_truth[(a, b, region)]
            # at 208x64 the cars' small parts (wheels, glass edges) leave a resampling floor of up to 0.39 x
            assert lp < 0.4 * unwarped, (a, b, region, lp, unwarped)
            assert lg < 0.02, (a, b, region, lg)
        # static pixels do not care about the residual; moving pixels do
        assert abs(no_res[(a, b, "static")][0] - at_truth[(a, b, "static")][0]) < 0.02
        assert no_res[(a, b, "moving")][0] > 2 * at_truth[(a, b, "moving")][0]  # 2.5x at least on this world
        assert no_res[(a, b, "moving")][1] > 3 * at_truth[(a, b, "moving")][1]
    # the whole objective: the priors L_mp and L_ms do not vanish at the truth; a zero field gives 0
    _, terms = objective(truth, batch, ALL_WEIGHTS)
    _, terms_rigid = objective(rigid, batch, ALL_WEIGHTS)
    assert terms["g"] < 0.02 and terms["p"] < terms_rigid["p"] and terms["g"] < 0.5 * terms_rigid["g"]
    assert terms["mp"] > 0.01 and terms["ms"] > 0 and terms_rigid["mp"] == 0 and terms_rigid["ms"] == 0


def _mean_photometric(model, batch, overrides):
    """L_p over the valid pixels of every default pair (no inconsistency mask), averaged over the pairs."""
    with torch.no_grad():
        out = model(batch, overrides=overrides)
    losses = [photometric_loss(out.images[:, p.target], p.warped_image, p.valid & p.ego_valid) for p in out.pairs]
    return float(torch.stack(losses).mean())


def test_photometric_loss_is_smallest_at_the_truth(model, world):
    """L_p at the truth is not 0 (bilinear resampling blurs the 1-2 px texture and 3x3 SSIM sees it: 0.18 at
    208x64), but every perturbation of depth, pose or residual raises it, and the floor halves with resolution."""
    batch, pairs = _world_batch(world), default_pairs(3)
    truth = _gt_overrides(world, pairs)
    at_truth = _mean_photometric(model, batch, truth)
    pose = truth["pose"].clone()
    pose[:, 2, 0, 3] += 0.1  # the last camera 10 cm to the right
    perturbed = {
        "depth x 0.97": {**truth, "depth": truth["depth"] * 0.97},
        "depth x 1.03": {**truth, "depth": truth["depth"] * 1.03},
        "pose + 10 cm": {**truth, "pose": pose},
        "residual x 0.5": {**truth, "residual": {k: 0.5 * v for k, v in truth["residual"].items()}},
        "residual x 1.5": {**truth, "residual": {k: 1.5 * v for k, v in truth["residual"].items()}},
    }
    for name, overrides in perturbed.items():
        assert _mean_photometric(model, batch, overrides) > at_truth + 0.005, name
    fine = render_sequence(3, 128, 416, seed=0)
    at_fine_truth = _mean_photometric(model, _world_batch(fine), _gt_overrides(fine, pairs))
    assert at_fine_truth < 0.75 * at_truth, (at_fine_truth, at_truth)


def test_cycle_consistency_is_small_for_the_true_fields_only(model, world):
    """L_mc of the true fields in both directions against the true forward field with a zero backward residual."""
    batch = _world_batch(world)
    with torch.no_grad():
        truth = model(batch, overrides=_gt_overrides(world, default_pairs(3)))
    p, rev = truth.pair(2, 1), truth.pair(1, 2)
    mask = p.valid & p.consistent
    consistent = motion_consistency_loss(p.T_2_to_1, p.residual, p.T_1_to_2, rev.residual, p.pixels, mask)
    zero = torch.zeros_like(rev.residual)
    one_way = motion_consistency_loss(p.T_2_to_1, p.residual, p.T_1_to_2, zero, p.pixels, mask)
    assert consistent < 0.02 and consistent < 0.25 * one_way, (consistent, one_way)
    _, terms = objective(truth, batch, {"mc": 1.0})
    assert terms["mc"] < 0.02


def test_inverse_consistent_poses_by_hand():
    """T_ab = vec2mat((v_ab - v_ba) / 2) and T_ba its inverse; an order-blind output moves nothing."""
    forward = torch.tensor([[0.0, 0.0, -1.0, 0.0, 0.02, 0.0]])  # t = (0, 0, -1), small yaw
    blind = torch.tensor([[0.3, 0.1, 0.8, 0.01, 0.0, 0.0]])  # the same for both orders
    poses = inverse_consistent_poses({(0, 1): forward + blind, (1, 0): -forward + blind})
    assert torch.allclose(poses[(0, 1)], pose_vec2mat(forward), atol=1e-6)
    assert torch.allclose(poses[(0, 1)] @ poses[(1, 0)], torch.eye(4)[None], atol=1e-6)
    same = inverse_consistent_poses({(0, 1): blind, (1, 0): blind})
    assert torch.allclose(same[(0, 1)], torch.eye(4)[None]) and torch.allclose(same[(1, 0)], torch.eye(4)[None])


def test_the_model_switch_between_consistent_and_independent_ego_calls():
    torch.manual_seed(0)
    batch = _random_batch(B=1)
    for consistent in (True, False):
        model = DacsacModel(preset="lite", inverse_consistent_ego=consistent).eval()
        with torch.no_grad():
            p = model(batch, residual_enabled=False).pair(0, 1)
        product = p.T_1_to_2 @ p.T_2_to_1
        assert torch.allclose(product, torch.eye(4)[None], atol=1e-5) == consistent


def test_evaluating_sets_eval_and_gives_each_module_its_own_mode_back():
    model = DacsacModel(preset="lite")
    model.depth_net.eval()  # a mixed state: the depth network frozen in eval, the rest training
    with evaluating(model) as m:
        assert m is model and not any(x.training for x in model.modules())
    assert not model.depth_net.training and all(x.training for x in model.motion_net.modules())
    with pytest.raises(RuntimeError), evaluating(model):
        raise RuntimeError("the modes come back after an error too")
    assert model.training and not model.depth_net.training


def test_ego_motion_is_the_forward_pass_camera_motion():
    """`ego_motion(I_a, D_a, I_b, D_b)` (a earlier) = the forward's T_a_to_b, whatever order the pairs come in."""
    torch.manual_seed(0)
    batch = _random_batch(B=2)
    I = batch["images"]
    for consistent in (True, False):
        model = DacsacModel(preset="lite", inverse_consistent_ego=consistent).eval()
        with torch.no_grad():
            out = model(batch, residual_enabled=False)
            D = out.depths
            T_01 = model.ego_motion(I[:, 0], D[:, 0], I[:, 1], D[:, 1])
            T_10 = model.ego_motion(I[:, 1], D[:, 1], I[:, 0], D[:, 0])
            back = invert_pose(T_01) if consistent else T_10
            ahead = model(batch, residual_enabled=False, pairs=[(0, 1)]).pair(0, 1)  # I1 = frame 0, I2 = frame 1
            behind = model(batch, residual_enabled=False, pairs=[(1, 0)]).pair(1, 0)  # I1 = frame 1, I2 = frame 0
        for forward, backward in ((ahead.T_1_to_2, ahead.T_2_to_1), (behind.T_2_to_1, behind.T_1_to_2)):
            assert torch.allclose(forward, T_01, atol=1e-6) and torch.allclose(backward, back, atol=1e-6)
        assert torch.allclose(T_10 @ T_01, torch.eye(4).expand(2, 4, 4), atol=1e-5) == consistent


def test_segment_is_repeatable_and_is_csac_with_the_seeded_generator(world):
    residual, depth, boxes = world.residual[1:2], world.depth[1:2], [world.boxes[1]]
    a, b = segment(residual, depth, boxes), segment(residual, depth, boxes, relative_floor=0.0)
    want = csac_loss(residual, depth, boxes, generator=torch.Generator().manual_seed(CSAC_SEED))
    assert torch.equal(a.inlier_map, b.inlier_map) and torch.equal(a.inlier_map, want.inlier_map)
    assert float(a.loss) == float(want.loss)
    looser = segment(residual, depth, boxes, beta=0.5)
    assert (looser.inlier_map > 0.5).sum() >= (a.inlier_map > 0.5).sum()


def test_rigid_box_field_by_hand():
    """model.rigid_boxes: each box moves by the mask-weighted mean of its field, times the mask; 0 elsewhere."""
    field = torch.zeros(1, 3, 3, 6)
    field[0, 0, :, 0:2] = 2.0  # box A (columns 0-1, rows 0-1): x = 2 on its 4 pixels
    field[0, 0, 0, 0] = 6.0  # ... one of them 6: A's plain mean 3
    field[0, 2, :, 3:6] = 1.0  # box B (columns 3-5, all rows): z = 1 on its 9 pixels
    field[0, 1, 2, 2] = 5.0  # a pixel in no box
    boxes = [torch.tensor([[0.0, 0.0, 2.0, 2.0], [3.0, 0.0, 6.0, 3.0]])]
    out = rigid_box_field(field, None, boxes)
    want = torch.zeros(1, 3, 3, 6)
    want[0, 0, 0:2, 0:2] = 3.0
    want[0, 2, :, 3:6] = 1.0
    assert torch.equal(out, want)
    weight = torch.zeros(1, 1, 3, 6)
    weight[0, 0, 0, 0], weight[0, 0, 1, 1] = 1.0, 0.5  # A: v = (1 x 6 + 0.5 x 2) / 1.5 = 14 / 3
    weight[0, 0, :, 3:6] = 0.25  # B: v = 1, each pixel moves 0.25
    out = rigid_box_field(field, weight, boxes)
    assert out[0, 0, 0, 0] == pytest.approx(14 / 3) and out[0, 0, 1, 1] == pytest.approx(7 / 3)
    assert out[0, 0, 0, 1] == 0 and out[0, 0, 1, 0] == 0  # weight 0: they do not move
    assert torch.allclose(out[0, 2, :, 3:6], torch.full((3, 3), 0.25)) and out[0, 1].abs().max() == 0


def test_rigid_box_field_gives_shared_pixels_to_the_box_nearest_in_depth():
    """model.box_owner depth: columns 3-4 lie in both boxes and at the small box's depth (20), so they move with
    it (z = 2), not with the big box (z = 1) as by size."""
    field = torch.zeros(1, 3, 1, 7)
    field[0, 2, 0, :3], field[0, 2, 0, 3:] = 1.0, 2.0
    depth = torch.tensor([5.0, 5.0, 5.0, 20.0, 20.0, 40.0, 40.0]).view(1, 1, 1, 7)
    boxes = [torch.tensor([[0.0, 0.0, 5.0, 1.0], [3.0, 0.0, 7.0, 1.0]])]
    assert rigid_box_field(field, None, boxes, depth=depth)[0, 2, 0].tolist() == [1, 1, 1, 2, 2, 2, 2]
    by_size = rigid_box_field(field, None, boxes)[0, 2, 0]  # the big box: (3 x 1 + 2 x 2) / 5 = 1.4
    assert torch.allclose(by_size, torch.tensor([1.4] * 5 + [2.0] * 2))
    with pytest.raises(ValueError, match="depth"):
        rigid_box_field(field, None, boxes, depth=depth[..., :-1])


def test_rigid_box_field_overlap_gradient_and_no_boxes():
    field = torch.zeros(1, 3, 4, 4, requires_grad=True)
    with torch.no_grad():
        field[0, 2, :, :] = 1.0
        field[0, 2, 0, 0] = 5.0  # only in the large box: its mean (5 + 15) / 16 = 1.25
    big, small = [0.0, 0.0, 4.0, 4.0], [2.0, 2.0, 4.0, 4.0]  # the small box (mean 1) lies inside the big one
    out = rigid_box_field(field, None, [torch.tensor([small, big])])
    assert torch.allclose(out[0, 2], torch.full((4, 4), 1.25))  # the larger box owns the shared pixels
    out[0, 2, 3, 3].backward()
    assert torch.allclose(field.grad[0, 2], torch.full((4, 4), 1 / 16)) and field.grad[0, :2].abs().max() == 0
    side = torch.zeros(1, 3, 2, 6)
    side[0, 2, :, :3], side[0, 2, :, 3], side[0, 2, :, 4:] = 1.0, 10.0, 2.0
    out = rigid_box_field(side, None, [torch.tensor([[0.0, 0.0, 4.0, 2.0], [3.0, 0.0, 6.0, 2.0]])])
    assert torch.allclose(out[0, 2, :, :4], torch.full((2, 4), 26 / 8))  # the big box owns column 3
    assert torch.allclose(out[0, 2, :, 4:], torch.full((2, 2), 2.0))  # the small one's mean leaves it out (not 28 / 6)
    empty = rigid_box_field(field, None, [torch.zeros(0, 4)])
    assert (empty == 0).all() and empty.requires_grad
    with pytest.raises(ValueError, match="weight"):
        rigid_box_field(field, torch.ones(1, 1, 3, 4), [torch.tensor([big])])
    with pytest.raises(ValueError, match="field contains NaN"):
        rigid_box_field(torch.full((1, 3, 4, 4), float("nan")), None, [torch.tensor([big])])
    with pytest.raises(ValueError, match="NaN"):
        rigid_box_field(field, None, [torch.tensor([[0.0, 0.0, float("nan"), 4.0]])])


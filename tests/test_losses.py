"""Tests of dacsac_lite.losses: hand-computed values, zeros where a loss must vanish, finite gradients."""

import math

import kornia
import pytest
import torch

from dacsac_lite.geometry import pose_vec2mat
from dacsac_lite.losses import (
    PAPER_GAMMAS,
    SC_SFM_GAMMAS,
    auto_mask,
    blur,
    geometric_inconsistency,
    geometric_loss,
    height_prior_loss,
    masked_mean,
    min_reprojection_mask,
    motion_consistency_loss,
    motion_edge_weights,
    motion_regularization_loss,
    motion_smoothness_loss,
    motion_sparsity_loss,
    normalize_motion,
    photometric_error,
    photometric_loss,
    road_plane_depth,
    road_plane_loss,
    sample_at,
    smoothness_loss,
    ssim,
)
from dacsac_lite.objective import LossOptions

C1, C2 = 0.01**2, 0.03**2


def _const(value, B=1, C=3, H=6, W=8):
    """A flat image in float64 (SSIM's local variances E[x^2] - mu^2 cancel badly in float32)."""
    return torch.full((B, C, H, W), float(value), dtype=torch.float64)


def _K(B=1, f=100.0, cx=3.5, cy=2.5):
    K = torch.tensor([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])
    return K.expand(B, 3, 3).clone()


def _dssim_const(a, b):
    """1 - SSIM of two flat images a and b: the variances vanish, SSIM = (2ab + C1) / (a^2 + b^2 + C1)."""
    return 1.0 - (2 * a * b + C1) / (a * a + b * b + C1)


# ----------------------------------------------------------------------------------------------
# L_p
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("gammas", [PAPER_GAMMAS, SC_SFM_GAMMAS])
def test_photometric_error_of_flat_images_is_hand_value(gammas):
    err = photometric_error(_const(0.2), _const(0.6), gammas)
    want = gammas[0] * 0.4 + gammas[1] * _dssim_const(0.2, 0.6)
    assert err.shape == (1, 1, 6, 8)
    assert torch.allclose(err, torch.full_like(err, want), atol=1e-5)


def test_sc_sfm_gammas_reproduce_sc_sfmlearner_form():
    g = torch.Generator().manual_seed(0)
    a, b = torch.rand(1, 3, 10, 12, generator=g), torch.rand(1, 3, 10, 12, generator=g)
    from kornia.metrics import ssim

    sc = 0.15 * (a - b).abs().mean(1, keepdim=True) + 0.85 * ((1 - ssim(a, b, 3)) / 2).mean(1, keepdim=True)
    assert torch.allclose(photometric_error(a, b, SC_SFM_GAMMAS), sc, atol=1e-6)


@pytest.mark.parametrize("window", [3, 5, 7])
def test_ssim_is_kornias_map_and_gradient(window):
    """`ssim` (one depthwise convolution of the five moments) = `kornia.metrics.ssim` (separable, per moment)."""
    g = torch.Generator().manual_seed(window)
    x = torch.rand(2, 3, 9, 13, generator=g, dtype=torch.float64, requires_grad=True)
    y = (x.detach() + 0.1 * torch.randn(x.shape, generator=g, dtype=torch.float64)).requires_grad_()
    ours, theirs = ssim(x, y, window), kornia.metrics.ssim(x, y, window)
    assert torch.allclose(ours, theirs, rtol=0, atol=1e-12)
    weights = torch.rand(ours.shape, generator=g, dtype=torch.float64)
    for a, b in zip(torch.autograd.grad((ours * weights).sum(), (x, y)), torch.autograd.grad((theirs * weights).sum(), (x, y))):
        assert torch.allclose(a, b, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="odd int"):
        ssim(x, y, 4)


def test_photometric_error_is_zero_for_identical_images():
    img = torch.rand(2, 3, 9, 11, generator=torch.Generator().manual_seed(1))
    assert photometric_error(img, img).abs().max() < 1e-5


def test_photometric_loss_masks_and_inconsistency():
    target = _const(0.5)
    warped = target.clone()
    warped[..., 4:] = 0.9  # right half wrong: err = 0.3*0.4 + 1.5*dssim(0.5, 0.9) away from the edge
    mask = torch.zeros(1, 1, 6, 8, dtype=torch.bool)
    mask[..., :3] = True  # left columns 0-2: ssim window never reaches the wrong half
    assert photometric_loss(target, warped, mask).abs() < 1e-6
    mask_right = torch.zeros_like(mask)
    mask_right[..., 5:] = True
    want = 0.3 * 0.4 + 1.5 * _dssim_const(0.5, 0.9)
    assert abs(photometric_loss(target, warped, mask_right).item() - want) < 1e-5
    # geometric inconsistency map: the hard threshold drops pixels, the soft weight scales them
    diff = torch.zeros(1, 1, 6, 8, dtype=torch.float64)
    diff[..., 5:] = 0.25
    diff[..., 7] = 0.05
    hard = photometric_loss(target, warped, mask_right, inconsistency=diff, threshold=0.1)
    assert abs(hard.item() - want) < 1e-5  # only column 7 remains, same error
    soft = photometric_loss(target, warped, mask_right, inconsistency=diff, threshold=None)
    assert abs(soft.item() - want * (0.75 * 2 + 0.95) / 3) < 1e-5
    # all masked out: 0, still differentiable
    w = warped.clone().requires_grad_()
    out = photometric_loss(target, w, torch.zeros_like(mask))
    out.backward()
    assert out.item() == 0.0 and torch.isfinite(w.grad).all()


def test_auto_mask_keeps_pixels_where_the_warp_helps():
    target = _const(0.5, W=12)
    source = target.clone()
    source[..., 6:] = 0.1  # right half: the unwarped source is wrong
    warped = target.clone()
    warped[..., :6] = 0.8  # left half: the warp made it worse than the (static) source
    m = auto_mask(target, source, warped)
    assert m.dtype == torch.bool and m.shape == (1, 1, 6, 12)
    assert not m[..., :5].any()
    assert m[..., 7:].all()


def test_min_reprojection_keeps_the_best_valid_source_of_each_target_pixel():
    """Pairs (0, 1), (2, 1), (1, 0), B = 1, four pixels: the lower of the two errors of target 1, unless that pair
    is not valid there; target 0 has one source, kept where valid; no valid pair keeps nothing."""
    error = torch.tensor([[0.2, 0.5, 0.4, 0.3], [0.1, 0.6, 0.9, 0.3], [0.7, 0.7, 0.7, 0.7]]).view(3, 1, 2, 2)
    valid = torch.tensor([[1, 1, 1, 0], [1, 1, 0, 0], [1, 0, 1, 1]], dtype=torch.bool).view(3, 1, 2, 2)
    keep = min_reprojection_mask(error, valid, [1, 1, 0]).view(3, 4).int().tolist()
    assert keep == [[0, 1, 1, 0], [1, 0, 0, 0], [1, 0, 1, 1]]
    with pytest.raises(ValueError, match="multiple"):
        min_reprojection_mask(error, valid, [1, 1])


def test_geometric_inconsistency_and_loss_hand_values():
    computed = torch.tensor([3.0, 2.0, 1.0, 5.0]).view(1, 1, 2, 2)
    projected = torch.tensor([1.0, 2.0, 3.0, 5.0]).view(1, 1, 2, 2)
    diff = geometric_inconsistency(computed, projected)
    assert torch.allclose(diff, torch.tensor([0.5, 0.0, 0.5, 0.0]).view(1, 1, 2, 2))
    assert abs(geometric_loss(computed, projected).item() - 0.25) < 1e-7
    mask = torch.tensor([True, True, False, False]).view(1, 1, 2, 2)
    assert abs(geometric_loss(computed, projected, mask).item() - 0.25) < 1e-7
    assert geometric_loss(projected, projected).item() == 0.0


def test_masked_mean_checks_shapes():
    with pytest.raises(ValueError, match="mask"):
        masked_mean(torch.ones(1, 3, 4, 4), torch.ones(1, 1, 4, 5, dtype=torch.bool))


# ----------------------------------------------------------------------------------------------
# L_s, L_h
# ----------------------------------------------------------------------------------------------


def test_smoothness_hand_values():
    H, W = 5, 9
    img = _const(0.3, H=H, W=W).float()
    assert smoothness_loss(torch.full((1, 1, H, W), 0.7), img).item() == 0.0
    ramp = (torch.arange(W, dtype=torch.float32) + 1.0).expand(1, 1, H, W)  # mean (W+1)/2 -> slope 2/(W+1)
    assert abs(smoothness_loss(ramp, img).item() - 2.0 / (W + 1)) < 1e-6
    edge = img.clone()
    edge[..., 4:] = 1.3  # an image edge of 1.0 between columns 3 and 4 lowers that column's weight to e^-1
    want = 2.0 / (W + 1) * ((W - 2) + math.exp(-1.0)) / (W - 1)
    assert abs(smoothness_loss(ramp, edge).item() - want) < 1e-6
    assert abs(smoothness_loss(5.0 * ramp, edge).item() - want) < 1e-6  # mean-normalised: scale-free


def test_height_prior_on_the_box_foreground_hand_values():
    """loss.height_depth foreground: D_box is the mean of the nearer (Otsu) pixels, the gradient only reaches them."""
    depth = torch.full((1, 1, 40, 60), 20.0)
    depth[..., 10:30, 5:15] = 7.5  # a car at D_approx (100 * 1.5 / 20 rows) filling the left half of its box
    depth.requires_grad_(True)
    K = _K(f=100.0)
    boxes = [torch.tensor([[5.0, 10.0, 25.0, 30.0]])]
    d_mean = (20.0 * (2400 - 200) + 7.5 * 200) / 2400
    box = height_prior_loss(depth, boxes, K, 1.5)
    assert abs(box.item() - abs((7.5 + 20.0) / 2 - 7.5) / d_mean) < 1e-5  # the facade puts the box mean behind the car
    assert height_prior_loss(depth, boxes, K, 1.5, foreground=True).item() < 1e-6
    nearer = height_prior_loss(depth, boxes, K, 1.0, foreground=True)  # D_approx 5: the car 2.5 too far
    assert abs(nearer.item() - 2.5 / d_mean) < 1e-5
    nearer.backward()
    grad = depth.grad[0, 0]
    assert (grad[10:30, 5:15] > 0).all() and (grad[10:30, 15:25] == 0).all()  # the facade in the box is left alone


def test_height_prior_hand_values_and_gradient():
    depth = torch.full((1, 1, 40, 60), 10.0)
    K = _K(f=100.0)
    boxes = [torch.tensor([[5.0, 10.0, 25.0, 30.0]])]  # h = 20 px: D_approx = 100 * 1.5 / 20 = 7.5
    H = torch.tensor(1.5, requires_grad=True)
    loss = height_prior_loss(depth, boxes, K, H)
    assert abs(loss.item() - 0.25) < 1e-6
    loss.backward()
    assert abs(H.grad.item() - (-0.5)) < 1e-6  # d/dH |10 - 5H| / 10 = -0.5 at H = 1.5
    # two images, a box outside the image (skipped) and an image without boxes
    depth2 = torch.cat([depth, torch.full((1, 1, 40, 60), 4.0)])
    depth2[1, :, 20:30, 0:10] = 2.0  # box region nearer than the image mean
    boxes2 = [torch.zeros(0, 4), torch.tensor([[0.0, 20.0, 10.0, 30.0], [70.0, 0.0, 80.0, 5.0]])]
    d_mean = (4.0 * (2400 - 100) + 2.0 * 100) / 2400
    want = abs(2.0 - 100 * 1.5 / 10) / d_mean
    assert abs(height_prior_loss(depth2, boxes2, _K(2), 1.5).item() - want) < 1e-5
    assert height_prior_loss(depth, [torch.zeros(0, 4)], K, 1.5).item() == 0.0
    with pytest.raises(ValueError, match="height_prior"):
        height_prior_loss(depth, boxes, K, -1.0)
    with pytest.raises(ValueError, match="malformed"):
        height_prior_loss(depth, [torch.tensor([[5.0, 30.0, 25.0, 10.0]])], K, 1.5)
    with pytest.raises(ValueError, match="positive mean depth"):  # was inf
        height_prior_loss(torch.zeros_like(depth), boxes, K, 1.5)
    singular = K.clone()
    singular[0, 1, 1] = 0.0
    with pytest.raises(ValueError, match="singular"):  # was accepted (D_approx = 0)
        height_prior_loss(depth, boxes, singular, 1.5)


def test_road_plane_hand_values_boxes_horizon_and_gradient():
    K = _K(f=100.0, cx=4.0, cy=3.0)  # H 10 x W 8: the band is rows 8-9, columns 2-5
    road = road_plane_depth(K, 10, 8, 1.5)
    assert road[0, 0, 8, 0].item() == 100 * 1.5 / 5 and road[0, 0, 9, 7].item() == 100 * 1.5 / 6
    assert torch.isinf(road[0, 0, :4]).all() and torch.isfinite(road[0, 0, 4:]).all()  # rows 0-3 at or above c_y
    depth = road.clamp_max(80.0).clone()
    no_box = [torch.zeros(0, 4)]
    assert road_plane_loss(depth, K, no_box, 1.5).item() == 0.0
    assert abs(road_plane_loss(depth, K, no_box, 3.0).item() - math.log(2)) < 1e-6  # the camera twice as high
    far = depth.clone()
    far[..., 8:, 2:4] *= math.e  # half the band one e-fold too far: mean |log| = 0.5
    assert abs(road_plane_loss(far, K, no_box, 1.5).item() - 0.5) < 1e-6
    assert road_plane_loss(far, K, [torch.tensor([[2.0, 8.0, 4.0, 10.0]])], 1.5).item() < 1e-6  # a box over them
    depth = depth.requires_grad_()
    road_plane_loss(depth * 2, K, no_box, 1.5).backward()
    touched = depth.grad[0, 0] != 0
    assert touched[8:, 2:6].all() and touched.sum() == 8  # only the band's 2 x 4 pixels
    high = _K(f=100.0, cx=4.0, cy=9.5)  # the horizon below the image's last row: no road pixel
    assert road_plane_loss(torch.ones(1, 1, 10, 8), high, no_box, 1.5).item() == 0.0
    with pytest.raises(ValueError, match="camera_height"):
        road_plane_loss(torch.ones(1, 1, 10, 8), K, no_box, 0.0)
    with pytest.raises(ValueError, match="list of 1"):
        road_plane_loss(torch.ones(1, 1, 10, 8), K, [], 1.5)


# ----------------------------------------------------------------------------------------------
# L_ms, L_mp, L_mc, L_mr
# ----------------------------------------------------------------------------------------------


def test_motion_smoothness_hand_values():
    H, W = 4, 10
    depth = torch.ones(1, 1, H, W)
    assert motion_smoothness_loss(torch.full((1, 3, H, W), 0.4), depth).item() == 0.0
    a = 0.2
    res = torch.zeros(1, 3, H, W)
    res[:, 0] = a * torch.arange(W, dtype=torch.float32)
    assert abs(motion_smoothness_loss(res, depth).item() - a * a) < 1e-7
    step = depth.clone()
    step[..., 5:] = 3.0  # mean 2: normalised 0.5 | 1.5, a jump of 1.0 between columns 4 and 5
    wx, wy = motion_edge_weights(step, tau=0.1)
    assert abs(wx[0, 0, 0, 4].item() - math.exp(-10.0)) < 1e-9 and torch.all(wy == 1.0)
    want = a * a * ((W - 2) + math.exp(-20.0)) / (W - 1)
    assert abs(motion_smoothness_loss(res, step, tau=0.1).item() - want) < 1e-7
    want_vanilla = a * a * ((W - 2) + math.exp(-2.0)) / (W - 1)  # tau = 1: the vanilla edge-aware weight
    assert abs(motion_smoothness_loss(res, step, tau=1.0).item() - want_vanilla) < 1e-7


def test_motion_smoothness_l1_hand_values():
    """loss.ms_norm l1: a ramp and a step of the same total rise cost the same (the square prefers the ramp)."""
    H, W = 2, 5
    depth = torch.ones(1, 1, H, W)
    ramp = torch.zeros(1, 3, H, W)
    ramp[:, 2] = 0.25 * torch.arange(W, dtype=torch.float32)  # rises 1.0 over 4 steps of 0.25
    step = torch.zeros(1, 3, H, W)
    step[:, 2, :, 2:] = 1.0  # rises 1.0 at once
    assert abs(motion_smoothness_loss(ramp, depth, norm="l1").item() - 0.25) < 1e-7  # 4 x 0.25 / 4 differences
    assert abs(motion_smoothness_loss(step, depth, norm="l1").item() - 0.25) < 1e-7
    assert abs(motion_smoothness_loss(ramp, depth).item() - 0.0625) < 1e-7  # l2: 4 x 0.0625 / 4
    assert abs(motion_smoothness_loss(step, depth).item() - 0.25) < 1e-7
    edge = depth.clone()
    edge[..., 2:] = 3.0  # mean 2.2: a normalised jump of 2 / 2.2 where the step is
    w = math.exp(-(2 / 2.2) / 0.1)  # its edge weight, about 1e-4: the step is almost free, the ramp is not
    assert abs(motion_smoothness_loss(step, edge, norm="l1").item() - w / 4) < 1e-7
    assert abs(motion_smoothness_loss(ramp, edge, norm="l1").item() - (0.75 + 0.25 * w) / 4) < 1e-6
    with pytest.raises(ValueError, match="norm"):
        motion_smoothness_loss(step, depth, norm="l3")


def test_motion_sparsity_hand_values():
    zero = torch.zeros(2, 3, 5, 6, requires_grad=True)
    loss = motion_sparsity_loss(zero)
    loss.backward()
    assert loss.item() == 0.0 and torch.isfinite(zero.grad).all()
    res = torch.zeros(1, 3, 5, 6)
    res[:, 1] = -0.3  # uniform |t| = m: 2 m sqrt(2) on that channel, 0 on the others
    assert abs(motion_sparsity_loss(res).item() - 2 * math.sqrt(2) * 0.3 / 3) < 1e-6
    half = torch.zeros(1, 3, 2, 2)
    half[0, 0, 0, 0] = 0.8  # m = 0.2: (2*0.2*sqrt(5) + 3 * 2*0.2*1) / 4 on channel 0
    want = (2 * 0.2 * math.sqrt(5.0) + 3 * 0.4) / 4 / 3
    assert abs(motion_sparsity_loss(half).item() - want) < 1e-6


def _grid_pixels(B, H, W):
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij")
    return torch.stack([u, v]).expand(B, 2, H, W)


def test_motion_consistency_is_zero_for_consistent_fields():
    B, H, W = 2, 6, 8
    T_12 = pose_vec2mat(torch.tensor([[0.1, -0.05, 0.8, 0.02, -0.03, 0.01], [0.0, 0.0, 1.0, 0.0, 0.05, 0.0]]))
    T_21 = torch.linalg.inv(T_12)
    zero = torch.zeros(B, 3, H, W)
    pix = _grid_pixels(B, H, W)
    assert motion_consistency_loss(T_21, zero, T_12, zero, pix).item() < 1e-10
    # a backward residual linear in the pixel position (bilinear sampling is exact on it) at arbitrary
    # landing positions q, and the forward residual that undoes it: R_12 tau_21(p) + tau_12(q) = 0
    g = torch.Generator().manual_seed(3)
    q = torch.stack([torch.rand(B, H, W, generator=g) * (W - 1), torch.rand(B, H, W, generator=g) * (H - 1)], 1)
    A = torch.randn(3, 3, generator=g) * 0.05
    res_12 = torch.einsum("ij,bjhw->bihw", A, torch.cat([pix, torch.ones(B, 1, H, W)], 1))
    tau_12_q = T_12[:, :3, 3, None, None] + torch.einsum("ij,bjhw->bihw", A, torch.cat([q, torch.ones(B, 1, H, W)], 1))
    tau_21 = -torch.einsum("bij,bjhw->bihw", T_21[:, :3, :3], tau_12_q)
    res_21 = tau_21 - T_21[:, :3, 3, None, None]
    assert motion_consistency_loss(T_21, res_21, T_12, res_12, q).item() < 1e-8
    assert motion_consistency_loss(T_21, res_21 + 0.05, T_12, res_12, q).item() > 1e-3


def test_motion_consistency_hand_values():
    B, H, W = 1, 4, 5
    pix = _grid_pixels(B, H, W)
    # same translation c both ways, no rotation: |2c|^2 / (2 |c|^2) = 2
    T = pose_vec2mat(torch.tensor([[0.3, 0.0, -0.4, 0.0, 0.0, 0.0]]))
    zero = torch.zeros(B, 3, H, W)
    assert abs(motion_consistency_loss(T, zero, T, zero, pix).item() - 2.0) < 1e-6
    # same rotation Rz(theta) both ways, no translation: |Rz(2t) - I|^2 / (2 |Rz(t) - I|^2) = 1 + cos(theta)
    theta = 0.3
    R = pose_vec2mat(torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.0, theta]]))
    assert abs(motion_consistency_loss(R, zero, R, zero, pix).item() - (1 + math.cos(theta))) < 1e-5
    # a mask restricting the translation term to one pixel whose residual breaks the cycle
    res = zero.clone()
    res[0, :, 0, 0] = torch.tensor([0.0, 0.0, 1.0])
    Tt = pose_vec2mat(torch.tensor([[0.0, 0.0, 1.0, 0.0, 0.0, 0.0]]))
    mask = torch.zeros(B, 1, H, W, dtype=torch.bool)
    mask[0, 0, 0, 0] = True
    # tau_21 = (0,0,2) at that pixel, tau_12 = -(0,0,1) sampled at the same pixel: |1|^2 / (4 + 1)
    out = motion_consistency_loss(Tt, res, torch.linalg.inv(Tt), zero, pix, mask)
    assert abs(out.item() - 0.2) < 1e-6


def test_motion_regularization_is_csac_hand_value():
    """One box, near half moving by v_f, far half by a smaller v_b: every penalty is 1 - F_inlier(0)."""
    H, W = 8, 8
    depth = torch.full((1, 1, H, W), 20.0)
    depth[..., :4, :] = 5.0
    res = torch.zeros(1, 3, H, W)
    res[:, 0, :4] = 0.5
    res[:, 0, 4:] = 0.05
    boxes = [torch.tensor([[0.0, 0.0, 8.0, 8.0]])]
    loss = motion_regularization_loss(res, depth, boxes, num_hypotheses=None)
    want = 1.0 / (1.0 + math.exp(6.0))  # 1 - (1 - sigmoid(30 * (0 - 0.2))) = sigmoid(-6)
    assert abs(loss.item() - want) < 1e-6


def test_attraction_pulls_the_foreground_to_its_refined_vector_hand_value():
    """`loss.csac_attract`: 0 on a rigid foreground; one fg outlier adds attract x its clamped score x distance."""
    H, W = 8, 8
    depth = torch.full((1, 1, H, W), 20.0)
    depth[..., :4, :] = 5.0  # the near half is Otsu's foreground: 32 pixels
    res = torch.zeros(1, 3, H, W)
    res[:, 0, :4] = 0.5
    res[:, 0, 4:] = 0.05
    boxes = [torch.tensor([[0.0, 0.0, 8.0, 8.0]])]
    paper = motion_regularization_loss(res, depth, boxes, num_hypotheses=None)
    rigid = motion_regularization_loss(res, depth, boxes, attract=2.0, num_hypotheses=None)
    assert abs(rigid.item() - paper.item()) < 1e-7  # every fg vector is the refined one
    res[:, 0, 0, 0] = 0.0  # one fg pixel does not move: an outlier (score ~0, clamped to 0.05), distance 1
    paper = motion_regularization_loss(res, depth, boxes, num_hypotheses=None)
    pulled = motion_regularization_loss(res, depth, boxes, attract=2.0, num_hypotheses=None)
    inlier = 1.0 / (1.0 + math.exp(-6.0))  # F(0) = 1 - sigmoid(-6) of the 31 others
    want = 0.05 * 1.0 / (31 * inlier + 0.05)
    assert abs((pulled - paper).item() - 2.0 * want) < 1e-6
    with pytest.raises(ValueError, match="csac_attract"):
        LossOptions(csac_attract=-1.0)


# ----------------------------------------------------------------------------------------------
# Gradients and bad input
# ----------------------------------------------------------------------------------------------


def _random_inputs(seed=0, B=2, H=12, W=16):
    g = torch.Generator().manual_seed(seed)
    return dict(
        image=torch.rand(B, 3, H, W, generator=g),
        warped=torch.rand(B, 3, H, W, generator=g),
        depth=1.0 + 10.0 * torch.rand(B, 1, H, W, generator=g),
        depth2=1.0 + 10.0 * torch.rand(B, 1, H, W, generator=g),
        residual=0.1 * torch.randn(B, 3, H, W, generator=g),
        residual2=0.1 * torch.randn(B, 3, H, W, generator=g),
    )


LOSSES = {
    "p": lambda x: photometric_loss(
        x["image"], x["warped"], inconsistency=geometric_inconsistency(x["depth"], x["depth2"])
    ),
    "g": lambda x: geometric_loss(x["depth"], x["depth2"]),
    "s": lambda x: smoothness_loss(1.0 / x["depth"], x["image"]),
    "h": lambda x: height_prior_loss(x["depth"], [torch.tensor([[2.0, 3.0, 9.0, 10.0]])] * 2, _K(2), 1.5),
    "mr": lambda x: motion_regularization_loss(x["residual"], x["depth"], [torch.tensor([[0.0, 0.0, 8.0, 8.0]])] * 2),
    "ms": lambda x: motion_smoothness_loss(x["residual"], x["depth"]),
    "mp": lambda x: motion_sparsity_loss(x["residual"]),
    "mc": lambda x: motion_consistency_loss(
        pose_vec2mat(torch.tensor([[0.1, 0, 1, 0, 0.02, 0]] * 2)),
        x["residual"],
        pose_vec2mat(torch.tensor([[-0.1, 0, -1, 0, -0.02, 0]] * 2)),
        x["residual2"],
        _grid_pixels(2, 12, 16) + 0.5,
    ),
}


@pytest.mark.parametrize("key", sorted(LOSSES))
def test_losses_have_finite_gradients(key):
    x = {k: v.clone().requires_grad_() for k, v in _random_inputs().items()}
    loss = LOSSES[key](x)
    assert loss.dim() == 0 and torch.isfinite(loss) and loss.item() > 0
    loss.backward()
    grads = [v.grad for v in x.values() if v.grad is not None]
    assert grads, f"L_{key} has no gradient"
    assert all(torch.isfinite(g).all() for g in grads)
    assert any(g.abs().sum() > 0 for g in grads)


def test_bad_input_raises_clear_errors():
    x = _random_inputs()
    with pytest.raises(ValueError, match=r"warped must have shape \[B=2,3,H=12,W=16\], got \[2, 1, 12, 16\]"):
        photometric_error(x["image"], x["warped"][:, :1])
    nan = x["residual"].clone()
    nan[0, 0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="residual contains NaN"):
        motion_sparsity_loss(nan)
    with pytest.raises(ValueError, match="tau must be positive"):
        motion_smoothness_loss(x["residual"], x["depth"], tau=0.0)
    with pytest.raises(ValueError, match=r"depth must have shape \[B=2,1,H=12,W=16\], got \[2, 1, 12, 5\]"):
        motion_smoothness_loss(x["residual"], x["depth"][..., :5])
    with pytest.raises(ValueError, match="T_1_to_2"):
        pixels = x["depth"].expand(-1, 2, -1, -1)
        motion_consistency_loss(torch.eye(4).expand(2, 4, 4), x["residual"], torch.eye(4), x["residual2"], pixels)


def test_photometric_error_l1_only_and_window():
    a, b = _const(0.2), _const(0.5)
    assert torch.allclose(photometric_error(a, b, (2.0, 0.0)), torch.full((1, 1, 6, 8), 0.6, dtype=torch.float64))
    # flat images: SSIM does not depend on the window
    for window in (3, 5, 7):
        want = 0.3 * 0.3 + 1.5 * _dssim_const(0.2, 0.5)
        assert torch.allclose(photometric_error(a, b, PAPER_GAMMAS, window), torch.full((1, 1, 6, 8), want, dtype=torch.float64))


def test_blur_keeps_flat_images_and_sample_at_is_bilinear():
    flat = _const(0.4)
    assert torch.allclose(blur(flat, 2.0), flat)
    ramp = torch.arange(8, dtype=torch.float64).expand(1, 1, 3, 8)  # value = column
    assert torch.allclose(blur(ramp, 1.0)[..., 3:5], ramp[..., 3:5], atol=1e-6)  # a linear ramp away from the borders
    pixels = torch.tensor([[[[2.25, 6.5]], [[1.0, 2.0]]]], dtype=torch.float64)  # [1,2,1,2]: (u, v) = (2.25, 1), (6.5, 2)
    assert torch.allclose(sample_at(ramp, pixels), torch.tensor([[[[2.25, 6.5]]]], dtype=torch.float64))


def test_normalize_motion_divides_by_the_rms_of_the_total_translation():
    residual = torch.zeros(1, 3, 2, 2)
    residual[0, 2, 0, 0] = 4.0
    total = torch.zeros(1, 3, 2, 2)
    total[0, 2] = 2.0  # every pixel moves 2 along z: RMS norm sqrt(3 * mean t^2) = sqrt(3 * 4 / 3) = 2
    assert torch.allclose(normalize_motion(residual, total), residual / 2.0, atol=1e-6)
    assert normalize_motion(residual, total.requires_grad_()).grad_fn is None  # the normaliser is detached

"""Tests of dacsac_lite.geometry against hand-built matrices and analytic scenes."""

import math

import pytest
import torch

from dacsac_lite.geometry import (
    backproject,
    euler2mat,
    forward_warp,
    inverse_warp,
    invert_pose,
    pose_vec2mat,
    project,
)

from forward_warp_reference import forward_warp_reference


def _K(B=1, H=8, W=12, f=10.0, dtype=torch.float32):
    K = torch.tensor([[f, 0.0, (W - 1) / 2], [0.0, f, (H - 1) / 2], [0.0, 0.0, 1.0]], dtype=dtype)
    return K.expand(B, 3, 3).clone()


def _rot(axis, a):
    c, s = math.cos(a), math.sin(a)
    if axis == "x":
        return torch.tensor([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return torch.tensor([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return torch.tensor([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def test_pose_vec2mat_matches_hand_built_rx_ry_rz():
    vec = torch.tensor([[0.3, -0.2, 1.5, 0.1, -0.25, 0.4]], dtype=torch.float64)
    R = _rot("x", 0.1).double() @ _rot("y", -0.25).double() @ _rot("z", 0.4).double()
    T = pose_vec2mat(vec)[0]
    assert torch.allclose(T[:3, :3], R, atol=1e-12)
    assert torch.allclose(T[:3, 3], vec[0, :3])
    assert torch.equal(T[3], torch.tensor([0, 0, 0, 1], dtype=torch.float64))


def test_invert_pose_is_exact_inverse():
    g = torch.Generator().manual_seed(0)
    T = pose_vec2mat(torch.randn(16, 6, generator=g))
    eye = torch.eye(4).expand(16, 4, 4)
    assert (invert_pose(T) @ T - eye).abs().max() < 1e-6
    assert (T @ invert_pose(T) - eye).abs().max() < 1e-6


def test_euler2mat_is_orthonormal():
    R = euler2mat(torch.randn(32, 3, dtype=torch.float64))
    assert torch.allclose(R @ R.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(32, 3, 3), atol=1e-12)
    assert torch.allclose(torch.linalg.det(R), torch.ones(32, dtype=torch.float64))


def test_backproject_and_project_hand_values():
    K = _K(H=8, W=12, f=10.0)  # cx = 5.5, cy = 3.5
    depth = torch.full((1, 1, 8, 12), 2.0)
    X = backproject(depth, K)
    # pixel (u=9, v=1): x = (9 - 5.5) * 2 / 10 = 0.7, y = (1 - 3.5) * 2 / 10 = -0.5
    assert torch.allclose(X[0, :, 1, 9], torch.tensor([0.7, -0.5, 2.0]), atol=1e-6)
    uv, z = project(X, K)
    assert torch.allclose(uv[0, :, 1, 9], torch.tensor([9.0, 1.0]), atol=1e-5)
    assert torch.allclose(z, depth)


def test_inverse_warp_translation_shifts_by_disparity():
    # fronto-parallel plane at depth 5, camera moves 0.5 m along -x: X_src = X_tgt + (0.5, 0, 0), shift = f * 0.5 / 5 = 1 px
    H, W = 8, 12
    K = _K(H=H, W=W, f=10.0)
    src = torch.arange(W, dtype=torch.float32).expand(1, 1, H, W).clone()
    depth = torch.full((1, 1, H, W), 5.0)
    T = torch.eye(4).unsqueeze(0)
    T[0, 0, 3] = 0.5
    out = inverse_warp(src, depth, T, K)
    assert torch.allclose(out.image[0, 0, :, : W - 1], src[0, 0, :, 1:], atol=1e-4)
    assert not out.valid[0, 0, :, W - 1].any() and out.valid[0, 0, :, : W - 1].all()
    # the same motion as a per-pixel residual with identity pose gives the same result
    residual = torch.zeros(1, 3, H, W)
    residual[:, 0] = 0.5
    out2 = inverse_warp(src, depth, torch.eye(4).unsqueeze(0), K, residual=residual, src_depth=depth)
    assert torch.allclose(out2.image, out.image, atol=1e-5)
    assert torch.allclose(out2.computed_depth, depth) and torch.allclose(out2.projected_depth, depth)


def test_inverse_warp_depth_outputs_for_forward_motion():
    # camera moves 1 m forward: target points are 1 m nearer in the source camera
    H, W = 8, 12
    K = _K(H=H, W=W)
    depth = torch.full((1, 1, H, W), 4.0)
    T = torch.eye(4).unsqueeze(0)
    T[0, 2, 3] = -1.0
    out = inverse_warp(torch.rand(1, 3, H, W), depth, T, K, src_depth=torch.full((1, 1, H, W), 3.0))
    assert torch.allclose(out.computed_depth, torch.full_like(depth, 3.0))
    assert torch.allclose(out.projected_depth[out.valid], torch.tensor(3.0))


def test_inverse_warp_gradcheck_float64():
    H, W = 5, 6
    g = torch.Generator().manual_seed(1)
    K = _K(H=H, W=W, f=6.0, dtype=torch.float64)
    img = torch.rand(1, 2, H, W, dtype=torch.float64, generator=g, requires_grad=True)
    depth = (2.0 + torch.rand(1, 1, H, W, dtype=torch.float64, generator=g)).requires_grad_()
    vec = (0.02 * torch.randn(1, 6, dtype=torch.float64, generator=g)).requires_grad_()
    res = (0.01 * torch.randn(1, 3, H, W, dtype=torch.float64, generator=g)).requires_grad_()

    def f(img, depth, vec, res):
        return inverse_warp(img, depth, pose_vec2mat(vec), K, residual=res).image

    assert torch.autograd.gradcheck(f, (img, depth, vec, res), eps=1e-6, atol=1e-4)


def test_forward_warp_identity_returns_input():
    H, W = 8, 12
    img, depth = torch.rand(2, 3, H, W), 1.0 + torch.rand(2, 1, H, W)
    out = forward_warp(img, depth, torch.eye(4).expand(2, 4, 4).clone(), _K(B=2, H=H, W=W))
    assert out.valid.all()
    assert torch.allclose(out.image, img) and torch.allclose(out.depth, depth)


def test_forward_warp_keeps_nearer_surface():
    # two source pixels land on the same target pixel: a near one (depth 2) and a far one (depth 4)
    H, W, f = 8, 12, 10.0
    K = _K(H=H, W=W, f=f)
    depth = torch.full((1, 1, H, W), 4.0)
    img = torch.zeros(1, 1, H, W)
    depth[0, 0, 3, 4], img[0, 0, 3, 4] = 2.0, 1.0  # near point at u = 4
    img[0, 0, 3, 6] = 0.5  # far point at u = 6
    # translation tx: shift = f * tx / z; choose tx so the near point moves +4 px and the far +2 px -> both at u = 8
    T = torch.eye(4).unsqueeze(0)
    T[0, 0, 3] = 0.8
    out = forward_warp(img, depth, T, K)
    assert out.valid[0, 0, 3, 8]
    assert out.depth[0, 0, 3, 8].item() == pytest.approx(2.0)
    assert out.image[0, 0, 3, 8].item() == pytest.approx(1.0)


def test_forward_warp_upscale_lowers_hole_fraction():
    # moving 40 % closer to a plane magnifies it by 1/0.6: a 1-point-per-pixel splat leaves holes
    H, W = 32, 48
    K = _K(H=H, W=W, f=30.0)
    depth = torch.full((1, 1, H, W), 5.0)
    T = torch.eye(4).unsqueeze(0)
    T[0, 2, 3] = -2.0
    img = torch.rand(1, 3, H, W)
    holes = [1.0 - forward_warp(img, depth, T, K, upscale=s).valid.float().mean().item() for s in (1, 2, 3)]
    assert holes[0] > 0.2
    assert holes[1] < 0.5 * holes[0] and holes[2] <= holes[1]


def test_forward_warp_gradients_reach_image_and_depth():
    H, W = 6, 8
    img = torch.rand(1, 3, H, W, requires_grad=True)
    depth = (2.0 + torch.rand(1, 1, H, W)).requires_grad_()
    T = pose_vec2mat(torch.tensor([[0.05, 0.0, 0.1, 0.0, 0.01, 0.0]]))
    out = forward_warp(img, depth, T, _K(H=H, W=W))
    (out.image.sum() + out.depth.sum()).backward()
    assert img.grad.abs().sum() > 0 and depth.grad.abs().sum() > 0


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"tgt_depth": torch.ones(1, 2, 8, 12)}, "tgt_depth must have shape"),
        ({"tgt_depth": torch.zeros(1, 1, 8, 12)}, "strictly positive"),
        ({"tgt_depth": torch.full((1, 1, 8, 12), float("nan"))}, "NaN"),
        ({"K": torch.zeros(1, 3, 3)}, "singular"),
        ({"K": torch.eye(3)}, "K must have shape"),
        ({"T_tgt_to_src": torch.eye(4)}, "T_tgt_to_src must have shape"),
        ({"residual": torch.zeros(1, 2, 8, 12)}, "residual must have shape"),
        # finding 6 of issue 18: NaN in the source image or depth used to pass silently
        ({"src_image": torch.full((1, 3, 8, 12), float("nan"))}, "src_image contains NaN or inf"),
        ({"src_depth": torch.full((1, 1, 8, 12), float("inf"))}, "src_depth contains NaN or inf"),
    ],
)
def test_inverse_warp_rejects_bad_input(kwargs, message):
    args = {
        "src_image": torch.rand(1, 3, 8, 12),
        "tgt_depth": torch.ones(1, 1, 8, 12),
        "T_tgt_to_src": torch.eye(4).unsqueeze(0),
        "K": _K(),
    }
    args.update(kwargs)
    with pytest.raises(ValueError, match=message):
        inverse_warp(**args)


def test_forward_warp_rejects_bad_upscale_and_depth():
    img, K, T = torch.rand(1, 3, 8, 12), _K(), torch.eye(4).unsqueeze(0)
    with pytest.raises(ValueError, match="upscale"):
        forward_warp(img, torch.ones(1, 1, 8, 12), T, K, upscale=0)
    with pytest.raises(ValueError, match="strictly positive"):
        forward_warp(img, -torch.ones(1, 1, 8, 12), T, K)


def test_pose_vec2mat_and_forward_warp_reject_nan():
    """Finding 6 of issue 18: a NaN pose vector used to give a NaN transform silently."""
    with pytest.raises(ValueError, match="vec contains NaN or inf"):
        pose_vec2mat(torch.tensor([[0.0, 0.0, float("nan"), 0.0, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="src_image contains NaN or inf"):
        forward_warp(torch.full((1, 3, 8, 12), float("nan")), torch.ones(1, 1, 8, 12), torch.eye(4)[None], _K())


# issue 20: the splat computed offset by offset gives what the all-samples-at-once splat gave


def test_forward_warp_upscale2_hand_case_nearer_surface_and_tie_mean():
    # the scene of test_forward_warp_keeps_nearer_surface with 2x2 samples per pixel at offsets +-0.25: the near
    # point's four samples (depth 2) and the far point's (depth 4) all land on (3, 8); the near ones win and tie
    # (same z), so the image there is their mean: bilinear at (3 +- 0.25, 4 +- 0.25) of a single 1 at (3, 4) is
    # 0.75 * 0.75 for each sample
    H, W, f = 8, 12, 10.0
    K = _K(H=H, W=W, f=f)
    depth = torch.full((1, 1, H, W), 4.0)
    img = torch.zeros(1, 1, H, W)
    depth[0, 0, 3, 4], img[0, 0, 3, 4] = 2.0, 1.0
    img[0, 0, 3, 6] = 0.5
    T = torch.eye(4).unsqueeze(0)
    T[0, 0, 3] = 0.8
    out = forward_warp(img, depth, T, K, upscale=2)
    assert out.valid[0, 0, 3, 8]
    assert out.depth[0, 0, 3, 8].item() == pytest.approx(2.0)
    assert out.image[0, 0, 3, 8].item() == pytest.approx(0.5625)
    ref_image, ref_depth, ref_valid = forward_warp_reference(img, depth, T, K, upscale=2)
    assert torch.equal(out.valid, ref_valid)
    assert torch.allclose(out.image, ref_image, atol=1e-6) and torch.allclose(out.depth, ref_depth, atol=1e-6)


def test_forward_warp_upscale2_identity_averages_the_bilinear_samples():
    # identity: every sample lands on its own pixel, the four tie; on an image u^2 the mean of the samples at
    # u +- 0.25 is 0.75 u^2 + 0.125 ((u - 1)^2 + (u + 1)^2) = u^2 + 0.25 inside; at u = 0 the samples sit at 0
    # (clamped) and 0.25: (0 + 0.25) / 2; at u = W - 1 = 5 at 4.75 (0.25 * 16 + 0.75 * 25) and 5 (clamped)
    H, W = 4, 6
    u = torch.arange(W, dtype=torch.float32)
    img = (u**2).expand(1, 1, H, W).clone()
    depth = 1.0 + torch.rand(1, 1, H, W)
    out = forward_warp(img, depth, torch.eye(4)[None], _K(H=H, W=W), upscale=2)
    want = torch.cat([torch.tensor([0.125]), u[1:-1] ** 2 + 0.25, torch.tensor([(22.75 + 25.0) / 2])])
    assert out.valid.all() and torch.allclose(out.depth, depth)
    assert torch.allclose(out.image[0, 0], want.expand(H, W), atol=1e-5)


def test_forward_warp_gradients_match_the_reference():
    g = torch.Generator().manual_seed(3)
    H, W = 12, 16
    K = _K(H=H, W=W, f=12.0)
    T = pose_vec2mat(torch.tensor([[0.05, -0.02, 0.3, 0.01, 0.02, -0.01]]))
    weights = torch.rand(1, 4, H, W, generator=g)
    grads = []
    for splat in (lambda *a: forward_warp(*a, upscale=2), lambda *a: forward_warp_reference(*a, upscale=2)):
        img = torch.rand(1, 3, H, W, generator=torch.Generator().manual_seed(0)).requires_grad_()
        depth = (2.0 + torch.rand(1, 1, H, W, generator=torch.Generator().manual_seed(1))).requires_grad_()
        out = splat(img, depth, T, K)
        image, dep = (out.image, out.depth) if hasattr(out, "image") else out[:2]
        (torch.cat([image, dep], 1) * weights).sum().backward()
        grads.append((img.grad, depth.grad))
    assert torch.allclose(grads[0][0], grads[1][0], atol=1e-5) and torch.allclose(grads[0][1], grads[1][1], atol=1e-5)

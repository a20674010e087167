"""Tests of dacsac_lite.geometry against the synthetic world's exact ground truth (depth, poses, flow, residual).

Notation of the agreed interface: target frame t, source frame t+1; the residual of frame t is
`X_{t+1} - T_{t->t+1} X_t` in camera t+1 coordinates, the `residual` argument of `inverse_warp`.
Paper §3.1: stage 1 forward-warps the source with ego-motion only (Eq. 1); stage 2 inverse-warps it
with ego-motion plus the residual field (Eq. 2).
"""

import pytest
import torch

from dacsac_lite.data.synthetic import render_sequence
from dacsac_lite.geometry import forward_warp, inverse_warp, invert_pose

TGT, SRC = 1, 2


@pytest.fixture(scope="module")
def world():
    seq = render_sequence(3, 64, 208, seed=0)
    P = seq.cam_to_world.double()
    T_t2s = (invert_pose(P[SRC : SRC + 1]) @ P[TGT : TGT + 1]).float()
    return {
        "seq": seq,
        "K": seq.K[None],
        "T_tgt_to_src": T_t2s,
        "T_src_to_tgt": invert_pose(T_t2s.double()).float(),
        "moving": seq.moving_masks[TGT : TGT + 1],
    }


def _stage1(world, upscale=1):
    """Forward-warp the source (image and its moving mask as a 4th channel) into the target with ego-motion only."""
    seq = world["seq"]
    src = torch.cat([seq.images[SRC : SRC + 1], seq.moving_masks[SRC : SRC + 1].float()], 1)
    return forward_warp(src, seq.depth[SRC : SRC + 1], world["T_src_to_tgt"], world["K"], upscale=upscale)


def _photometric(image, target):
    return (image - target).abs().mean(1, keepdim=True)


@pytest.mark.parametrize("upscale, max_holes", [(1, 0.3), (2, 0.02)])
def test_forward_warp_depth_matches_next_frame_on_static_pixels(world, upscale, max_holes):
    # frame t splatted into frame t+1 (the camera drives forward: the image magnifies, leaving holes)
    seq = world["seq"]
    src = torch.cat([seq.images[TGT : TGT + 1], seq.moving_masks[TGT : TGT + 1].float()], 1)
    out = forward_warp(src, seq.depth[TGT : TGT + 1], world["T_tgt_to_src"], world["K"], upscale=upscale)
    gt = seq.depth[SRC : SRC + 1]
    # static: a static point of frame t landed on a static pixel of frame t+1
    static = out.valid & ~seq.moving_masks[SRC : SRC + 1] & (out.image[:, 3:] == 0)
    rel = ((out.depth - gt).abs() / gt)[static]
    assert static.sum() > 0.5 * gt.numel()
    # holes inside the image (the border rows and columns see what frame t did not)
    inner = ~out.valid[..., 8:-8, 16:-16]
    assert inner.float().mean() < max_holes, inner.float().mean()
    # rounding to the nearest target pixel moves a point by up to half a pixel: < 1 % on almost every pixel
    assert rel.median() < 0.01, rel.median()
    assert (rel < 0.05).float().mean() > 0.97
    # the image splatted with the depth agrees as well
    err = _photometric(out.image[:, :3], seq.images[SRC : SRC + 1])[static]
    assert err.mean() < 0.04


def test_stage1_misaligns_moving_cars_only(world):
    seq = world["seq"]
    out = _stage1(world)
    err = _photometric(out.image[:, :3], seq.images[TGT : TGT + 1])
    static = out.valid & ~world["moving"] & (out.image[:, 3:] == 0)
    moving = out.valid & world["moving"]
    assert moving.sum() > 100
    assert err[moving].mean() > 4 * err[static].mean()
    assert err[moving].mean() > 0.08


def test_stage2_residual_aligns_moving_cars(world):
    seq = world["seq"]
    target = seq.images[TGT : TGT + 1]
    args = (seq.images[SRC : SRC + 1], seq.depth[TGT : TGT + 1], world["T_tgt_to_src"], world["K"])
    ego = inverse_warp(*args)
    tot = inverse_warp(*args, residual=seq.residual[TGT : TGT + 1])
    e_ego, e_tot = _photometric(ego.image, target), _photometric(tot.image, target)
    static, moving = ~world["moving"], world["moving"]
    # the residual is zero on static points: stage 2 leaves them exactly as the rigid warp did
    assert torch.equal(seq.residual[TGT : TGT + 1] * static, torch.zeros_like(seq.residual[TGT : TGT + 1]))
    assert torch.equal(tot.image * static, ego.image * static)
    assert e_ego[ego.valid & moving].mean() > 0.08
    assert e_tot[tot.valid & moving].mean() < 0.25 * e_ego[ego.valid & moving].mean()
    assert e_tot[tot.valid & moving].mean() < 0.03
    assert e_tot[tot.valid & static].mean() < 0.04


def test_inverse_warp_pixels_are_the_ground_truth_flow(world):
    # with depth, pose and residual, the inverse warp sends every target pixel to where the flow says
    seq = world["seq"]
    out = inverse_warp(
        seq.images[SRC : SRC + 1], seq.depth[TGT : TGT + 1], world["T_tgt_to_src"], world["K"],
        residual=seq.residual[TGT : TGT + 1],
    )
    H, W = seq.images.shape[-2:]
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij")
    flow = out.pixels[0] - torch.stack([u, v])
    assert (flow - seq.flow[TGT]).abs().max() < 0.02


@pytest.mark.parametrize("upscale", [1, 2])
def test_forward_warp_matches_the_reference_splat_on_the_world(world, upscale):
    """Issue 20: the splat computed offset by offset against the all-samples-at-once one it replaced."""
    from forward_warp_reference import forward_warp_reference

    seq = world["seq"]
    src = torch.cat([seq.images[TGT : TGT + 1], seq.moving_masks[TGT : TGT + 1].float()], 1)
    args = (src, seq.depth[TGT : TGT + 1], world["T_tgt_to_src"], world["K"])
    out = forward_warp(*args, upscale=upscale)
    image, depth, valid = forward_warp_reference(*args, upscale)
    holes, ref_holes = (~out.valid).float().mean(), (~valid).float().mean()
    assert abs(holes - ref_holes) <= 0.002  # the same hole fraction within 0.2 %
    assert (out.valid == valid).float().mean() >= 0.998
    both = out.valid & valid
    # the same winner almost everywhere: a pixel may differ where a point lies within float rounding of a
    # pixel boundary or of another point's depth
    same = ((out.depth - depth).abs() <= 1e-5 * depth) & ((out.image - image).abs() <= 1e-4).all(1, keepdim=True)
    assert same[both].float().mean() >= 0.999

"""Tests of dacsac_lite.nets.motion: rigid ego transforms, gradient routing per mode, variants, input handling."""

import pytest
import torch
from module_state import public_state

from dacsac_lite.nets import MotionNet, count_parameters
from dacsac_lite.nets.motion import normalize_motion_input, safe_inverse_depth

H, W = 48, 64


def _inputs(B=2, h=H, w=W, seed=0):
    g = torch.Generator().manual_seed(seed)
    I_a, I_b = torch.rand(B, 3, h, w, generator=g), torch.rand(B, 3, h, w, generator=g)
    D_a = 1.0 + 20.0 * torch.rand(B, 1, h, w, generator=g)
    D_b = 1.0 + 20.0 * torch.rand(B, 1, h, w, generator=g)
    return I_a, D_a, I_b, D_b


def _randomise_dam_last_convs(net):
    """DAM starts as the identity (zero last conv), which blocks gradients into its attention head; undo that."""
    with torch.no_grad():
        for dam in net.dams.values():
            for block in dam.blocks.values():
                block.transform[-1].weight.normal_(0, 0.1)


def test_ego_is_a_rigid_transform():
    torch.manual_seed(0)
    net = MotionNet("lite")
    with torch.no_grad():
        net.ego_decoder.net[-1].bias.copy_(torch.tensor([30.0, -20.0, 50.0, 10.0, -15.0, 20.0]))  # visible motion
        T = net.ego(*_inputs())
    assert T.shape == (2, 4, 4)
    R = T[:, :3, :3]
    torch.testing.assert_close(R @ R.transpose(1, 2), torch.eye(3).expand(2, 3, 3), atol=1e-5, rtol=0)
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(2), atol=1e-5, rtol=0)
    torch.testing.assert_close(T[:, 3], torch.tensor([0.0, 0.0, 0.0, 1.0]).expand(2, 4))
    assert (R - torch.eye(3)).abs().max() > 0.05  # rotation is not trivially the identity


def test_output_scale_and_depth_scale_equivariance():
    torch.manual_seed(0)
    net = MotionNet("lite").eval().double()
    I_a, D_a, I_b, D_b = (t.double() for t in _inputs())
    with torch.no_grad():
        v1, r1 = net.ego_vector(I_a, D_a, I_b, D_b), net.residual(I_a, D_a, I_b, D_b)
        v3, r3 = net.ego_vector(I_a, 3 * D_a, I_b, 3 * D_b), net.residual(I_a, 3 * D_a, I_b, 3 * D_b)
    torch.testing.assert_close(v3[:, :3], 3 * v1[:, :3], rtol=1e-9, atol=1e-12)  # translations follow the depth scale
    torch.testing.assert_close(v3[:, 3:], v1[:, 3:], rtol=1e-9, atol=1e-12)  # rotations do not
    torch.testing.assert_close(r3, 3 * r1, rtol=1e-9, atol=1e-12)


def test_depth_normalisation_by_hand():
    I = torch.zeros(1, 3, 40, 40)
    D_a = torch.full((1, 1, 40, 40), 2.0)
    D_b = torch.full((1, 1, 40, 40), 4.0)
    D_b[..., :20, :] = 0.0  # a hole: unknown depth
    x, d_mean = normalize_motion_input(I, D_a, I, D_b)
    # valid inverse depths: 1600 pixels of 1/2 and 800 of 1/4 -> mean 5/12
    mean_disp = (1600 * 0.5 + 800 * 0.25) / 2400
    torch.testing.assert_close(d_mean, torch.tensor([1.0 / mean_disp]))
    torch.testing.assert_close(x[:, 3], torch.full((1, 40, 40), 0.5 / mean_disp))
    torch.testing.assert_close(x[0, 7, 30], torch.full((40,), 0.25 / mean_disp))
    assert (x[0, 7, :20] == 0).all()
    torch.testing.assert_close(x[0, 0, 0, 0], torch.tensor(-0.485 / 0.229))


def test_zero_depth_holes_give_finite_outputs_and_gradients():
    torch.manual_seed(0)
    net = MotionNet("lite")
    I_a, D_a, I_b, D_b = _inputs()
    D_a = D_a.clone()
    D_a[:, :, 10:30, 20:50] = 0.0  # a forward-warp hole
    D_a.requires_grad_(True)
    out = net.residual(I_a, D_a, I_b, D_b).sum() + net.ego(I_a, D_a, I_b, D_b).sum()
    out.backward()
    assert torch.isfinite(out) and torch.isfinite(D_a.grad).all()
    d = torch.tensor([0.0, 2.0], requires_grad=True)
    safe_inverse_depth(d).sum().backward()
    assert torch.equal(d.grad, torch.tensor([0.0, -0.25]))


def _used_and_unused(net, mode):
    names = dict(net.named_parameters())
    encoder = "encoder." if (mode == "ego" or net.shared_encoder) else "res_encoder."
    decoder = "ego_decoder." if mode == "ego" else "residual_decoder."
    used = {n for n in names if n.startswith((encoder, decoder)) or (n.startswith("dams.") and f".{mode}." in n)}
    return used, set(names) - used


@pytest.mark.parametrize("shared", [True, False])
@pytest.mark.parametrize("mode", ["ego", "res"])
def test_gradients_reach_exactly_the_parameters_of_the_mode(mode, shared):
    torch.manual_seed(0)
    net = MotionNet("lite", dam_position="last", shared_encoder=shared)
    _randomise_dam_last_convs(net)
    inputs = _inputs()
    out = net.ego(*inputs) if mode == "ego" else net.residual(*inputs)
    (out**2).sum().backward()
    used, unused = _used_and_unused(net, mode)
    grads = dict(net.named_parameters())
    for n in used:
        assert grads[n].grad is not None and grads[n].grad.abs().sum() > 0, f"no gradient in {n}"
    for n in unused:
        assert grads[n].grad is None, f"unexpected gradient in {n}"


@pytest.mark.parametrize("dam_position,n_dams", [("last", 3), ("every", 6), ("none", 0)])
@pytest.mark.parametrize("shared", [True, False])
def test_variants_build_and_run(dam_position, n_dams, shared):
    torch.manual_seed(0)
    net = MotionNet("lite", dam_position=dam_position, shared_encoder=shared)
    assert len(net.dams) == n_dams
    assert (net.res_encoder is None) == shared
    inputs = _inputs(B=1, h=50, w=70)  # not divisible by 32
    with torch.no_grad():
        T, (field, maps) = net.ego(*inputs), net.residual(*inputs, with_attention=True)
    assert T.shape == (1, 4, 4) and field.shape == (1, 3, 50, 70)
    assert torch.isfinite(field).all()
    assert set(maps) == {k.replace("_", ".") for k in net.dams}


def test_attention_maps_are_returned_with_the_feature_sizes():
    torch.manual_seed(0)
    net = MotionNet("lite")
    _randomise_dam_last_convs(net)
    state = public_state(net)
    with torch.no_grad():
        vector, ego_maps = net.ego_vector(*_inputs(), with_attention=True)
        field, res_maps = net.residual(*_inputs(), with_attention=True)
        assert torch.equal(vector, net.ego_vector(*_inputs())) and torch.equal(field, net.residual(*_inputs()))
    sizes = {"layer2.1": (2, 1, 6, 8), "layer3.1": (2, 1, 3, 4), "layer4.1": (2, 1, 2, 2)}
    for maps in (ego_maps, res_maps):
        assert {k: tuple(v.shape) for k, v in maps.items()} == sizes
    assert not torch.allclose(ego_maps["layer4.1"], res_maps["layer4.1"])  # each mode's own block
    assert public_state(net) == state  # the calls kept nothing on the modules


def test_bad_inputs():
    net = MotionNet("lite")
    I_a, D_a, I_b, D_b = _inputs()
    with pytest.raises(ValueError, match="dam_position"):
        MotionNet("lite", dam_position="first")
    with pytest.raises(ValueError, match=">= 0"):
        net.ego(I_a, -D_a, I_b, D_b)
    with pytest.raises(ValueError, match="D_b must have shape"):
        net.ego(I_a, D_a, I_b, D_b[:, :, :10])
    with pytest.raises(ValueError, match="NaN"):
        net.residual(I_a, D_a * float("nan"), I_b, D_b)
    with pytest.raises(ValueError, match="mode"):
        net.encode(torch.zeros(1, 8, 64, 64), "both")


def conv(c_in, c_out, k, bias=True):
    return c_in * c_out * k * k + (c_out if bias else 0)


def expected_motionnet_parameters(dam=True, shared=True):
    """Parameter count from the supplement Table "Details of MotionNet" (+ Gordon's refinement towers)."""
    encoder = 11_176_512 + (8 - 3) * 64 * 7 * 7  # ResNet18 without fc, conv1 on 8 channels

    def context_block(c):
        return conv(c, c // 2, 1) + conv(c // 2, 1, 1, bias=False) + conv(c, c // 4, 1) + 2 * (c // 4) + conv(c // 4, c, 1)

    dams = sum(2 * context_block(c) for c in (128, 256, 512)) if dam else 0
    ego = conv(512, 256, 1) + 2 * conv(256, 256, 3) + conv(256, 6, 1)
    res = conv(512, 3, 1, bias=False)  # mofconv_0
    for c in (512, 256, 128, 64, 64, 8):  # DAM_4, DAM_3, DAM_2, ResBlock_1_2, conv_0, input
        m = max(4, c)
        res += conv(c + 3, m, 3) + conv(c + 3, m, 3) + conv(m, m, 3) + conv(2 * m, 3, 1, bias=False)
    return encoder * (1 if shared else 2) + dams + ego + res


def test_parameter_counts_of_the_paper_models():
    assert count_parameters(MotionNet("paper")) == expected_motionnet_parameters() == 22_777_470
    assert count_parameters(MotionNet("paper", shared_encoder=False, dam_position="none")) == (
        expected_motionnet_parameters(dam=False, shared=False)
    )
    assert count_parameters(MotionNet("paper", shared_encoder=False)) == 33_969_662


def test_residual_scale_multiplies_the_field():
    torch.manual_seed(0)
    base = MotionNet("lite").eval()
    torch.manual_seed(0)
    tenfold = MotionNet("lite", residual_scale=0.1).eval()
    with torch.no_grad():
        a, b = base.residual(*_inputs()), tenfold.residual(*_inputs())
    assert torch.allclose(b, 10.0 * a, rtol=1e-5, atol=1e-9)
    with pytest.raises(ValueError, match="residual_scale"):
        MotionNet("lite", residual_scale=0.0)


def test_refine_channels_widens_only_the_narrow_refinement_towers():
    """Lite features are (8 input, 16, 16, 32, 64, 128) channels: a floor of 32 widens the full, 1/2, 1/4 blocks."""
    widths = lambda net: [block.tower_a[0].out_channels for block in net.residual_decoder.refine]  # noqa: E731
    assert widths(MotionNet("lite")) == [128, 64, 32, 16, 16, 8]
    wide = MotionNet("lite", refine_channels=32)
    assert widths(wide) == [128, 64, 32, 32, 32, 32]
    I_a = _inputs()[0]
    assert wide.residual(*_inputs()).shape == (I_a.shape[0], 3, *I_a.shape[-2:])
    with pytest.raises(ValueError, match="refine_channels"):
        MotionNet("lite", refine_channels=0)


def test_motion_mask_multiplies_the_field_by_the_sigmoid_of_a_fourth_channel():
    """model.motion_mask: the decoder refines 4 channels; residual = raw[:3] x sigmoid(raw[3]) x scale x d_mean."""
    net = MotionNet("lite", motion_mask=True).eval()
    assert [block.out.out_channels for block in net.residual_decoder.refine] == [4] * 6
    B, raw = 2, torch.zeros(2, 4, H, W)
    raw[:, 2] = 1.0  # every pixel moves 1 (raw units) along z
    raw[:, 3, :, : W // 2] = -30.0  # the mask is off on the left half, on (logit +30) on the right
    raw[:, 3, :, W // 2 :] = 30.0
    net.residual_decoder.forward = lambda features: raw
    inputs = _inputs(B)
    _, d_mean = normalize_motion_input(*inputs)
    with torch.no_grad():
        field = net.residual(*inputs)
    scale = 0.01 * d_mean.view(-1, 1, 1)
    assert torch.allclose(field[:, 2, :, W // 2 :], scale.expand(B, H, W // 2), rtol=1e-6)
    assert field[:, 2, :, : W // 2].abs().max() < 1e-12 and field[:, :2].abs().max() == 0
    with torch.no_grad():
        unmasked, mask, _ = net.residual_parts(*inputs)  # the two parts that `residual` multiplies
    assert torch.allclose(unmasked[:, 2], scale.expand(B, H, W), rtol=1e-6) and unmasked[:, :2].abs().max() == 0
    assert mask[:, 0, :, W // 2 :].min() == 1.0 and mask[:, 0, :, : W // 2].max() < 1e-12
    plain = MotionNet("lite")
    assert plain.residual(*inputs).shape == field.shape == (B, 3, H, W)
    assert plain.residual_parts(*inputs)[1] is None
    assert [block.out.out_channels for block in plain.residual_decoder.refine] == [3] * 6

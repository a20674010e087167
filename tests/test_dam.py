"""Tests of dacsac_lite.nets.dam: identity at start, the context block by hand, mode separation."""

import pytest
import torch
from module_state import public_state

from dacsac_lite.nets.dam import DAM, attention_mass, attention_pool


def _randomise_last_convs(dam):
    """Give the zero-initialised last transform convs random values (a DAM that has been trained)."""
    with torch.no_grad():
        for block in dam.blocks.values():
            block.transform[-1].weight.normal_(0, 0.1)
            block.transform[-1].bias.normal_(0, 0.1)


def test_identity_at_initialisation():
    torch.manual_seed(0)
    dam = DAM(16)
    x = torch.randn(2, 16, 5, 7)
    for mode in ("ego", "res"):
        assert torch.equal(dam(x, mode)[0], x)


def test_attention_is_a_softmax_over_positions():
    torch.manual_seed(0)
    dam = DAM(8)
    x = torch.randn(3, 8, 4, 6)
    _, a = dam(x, "res")
    assert a.shape == (3, 1, 4, 6)
    assert (a > 0).all()
    torch.testing.assert_close(a.sum(dim=(1, 2, 3)), torch.ones(3))


def test_the_map_is_returned_detached_and_no_state_is_kept():
    torch.manual_seed(0)
    dam = DAM(8)
    before = public_state(dam)
    x = torch.randn(2, 8, 4, 6, requires_grad=True)
    out, attention = dam(x, "ego")
    assert out.requires_grad and not attention.requires_grad
    torch.testing.assert_close(attention, dam.blocks["ego"].spatial_attention(x))
    assert public_state(dam) == before  # the call wrote nothing on the module


def test_attention_pool_by_hand():
    x = torch.arange(2 * 3 * 2 * 2, dtype=torch.float32).reshape(2, 3, 2, 2)
    a = torch.tensor([[1.0, 0.0], [0.0, 0.0]]).expand(2, 1, 2, 2)  # all weight on pixel (0, 0)
    torch.testing.assert_close(attention_pool(x, a), x[:, :, :1, :1])
    uniform = torch.full((2, 1, 2, 2), 0.25)
    torch.testing.assert_close(attention_pool(x, uniform), x.mean(dim=(2, 3), keepdim=True))


def test_context_block_matches_a_hand_computation():
    torch.manual_seed(0)
    c, h, w = 8, 3, 5
    dam = DAM(c)
    _randomise_last_convs(dam)
    x = torch.randn(2, c, h, w)
    blk = dam.blocks["ego"]
    conv_a, conv_b = blk.attention_head[0], blk.attention_head[2]
    conv_1, norm, conv_2 = blk.transform[0], blk.transform[1], blk.transform[3]

    def conv1x1(layer, t):  # t [B,c,N] -> [B,c',N]
        return torch.einsum("oc,bcn->bon", layer.weight[:, :, 0, 0], t) + layer.bias.view(1, -1, 1)

    flat = x.reshape(2, c, h * w)
    assert conv_b.bias is None
    hidden = torch.relu(conv1x1(conv_a, flat))
    logits = torch.einsum("oc,bcn->bon", conv_b.weight[:, :, 0, 0], hidden)  # [B,1,N]
    a = torch.exp(logits) / torch.exp(logits).sum(-1, keepdim=True)
    context = (flat * a).sum(-1, keepdim=True)  # [B,c,1]
    z = conv1x1(conv_1, context)  # [B,c/4,1]
    z = (z - z.mean(1, keepdim=True)) / torch.sqrt(z.var(1, unbiased=False, keepdim=True) + norm.eps)
    z = torch.relu(z * norm.weight.view(1, -1, 1) + norm.bias.view(1, -1, 1))
    expected = x + conv1x1(conv_2, z).reshape(2, c, 1, 1)
    with torch.no_grad():
        out, attention = dam(x, "ego")
        torch.testing.assert_close(out, expected, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(attention, a.reshape(2, 1, h, w), rtol=1e-5, atol=1e-6)


def test_one_step_leaves_the_identity_and_only_the_active_block_learns():
    torch.manual_seed(0)
    dam = DAM(8)
    x = torch.randn(2, 8, 4, 4)
    res_before = {k: v.clone() for k, v in dam.blocks["res"].state_dict().items()}
    opt = torch.optim.SGD(dam.parameters(), lr=0.1)
    loss = (dam(x, "ego")[0] - (x + 1.0)).pow(2).mean()  # needs a constant shift: the identity cannot do it
    loss.backward()
    assert all(p.grad is None for p in dam.blocks["res"].parameters())
    assert dam.blocks["ego"].transform[-1].weight.grad.abs().sum() > 0
    opt.step()
    with torch.no_grad():
        assert not torch.allclose(dam(x, "ego")[0], x)
        assert torch.equal(dam(x, "res")[0], x)
    for k, v in dam.blocks["res"].state_dict().items():
        assert torch.equal(v, res_before[k]), k


def test_modes_use_different_parameters():
    torch.manual_seed(0)
    dam = DAM(8)
    _randomise_last_convs(dam)
    x = torch.randn(1, 8, 4, 4)
    dam(x, "res")[0].sum().backward()
    ego_grads = [p.grad for p in dam.blocks["ego"].parameters()]
    res_grads = [p.grad for p in dam.blocks["res"].parameters()]
    assert all(g is None for g in ego_grads)
    assert all(g is not None and g.abs().sum() > 0 for g in res_grads)
    with torch.no_grad():
        assert not torch.allclose(dam(x, "ego")[0], dam(x, "res")[0])


def test_bad_inputs():
    dam = DAM(8)
    with pytest.raises(ValueError, match="mode"):
        dam(torch.randn(1, 8, 2, 2), "both")
    with pytest.raises(ValueError, match=r"DAM\(8\)"):
        dam(torch.randn(1, 4, 2, 2), "ego")


def test_attention_mass():
    mask = torch.zeros(1, 1, 8, 12, dtype=torch.bool)
    mask[..., :4, :3] = True  # one eighth of the image: the top-left cell of a 2x4 grid
    uniform = torch.full((1, 1, 2, 4), 1 / 8)
    torch.testing.assert_close(attention_mass(uniform, mask), torch.tensor([1 / 8]))
    peaked = torch.zeros(1, 1, 2, 4)
    peaked[..., 0, 0] = 1.0
    torch.testing.assert_close(attention_mass(peaked, mask), torch.tensor([1.0]))
    peaked[..., 0, 0], peaked[..., 1, 3] = 0.5, 0.5
    torch.testing.assert_close(attention_mass(peaked, mask), torch.tensor([0.5]))

"""Hidden checks for chapter 04 (DAM), run only by `dacsac-lite classroom grade`."""

from __future__ import annotations

from typing import Callable

import torch

from dacsac_lite.nets.dam import DAM, attention_mass

LIBRARY = {
    "check_context_block": ["dacsac_lite.nets.dam.ContextBlock.forward", "dacsac_lite.nets.dam.attention_pool"],
    "check_attention_mass": ["dacsac_lite.nets.dam.attention_mass"],
}


def check_context_block(fn: Callable[[torch.nn.Module, torch.Tensor], torch.Tensor]) -> None:
    """The ego block of another DAM, other sizes."""
    g = torch.Generator().manual_seed(401)
    block = DAM(32).blocks["ego"]
    with torch.no_grad():
        for p in block.parameters():
            p.copy_(0.3 * torch.randn(p.shape, generator=g))
        x = torch.randn(3, 32, 4, 9, generator=g)
        want, _ = block(x)
        got = fn(block, x)
    assert got.shape == x.shape and (got - want).abs().max().item() < 1e-4, "another block and input: wrong output"


def check_attention_mass(fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor]) -> None:
    """A mask 8 times the attention's size, all or nothing masked."""
    g = torch.Generator().manual_seed(402)
    attention = torch.softmax(torch.randn(2, 15, generator=g), dim=1).reshape(2, 1, 3, 5)
    mask = torch.rand(2, 1, 24, 40, generator=g) > 0.5
    assert torch.allclose(fn(attention, mask), attention_mass(attention, mask), atol=1e-5), "wrong mass for another mask"
    full = torch.ones(2, 1, 24, 40, dtype=torch.bool)
    assert torch.allclose(fn(attention, full), torch.ones(2), atol=1e-5), "a full mask holds all the attention"
    assert torch.allclose(fn(attention, ~full), torch.zeros(2), atol=1e-6), "an empty mask holds none"

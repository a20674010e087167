"""Dynamics attention module (§3.2, supplement Table "Details of DAM").

Two GCNet-style context blocks (Cao et al. 2019) on the same feature, one for ego-motion and one for
residual motion; `forward(x, mode)` runs only the block of that mode, so the shared encoder of
MotionNet extracts different features for its two decoders. One context block:

1. spatial attention: 1x1 conv c -> c/2, ReLU, 1x1 conv c/2 -> 1 (no bias: the softmax would ignore it),
   softmax over all h*w positions;
2. attention pooling: the softmax-weighted sum of the feature over positions, a context vector [B,c,1,1];
3. transform: 1x1 conv c -> c/4 (reduction r = 4), LayerNorm, ReLU, 1x1 conv c/4 -> c;
4. fusion: the transformed context is added to the feature at every position.

The last transform conv starts at zero (GCNet's `last_zero_init`), so DAM starts as the identity.
`DAM.forward` returns the attention map of the call with its output (detached, for pictures); a DAM keeps no
state between calls.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from dacsac_lite.shapes import check_shape

MODES = ("ego", "res")


def check_mode(mode: str) -> None:
    """Raise ValueError unless mode is "ego" or "res"."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")


def attention_pool(x: torch.Tensor, attention: torch.Tensor) -> torch.Tensor:
    """Context vector `sum_p a(p) x(p)`: x [B,c,h,w], attention [B,1,h,w] (sums to 1) -> [B,c,1,1]."""
    B, c = x.shape[:2]
    pooled = torch.bmm(x.reshape(B, c, -1), attention.reshape(B, -1, 1))
    return pooled.reshape(B, c, 1, 1)


class ContextBlock(nn.Module):
    """One GCNet context block with a two-layer attention head: x [B,c,h,w] -> x + transform(context)."""

    def __init__(self, channels: int, reduction: int = 4) -> None:
        super().__init__()
        if channels < reduction or channels < 2:
            raise ValueError(f"channels ({channels}) must be >= reduction ({reduction}) and >= 2")
        hidden = channels // reduction
        self.attention_head = nn.Sequential(
            nn.Conv2d(channels, channels // 2, 1), nn.ReLU(inplace=True), nn.Conv2d(channels // 2, 1, 1, bias=False)
        )  # no bias on the logits: softmax ignores a constant
        self.transform = nn.Sequential(
            nn.Conv2d(channels, hidden, 1),
            nn.LayerNorm([hidden, 1, 1]),
            nn.ReLU(inplace=True),
            nn.Conv2d(hidden, channels, 1),
        )
        nn.init.zeros_(self.transform[-1].weight)
        nn.init.zeros_(self.transform[-1].bias)

    def spatial_attention(self, x: torch.Tensor) -> torch.Tensor:
        """Softmax over all positions of the attention head's logits: [B,c,h,w] -> [B,1,h,w], sums to 1."""
        B, _, h, w = x.shape
        logits = self.attention_head(x).reshape(B, h * w)
        return torch.softmax(logits, dim=1).reshape(B, 1, h, w)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x [B,c,h,w] -> (x + transform(attention_pool(x)) [B,c,h,w], attention [B,1,h,w])."""
        attention = self.spatial_attention(x)
        return x + self.transform(attention_pool(x, attention)), attention


class DAM(nn.Module):
    """Dynamics attention module: an "ego" and a "res" context block on features [B,channels,h,w]."""

    def __init__(self, channels: int, reduction: int = 4) -> None:
        super().__init__()
        self.channels = channels
        self.blocks = nn.ModuleDict({mode: ContextBlock(channels, reduction) for mode in MODES})

    def forward(self, x: torch.Tensor, mode: str) -> tuple[torch.Tensor, torch.Tensor]:
        """x [B,c,h,w] -> (out [B,c,h,w], attention [B,1,h,w] detached) through the block of `mode` ("ego" or "res")."""
        check_mode(mode)
        check_shape(x, f"B,{self.channels},h,w", f"the input of DAM({self.channels})")
        out, attention = self.blocks[mode](x)
        return out, attention.detach()


def attention_mass(attention: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Share of the attention on a region: attention [B,1,h,w] (sums to 1), mask [B,1,H,W] -> [B] in [0,1].

    The mask is area-averaged to the attention grid (the fraction of each cell it covers), so a uniform
    attention gives the region's area fraction (exactly when H, W are multiples of h, w): more than that
    means the block looks at the region.
    """
    check_shape(mask, "B,1,H,W", "mask", check_shape(attention, "B,1,h,w", "attention"))
    cover = F.adaptive_avg_pool2d(mask.to(attention.dtype), attention.shape[-2:])
    return (attention * cover).sum(dim=(1, 2, 3))

"""Hidden checks for chapter 05 (CSAC), run only by `dacsac-lite classroom grade`: never in the student's copy."""

from __future__ import annotations

from typing import Callable

import torch

from dacsac_lite import csac

LIBRARY = {
    "check_relative_l1": ["dacsac_lite.csac.relative_l1", "dacsac_lite.csac_kernels.scaled_relative_l1"],
    "check_penalty": ["dacsac_lite.csac.contrastive_penalty", "dacsac_lite.csac_kernels._eq5",
                      "dacsac_lite.csac_kernels.PenaltySum.forward"],
}


def check_relative_l1(fn: Callable[..., torch.Tensor]) -> None:
    """Other shapes, signs and floors than the visible check."""
    g = torch.Generator().manual_seed(105)
    h, q = torch.randn(3, 1, 5, 3, generator=g, dtype=torch.float64), torch.randn(1, 4, 5, 3, generator=g, dtype=torch.float64)
    h[0, 0, :, 1] = 0.0  # an axis on which the hypothesis does not move
    for eps in (1e-3, 0.5):
        out = fn(h, q, eps)
        assert tuple(out.shape) == (3, 4, 5), f"[3,1,5,3] against [1,4,5,3] gives [3,4,5], got {tuple(out.shape)}"
        assert torch.allclose(out, csac.relative_l1(h, q, eps), atol=1e-9), f"wrong distances with eps = {eps}"


def check_penalty(fn: Callable[..., torch.Tensor]) -> None:
    """Other magnitudes, slopes and a refined magnitude below the floor."""
    g = torch.Generator().manual_seed(205)
    v = 0.3 * torch.randn(11, 3, generator=g, dtype=torch.float64)
    for m_bar, alpha, beta in ((0.25, 30.0, 0.2), (1e-4, 5.0, 0.1), (0.6, 60.0, 0.0)):
        for is_fg in (True, False):
            m = torch.tensor(m_bar, dtype=torch.float64)
            want = csac.contrastive_penalty(v, m, torch.tensor(is_fg), alpha, beta)
            got = fn(v, m, is_fg, alpha, beta)
            assert torch.allclose(got, want, atol=1e-9), (
                f"|v_bar| = {m_bar}, is_fg = {is_fg}, alpha = {alpha}, beta = {beta}: wrong penalties"
            )

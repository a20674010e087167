"""Hidden checks for chapter 06 (losses), run only by `dacsac-lite classroom grade`."""

from __future__ import annotations

from typing import Callable

import torch

from dacsac_lite.losses import motion_smoothness_loss, photometric_error

LIBRARY = {
    "check_photometric_error": ["dacsac_lite.losses.photometric_error"],
    "check_motion_smoothness": ["dacsac_lite.losses.motion_smoothness_loss", "dacsac_lite.losses.motion_edge_weights"],
}


def check_photometric_error(fn: Callable[..., torch.Tensor]) -> None:
    """Other sizes and weights, identical images."""
    g = torch.Generator().manual_seed(601)
    x, y = torch.rand(3, 3, 7, 9, generator=g), torch.rand(3, 3, 7, 9, generator=g)
    for gammas in ((0.5, 0.5), (2.0, 0.1)):
        assert torch.allclose(fn(x, y, gammas), photometric_error(x, y, gammas), atol=1e-5), f"wrong error, gammas {gammas}"
    assert fn(x, x, (0.3, 1.5)).abs().max().item() < 1e-5, "an image against itself has no error"


def check_motion_smoothness(fn: Callable[..., torch.Tensor]) -> None:
    """Other sizes, taus and a depth scale that mean normalisation removes."""
    g = torch.Generator().manual_seed(602)
    r, d = torch.randn(3, 3, 5, 11, generator=g), 0.5 + 3.0 * torch.rand(3, 1, 5, 11, generator=g)
    for tau in (0.5, 0.05):
        assert torch.allclose(fn(r, d, tau), motion_smoothness_loss(r, d, tau), atol=1e-5), f"wrong loss, tau {tau}"
    assert torch.allclose(fn(r, 10.0 * d, 0.5), fn(r, d, 0.5), atol=1e-5), "the depth is mean-normalised: its scale cannot matter"

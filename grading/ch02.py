"""Hidden checks for chapter 02 (forward warping), run only by `dacsac-lite classroom grade`."""

from __future__ import annotations

from typing import Callable

import torch

from dacsac_lite.geometry import pose_vec2mat, transform_points

LIBRARY = {"check_zbuffer": ["dacsac_lite.geometry.forward_warp"], "check_total_motion": ["dacsac_lite.geometry.inverse_warp"]}


def check_zbuffer(fn: Callable[[torch.Tensor, torch.Tensor, int], torch.Tensor]) -> None:
    """Every pixel, float64 depths, no point at all."""
    g = torch.Generator().manual_seed(201)
    index = torch.randint(0, 30, (200,), generator=g)
    depth = torch.rand(200, generator=g, dtype=torch.float64) * 80 + 0.1
    out = fn(index, depth, 33)
    want = torch.zeros(33, dtype=torch.float64).scatter_reduce(0, index, depth, reduce="amin", include_self=False)
    assert out.shape == (33,) and torch.allclose(out.double(), want, rtol=1e-6), "wrong nearest depths (or not 0 where none)"
    empty = fn(torch.zeros(0, dtype=torch.long), torch.zeros(0), 4)
    assert empty.shape == (4,) and not empty.any(), "no points: every pixel is 0"


def check_total_motion(fn: Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]) -> None:
    """float64, a batch of three, a zero residual."""
    g = torch.Generator().manual_seed(202)
    T = pose_vec2mat(torch.randn(3, 6, generator=g, dtype=torch.float64))
    points = torch.randn(3, 3, 2, 5, generator=g, dtype=torch.float64)
    residual = torch.randn(3, 3, 2, 5, generator=g, dtype=torch.float64)
    want = transform_points(T, points)
    assert torch.allclose(fn(points, T, torch.zeros_like(points)), want, atol=1e-9), "a zero residual: R X + t"
    assert torch.allclose(fn(points, T, residual), want + residual, atol=1e-9), "R X + t + t_res for another batch"

"""Hidden checks for chapter 01 (camera geometry), run only by `dacsac-lite classroom grade`."""

from __future__ import annotations

from typing import Callable

import torch

from dacsac_lite.geometry import invert_pose, pose_vec2mat, project

LIBRARY = {"check_project": ["dacsac_lite.geometry.project"], "check_relative_pose": []}


def check_project(fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor]) -> None:
    """float64, a skew-free K with fx != fy per batch element, points far and near."""
    g = torch.Generator().manual_seed(101)
    pts = torch.randn(3, 3, 2, 6, generator=g, dtype=torch.float64)
    pts[:, 2] = pts[:, 2].abs() * 30 + 0.2
    K = torch.zeros(3, 3, 3, dtype=torch.float64)
    K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2], K[:, 2, 2] = torch.rand(5, 3, generator=g, dtype=torch.float64) * 50 + 1
    K[:, 2, 2] = 1.0
    assert torch.allclose(fn(pts, K), project(pts, K)[0], atol=1e-8), "wrong pixels for another batch of points and K"


def check_relative_pose(fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor]) -> None:
    """Composition: T_a_to_c = T_b_to_c @ T_a_to_b, and the identity for a camera with itself."""
    g = torch.Generator().manual_seed(102)
    a, b, c = (pose_vec2mat(torch.randn(2, 6, generator=g, dtype=torch.float64)) for _ in range(3))
    assert torch.allclose(fn(a, a), torch.eye(4, dtype=torch.float64).expand(2, 4, 4), atol=1e-9), "a camera to itself is I"
    assert torch.allclose(fn(a, c), fn(b, c) @ fn(a, b), atol=1e-9), "T_a_to_c must equal T_b_to_c @ T_a_to_b"
    assert torch.allclose(fn(a, b), invert_pose(b) @ a, atol=1e-9), "wrong relative pose for another pair of cameras"

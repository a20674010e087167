"""Hidden checks for chapter 11 (Waymo), run only by `dacsac-lite classroom grade`."""

from __future__ import annotations

from typing import Callable

import numpy as np

from dacsac_lite.data import waymo

LIBRARY = {"check_opencv_to_waymo": [], "check_column_azimuths": ["dacsac_lite.data.waymo.range_image_to_points"]}


def check_opencv_to_waymo(fn: Callable[[], np.ndarray]) -> None:
    """A rotation: orthonormal with determinant 1, and a point straight ahead goes to +x."""
    M = np.asarray(fn(), dtype=np.float64)
    assert np.allclose(M @ M.T, np.eye(3)) and np.isclose(np.linalg.det(M), 1.0), "M must be a rotation"
    assert np.allclose(M @ [0.0, 0.0, 5.0], [5.0, 0.0, 0.0]), "a point 5 m ahead (OpenCV z) is 5 m forward (Waymo x)"


def check_column_azimuths(fn: Callable[[int], np.ndarray]) -> None:
    """Other column counts, against the library's rays."""
    for columns in (1, 3, 2650):
        got = np.asarray(fn(columns), dtype=np.float64)
        points = waymo.range_image_to_points(np.ones((1, columns, 1)), np.eye(4), np.zeros(1))
        gap = np.angle(np.exp(1j * (got - np.arctan2(points[:, 1], points[:, 0]))))
        assert got.shape == (columns,) and np.abs(gap).max() < 1e-9, f"{columns} columns: wrong azimuths"

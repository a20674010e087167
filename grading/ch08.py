"""Hidden checks for chapter 08 (evaluation), run only by `dacsac-lite classroom grade`."""

from __future__ import annotations

from typing import Callable

import numpy as np

from dacsac_lite.eval import odometry, sceneflow

LIBRARY = {
    "check_d1_all": ["dacsac_lite.eval.sceneflow.is_outlier", "dacsac_lite.eval.sceneflow.count_outliers",
                     "dacsac_lite.eval.sceneflow.outlier_maps"],
    "check_last_frame": ["dacsac_lite.eval.odometry.last_frame_from_segment_length"],
}


def check_d1_all(fn: Callable[[np.ndarray, np.ndarray, np.ndarray], float]) -> None:
    """Estimates below the ground truth, no valid pixel, other images."""
    rng = np.random.default_rng(108)
    for _ in range(3):
        g = rng.uniform(0.5, 200.0, size=(5, 11))
        e = g - np.abs(rng.normal(0.0, 8.0, size=g.shape))
        v = rng.random(g.shape) > 0.5
        want = 100.0 * sceneflow.is_outlier(np.abs(g - e), g)[v].sum() / max(v.sum(), 1)
        assert abs(float(fn(g, v, e)) - want) < 1e-9, f"D1-all {want:.4f} %, got {float(fn(g, v, e)):.4f}"
    none = np.zeros((5, 11), bool)
    assert float(fn(g, none, e)) == 0.0, "no valid pixel: D1-all is 0"


def check_last_frame(fn: Callable[[np.ndarray, int, float], int]) -> None:
    """Segments longer than the trajectory, uneven steps."""
    rng = np.random.default_rng(208)
    d = np.concatenate([[0.0], np.cumsum(rng.uniform(0.1, 3.0, size=60))])
    for first, length in ((0, 1e6), (59, 0.0), (10, 5.0), (0, float(d[-1]) - 1e-9), (25, 40.0)):
        want = odometry.last_frame_from_segment_length(d, first, length)
        assert int(fn(d, first, length)) == want, f"first frame {first}, length {length}: expected {want}"

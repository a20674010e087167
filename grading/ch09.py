"""Hidden checks for chapter 09 (KITTI), run only by `dacsac-lite classroom grade`."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from dacsac_lite.data import kitti
from dacsac_lite.eval import depth as depth_eval

LIBRARY = {
    "check_velodyne_projection": ["dacsac_lite.data.kitti.depth_from_velodyne"],
    "check_constant_abs_rel": ["dacsac_lite.eval.depth.compute_depth_errors", "dacsac_lite.eval.depth.evaluate_depth"],
}


def check_velodyne_projection(fn: Callable[[np.ndarray, np.ndarray, int, int], np.ndarray]) -> None:
    """Another calibration and image size, a camera 0.27 m to the side."""
    H, W = 9, 21
    calib = kitti.KittiCalib(
        cam_to_cam={"S_rect_02": np.array([W, H], float), "R_rect_00": np.eye(3).ravel(),
                    "P_rect_02": np.array([15.0, 0.0, 10.2, 1.5, 0.0, 16.0, 4.4, 0.0, 0.0, 0.0, 1.0, 0.0])},
        velo_to_cam={"R": np.array([0.0, -1.0, 0.0, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0]), "T": np.array([0.27, 0.0, 0.3])},
        calib_dir=Path("."),
    )
    rng = np.random.default_rng(109)
    for _ in range(3):
        pts = np.c_[rng.uniform(-3, 30, 500), rng.uniform(-8, 8, 500), rng.uniform(-2, 2, 500), rng.uniform(0, 1, 500)]
        pts = pts.astype(np.float32)
        want = kitti.depth_from_velodyne(pts, calib, cam=2)
        got = np.asarray(fn(pts, calib.velo_to_image(2), H, W), dtype=np.float64)
        assert got.shape == (H, W) and np.allclose(got, want, atol=1e-5), "another calibration: wrong depth map"


def check_constant_abs_rel(fn: Callable[[np.ndarray], float]) -> None:
    """Constant depths, two values far apart."""
    for gt in (np.full(7, 12.5), np.array([2.0, 70.0]), np.random.default_rng(209).uniform(2.0, 70.0, size=51)):
        want = depth_eval.evaluate_depth([gt[None]], [np.ones((1, len(gt)))], "waymo").all["abs_rel"]
        assert abs(float(fn(gt)) - want) < 1e-9, f"abs rel {want:.6f} for {len(gt)} depths, got {float(fn(gt)):.6f}"

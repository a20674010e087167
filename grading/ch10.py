"""Hidden checks for chapter 10 (Cityscapes), run only by `dacsac-lite classroom grade`."""

from __future__ import annotations

from typing import Callable

import numpy as np

from dacsac_lite.data.cityscapes import KEEP_ROWS
from dacsac_lite.data.frame import Frame, crop_frame, resize_frame

LIBRARY = {
    "check_prepared_intrinsics": ["dacsac_lite.data.frame.crop_frame", "dacsac_lite.data.frame.resize_frame"],
    "check_disparity_to_depth": ["dacsac_lite.data.cityscapes.read_cityscapes_depth"],
}


def check_prepared_intrinsics(fn: Callable[[np.ndarray, int, int, int, int], np.ndarray]) -> None:
    """A height that 0.75 does not divide, an upscale."""
    for K, h, w, oh, ow in ((np.array([[500.0, 0.0, 321.0], [0.0, 510.0, 243.0], [0.0, 0.0, 1.0]]), 482, 640, 97, 301),
                            (np.array([[90.0, 0.0, 60.0], [0.0, 95.0, 41.0], [0.0, 0.0, 1.0]]), 81, 120, 200, 400)):
        top = crop_frame(Frame(np.zeros((h, w, 3), np.float32), K), 0, 0, w, int(h * KEEP_ROWS))
        want = resize_frame(top, ow, oh).K
        got = np.asarray(fn(K, h, w, oh, ow), dtype=np.float64)
        assert got.shape == (3, 3) and np.allclose(got, want, rtol=1e-9), f"{h} x {w} -> {oh} x {ow}: wrong K"


def check_disparity_to_depth(fn: Callable[[np.ndarray, float, float], np.ndarray]) -> None:
    """Other baseline and focal length, the largest PNG value."""
    p = np.array([[0, 1, 2, 65535], [300, 7000, 0, 12345]], np.uint16)
    d = np.where(p > 0, (p.astype(np.float64) - 1.0) / 256.0, 0.0)
    want = np.where(d > 0, 0.3 * 1000.0 / np.where(d > 0, d, 1.0), 0.0)
    got = np.asarray(fn(p, 0.3, 1000.0), dtype=np.float64)
    assert got.shape == p.shape and np.allclose(got, want, rtol=1e-6), "baseline 0.3, fx 1000: wrong depths"

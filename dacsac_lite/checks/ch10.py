"""Self-checks for the exercises of chapter 10 (Cityscapes: the full run)."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from dacsac_lite.data.cityscapes import KEEP_ROWS, read_cityscapes_depth
from dacsac_lite.data.fixtures import cityscapes_camera
from dacsac_lite.data.frame import Frame, crop_frame, resize_frame


def check_prepared_intrinsics(fn: Callable[[np.ndarray, int, int, int, int], np.ndarray]) -> None:
    """`fn(K [3,3], height, width, out_height, out_width) -> K'` of a frame cropped to its top 75 % and resized."""
    rng = np.random.default_rng(10)
    cases = [(np.array([[2262.5, 0.0, 1096.9], [0.0, 2265.3, 513.1], [0.0, 0.0, 1.0]]), 1024, 2048, 256, 832)]
    for _ in range(4):
        h, w = int(rng.integers(40, 200)) * 4, int(rng.integers(40, 400)) * 2
        f = rng.uniform(0.5, 2.0) * w
        K = np.array([[f, 0.0, rng.uniform(0.4, 0.6) * w], [0.0, f * rng.uniform(0.9, 1.1), rng.uniform(0.4, 0.6) * h],
                      [0.0, 0.0, 1.0]])  # fmt: skip
        cases.append((K, h, w, int(rng.integers(32, 128)), int(rng.integers(64, 416))))
    for K, h, w, oh, ow in cases:
        top = crop_frame(Frame(np.zeros((h, w, 3), np.float32), K), 0, 0, w, int(h * KEEP_ROWS))
        want = resize_frame(top, ow, oh).K
        got = np.asarray(fn(K, h, w, oh, ow), dtype=np.float64)
        assert got.shape == (3, 3) and np.allclose(got, want, rtol=1e-9), (
            f"for a {w}x{h} frame prepared at {ow}x{oh}, K' should be\n{np.round(want, 4)}\nbut yours is\n"
            f"{np.round(got, 4)}: the crop keeps the top {KEEP_ROWS:.0%} of the rows (cx, cy unchanged), the resize "
            f"scales row 0 by {ow}/{w} and row 1 by {oh}/(the kept rows)"
        )
    print("ch10 check passed: K follows the crop and the resize")


def check_disparity_to_depth(fn: Callable[[np.ndarray, float, float], np.ndarray]) -> None:
    """`fn(p [H,W] uint16 PNG values, baseline, fx) -> depth [H,W]` (0 where there is no disparity)."""
    rng = np.random.default_rng(10)
    cases = [np.array([[0, 1, 257, 513]], np.uint16)]
    cases += [rng.integers(0, 30000, size=(int(rng.integers(2, 9)), int(rng.integers(2, 9)))).astype(np.uint16)
              for _ in range(4)]  # fmt: skip
    fx = 2262.52
    K = np.array([[fx, 0.0, 1096.98], [0.0, 2265.30, 513.14], [0.0, 0.0, 1.0]])
    camera = cityscapes_camera(K)
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "c.json").write_text(json.dumps(camera))
        for p in cases:
            cv2.imwrite(str(Path(tmp) / "d.png"), p)
            want = read_cityscapes_depth(Path(tmp) / "d.png", Path(tmp) / "c.json")
            got = np.asarray(fn(p, camera["extrinsic"]["baseline"], fx), dtype=np.float64)
            assert got.shape == p.shape and np.allclose(got, want, rtol=1e-5), (
                f"for PNG values {p.ravel()[:4].tolist()}... the depths should be "
                f"{np.round(want.ravel()[:4], 3).tolist()}... but yours are {np.round(got.ravel()[:4], 3).tolist()}: "
                "d = (p - 1) / 256 for p > 0, depth = baseline * fx / d, 0 where d = 0"
            )
    print("ch10 check passed: Cityscapes disparities become depths")

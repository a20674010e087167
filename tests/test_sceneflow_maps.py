"""KITTI 2015 maps (dacsac_lite.data.sceneflow_maps): the PNG codecs and the maps of a moving scene."""

import cv2
import numpy as np
import pytest
import torch

from dacsac_lite.data import sceneflow_maps as maps


def test_disparity_png_round_trip_with_invalid(tmp_path):
    rng = np.random.default_rng(0)
    disp = rng.integers(1, 65536, size=(5, 7)) / 256.0  # representable values
    valid = rng.random((5, 7)) > 0.3
    maps.write_disparity_png(tmp_path / "d.png", disp, valid)
    back, back_valid = maps.read_disparity_png(tmp_path / "d.png")
    np.testing.assert_array_equal(back_valid, valid)
    np.testing.assert_array_equal(back[valid], disp[valid])
    assert (back[~valid] == 0).all()
    raw = cv2.imread(str(tmp_path / "d.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and raw.ndim == 2
    # file -> read -> write reproduces the file exactly
    maps.write_disparity_png(tmp_path / "d2.png", back, back_valid)
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "d2.png"), cv2.IMREAD_UNCHANGED), raw)


def test_disparity_png_truncates_and_keeps_tiny_valid(tmp_path):
    maps.write_disparity_png(tmp_path / "d.png", np.array([[10.7 / 256, 1e-4, 0.0]]))
    raw = cv2.imread(str(tmp_path / "d.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(raw, [[10, 1, 0]])  # truncation; max(d*256, 1); 0 = invalid


def test_flow_png_round_trip_with_invalid(tmp_path):
    rng = np.random.default_rng(1)
    flow = (rng.integers(0, 65536, size=(2, 4, 6)) - 32768) / 64.0
    valid = rng.random((4, 6)) > 0.3
    maps.write_flow_png(tmp_path / "f.png", flow, valid)
    back, back_valid = maps.read_flow_png(tmp_path / "f.png")
    np.testing.assert_array_equal(back_valid, valid)
    np.testing.assert_array_equal(back[:, valid], flow[:, valid])
    assert (back[:, ~valid] == 0).all()
    raw = cv2.imread(str(tmp_path / "f.png"), cv2.IMREAD_UNCHANGED)
    assert (raw[~valid] == 0).all()  # invalid pixels are written as (0, 0, 0)
    maps.write_flow_png(tmp_path / "f2.png", back, back_valid)
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "f2.png"), cv2.IMREAD_UNCHANGED), raw)


def test_flow_png_channel_layout(tmp_path):
    flow = np.zeros((2, 1, 1))
    flow[0], flow[1] = 1.0, -2.0
    maps.write_flow_png(tmp_path / "f.png", flow)
    bgr = cv2.imread(str(tmp_path / "f.png"), cv2.IMREAD_UNCHANGED)[0, 0]
    # KITTI: R = u * 64 + 2^15, G = v * 64 + 2^15, B = valid; OpenCV returns B, G, R
    np.testing.assert_array_equal(bgr, [1, 32768 - 128, 32768 + 64])


def test_depth_to_disparity():
    # f b / z = 720 * 0.54 / 10
    assert maps.depth_to_disparity(np.array([10.0]), 720.0)[0] == pytest.approx(38.88)


def test_motion_to_scene_flow_forward_motion_and_residual():
    K = torch.tensor([[[100.0, 0.0, 2.0], [0.0, 100.0, 1.0], [0.0, 0.0, 1.0]]], dtype=torch.float64)
    depth = torch.full((1, 1, 3, 5), 10.0, dtype=torch.float64)
    T = torch.eye(4, dtype=torch.float64)[None]
    T[0, 2, 3] = -1.0  # the camera moves 1 m forward: X_{t+1} = X_t - (0, 0, 1)
    residual = torch.zeros(1, 3, 3, 5, dtype=torch.float64)
    residual[0, 0, 1, 4] = 1.0  # the object point at (u=4, v=1) moves 1 m to the right
    z1, flow = maps.motion_to_scene_flow(depth, T, K, residual)
    assert torch.allclose(z1, torch.full_like(z1, 9.0))
    # principal point (u=2, v=1) does not move; u=0: x = -0.2 m -> u' = 2 - 100 * 0.2 / 9
    assert flow[0, :, 1, 2].abs().max() < 1e-12
    assert flow[0, 0, 1, 0].item() == pytest.approx(-2.0 * (10 / 9 - 1))
    # u=4: x = 0.2 m + 1 m residual -> u' = 2 + 100 * 1.2 / 9
    assert flow[0, 0, 1, 4].item() == pytest.approx(2 + 120 / 9 - 4)

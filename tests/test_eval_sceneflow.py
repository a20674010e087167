"""D1 / D2 / Fl / SF outlier rates and the monocular conversion (dacsac_lite.eval.sceneflow) on hand-computed cases."""

import cv2
import numpy as np
import pytest
import torch

from dacsac_lite.data import sceneflow_maps as maps
from dacsac_lite.eval import sceneflow as sf


def test_outlier_rule():
    err = np.array([3.0, 3.5, 3.5, 10.0, 4.0])
    gt = np.array([10.0, 100.0, 50.0, 300.0, -40.0])
    # 3.0 is not > 3; 3.5 / 100 = 3.5 % <= 5 %; 3.5 / 50 = 7 %; 10 / 300 = 3.3 %; 4 / |-40| = 10 %
    np.testing.assert_array_equal(sf.is_outlier(err, gt), [False, False, True, False, True])


def test_interpolate_background_like_devkit():
    values = np.array([[[5.0, 0.0, 0.0, 3.0, 0.0], [0.0, 0.0, 0.0, 0.0, 0.0], [0.0, 4.0, 0.0, 0.0, 6.0]]])
    valid = np.array([[1, 0, 0, 1, 0], [0, 0, 0, 0, 0], [0, 1, 0, 0, 1]], dtype=bool)
    top = np.zeros((1, 1, 5))
    filled, ok = sf.interpolate_background(np.concatenate([top, values], 1), np.vstack([np.zeros((1, 5), bool), valid]))
    # gaps take the smaller neighbour, ends are extended; an empty row between valid rows stays empty,
    # the empty top row copies the first valid row.
    np.testing.assert_array_equal(filled[0, 1], [5, 3, 3, 3, 3])
    np.testing.assert_array_equal(filled[0, 3], [4, 4, 4, 4, 6])
    np.testing.assert_array_equal(filled[0, 0], [5, 3, 3, 3, 3])
    np.testing.assert_array_equal(ok.all(axis=1), [True, True, False, True])


def _hand_frames():
    """2x3 frame, obj_map column 2 = fg (see the numbers in the tests)."""
    obj_map = np.array([[0, 0, 1], [0, 0, 1]])
    full = np.ones((2, 3), dtype=bool)
    gt_valid0 = full.copy()
    gt_valid0[1, 0] = False
    gt = maps.SceneFlowFrame(
        disp0=np.full((2, 3), 40.0), disp0_valid=gt_valid0,
        disp1=np.full((2, 3), 20.0), disp1_valid=full,
        flow=np.stack([np.full((2, 3), 10.0), np.zeros((2, 3))]), flow_valid=full,
    )
    est_flow = gt.flow.copy()
    est_flow[1, 1, 0] = 4.0  # end-point error 4 > 3 and 40 % of |(10, 0)|
    est = maps.SceneFlowFrame(
        disp0=np.array([[40.0, 45.0, 45.0], [40.0, 40.0, 42.0]]), disp0_valid=full,  # errors 5 (12.5 %), 2
        disp1=np.array([[20.0, 20.0, 20.0], [20.0, 20.0, 30.0]]), disp1_valid=full,  # error 10 (50 %)
        flow=est_flow, flow_valid=full,
    )
    return gt, est, obj_map


def test_rates_hand_case():
    gt, est, obj_map = _hand_frames()
    r = sf.evaluate_scene_flow([(gt, est, obj_map)])
    # D1: valid bg (0,0),(0,1),(1,1): 1 outlier; fg (0,2),(1,2): 1 outlier; all 2 / 5
    assert r["d1"] == pytest.approx({"bg": 100 / 3, "fg": 50.0, "all": 40.0})
    # D2: only (1,2) (fg) is an outlier
    assert r["d2"] == pytest.approx({"bg": 0.0, "fg": 50.0, "all": 100 / 6})
    # Fl: only (1,0) (bg) is an outlier
    assert r["fl"] == pytest.approx({"bg": 25.0, "fg": 0.0, "all": 100 / 6})
    # SF: pixels with all three gt valid (not (1,0)); outliers (0,1), (0,2), (1,2)
    assert r["sf"] == pytest.approx({"bg": 100 / 3, "fg": 100.0, "all": 60.0})


def test_perfect_estimate_has_no_outlier():
    gt, _, obj_map = _hand_frames()
    r = sf.evaluate_scene_flow([(gt, gt, obj_map)])
    assert all(v == 0.0 for rates in r.values() for v in rates.values())


def test_counts_are_summed_over_images_not_averaged():
    gt, est, obj_map = _hand_frames()
    r = sf.evaluate_scene_flow([(gt, est, obj_map), (gt, gt, obj_map)])
    assert r["d1"]["all"] == pytest.approx(100 * 2 / 10)
    full = np.ones((2, 3), dtype=bool)
    gt_all = maps.SceneFlowFrame(gt.disp0, full, gt.disp1, full, gt.flow, full)
    r = sf.evaluate_scene_flow([(gt, est, obj_map), (gt_all, gt_all, obj_map)])
    assert r["d1"]["all"] == pytest.approx(100 * 2 / 11)  # the mean of the two rates would be 20 %


def test_invalid_estimates_are_interpolated():
    gt, est, obj_map = _hand_frames()
    est.disp0_valid = np.array([[True, False, True], [True, True, True]])
    # (0,1) is filled with min(40, 45) = 40: no longer an outlier
    assert sf.evaluate_scene_flow([(gt, est, obj_map)])["d1"]["all"] == pytest.approx(20.0)


def test_folders_match_in_memory(tmp_path):
    gt, est, obj_map = _hand_frames()
    name = "000000_10.png"
    maps.write_frame(tmp_path / "pred", name, est)
    g = tmp_path / "gt"
    maps.write_disparity_png(g / "disp_occ_0" / name, gt.disp0, gt.disp0_valid)
    maps.write_disparity_png(g / "disp_occ_1" / name, gt.disp1, gt.disp1_valid)
    maps.write_flow_png(g / "flow_occ" / name, gt.flow, gt.flow_valid)
    (g / "obj_map").mkdir()
    cv2.imwrite(str(g / "obj_map" / name), obj_map.astype(np.uint8))
    assert sf.evaluate_folders(tmp_path / "pred", g) == sf.evaluate_scene_flow([(gt, est, obj_map)])
    with pytest.raises(FileNotFoundError, match="disp_noc_0"):
        sf.evaluate_folders(tmp_path / "pred", g, kind="noc")


def _K():
    return torch.tensor([[[100.0, 0.0, 2.0], [0.0, 100.0, 1.0], [0.0, 0.0, 1.0]]], dtype=torch.float64)


def test_frame_from_motion_fixes_scale_by_median():
    depth = torch.full((1, 1, 3, 5), 10.0, dtype=torch.float64)  # the model's scale: 2x the truth
    T = torch.eye(4, dtype=torch.float64)[None]
    T[0, 2, 3] = -1.0
    gt_d0 = maps.depth_to_disparity(np.full((3, 5), 5.0), 100.0)
    frame, scale = sf.frame_from_motion(depth, T, _K(), None, gt_d0, np.ones((3, 5), bool))
    assert scale == pytest.approx(2.0)
    np.testing.assert_allclose(frame.disp0, gt_d0)
    np.testing.assert_allclose(frame.disp1, 100.0 * 0.54 / 9.0 * 2.0)  # moved depth 9 model units = 4.5 m

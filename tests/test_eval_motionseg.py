"""Object segmentation IoU with the box prior (dacsac_lite.eval.motionseg) on hand-made masks."""

import numpy as np
import pytest

from dacsac_lite.eval import motionseg as ms


def _two_objects():
    ids = np.zeros((6, 10), dtype=np.int64)
    ids[1:3, 1:4] = 1  # 6 pixels, tight box (1, 1, 4, 3)
    ids[2:5, 6:9] = 2  # 9 pixels, tight box (6, 2, 9, 5)
    return ids


def test_mask_iou_hand_case():
    pred = np.zeros((4, 4), bool)
    gt = np.zeros((4, 4), bool)
    pred[0:2, 0:2] = True  # 4 pixels
    gt[0:2, 1:4] = True  # 6 pixels, 2 shared
    assert ms.mask_iou(pred, gt) == pytest.approx(2 / 8)
    with pytest.raises(ValueError, match="empty"):
        ms.mask_iou(np.zeros((2, 2), bool), np.zeros((2, 2), bool))


def test_instance_boxes_are_tight_and_half_open():
    ids, boxes = ms.instance_boxes(_two_objects())
    np.testing.assert_array_equal(ids, [1, 2])
    np.testing.assert_array_equal(boxes, [[1, 1, 4, 3], [6, 2, 9, 5]])


def test_perfect_prediction_gives_full_iou():
    ids = _two_objects()
    np.testing.assert_array_equal(ms.object_ious(ids > 0, ids), [1.0, 1.0])
    assert ms.mean_iou([ids > 0], [ids]) == 1.0


def test_box_prior_ignores_predictions_outside_boxes():
    ids = _two_objects()
    pred = ids > 0
    pred[5, :] = True  # a false-positive strip outside both boxes
    np.testing.assert_array_equal(ms.object_ious(pred, ids), [1.0, 1.0])


def test_known_errors_inside_boxes():
    ids = _two_objects()
    pred = ids > 0
    pred[2, 1:4] = False  # object 1: 3 of 6 pixels found -> 3 / 6
    pred[2:5, 8] = False  # object 2: 6 of 9 pixels found -> 6 / 9
    ious = ms.object_ious(pred, ids)
    np.testing.assert_allclose(ious, [0.5, 6 / 9])
    assert ms.mean_iou([pred], [ids]) == pytest.approx((0.5 + 6 / 9) / 2)


def test_given_boxes_with_margin_and_cut():
    ids = _two_objects()
    pred = np.ones_like(ids, dtype=bool)  # everything predicted: the IoU is the mask's share of its box
    boxes = np.array([[0, 0, 5, 4], [6, 2, 8, 5]], dtype=np.float32)
    # object 1: box 5x4 = 20 pixels, mask 6 -> 6 / 20; object 2: box cuts column 8, 6 of 9 pixels inside -> 6 / 9
    np.testing.assert_allclose(ms.object_ious(pred, ids, boxes), [6 / 20, 6 / 9])
    with pytest.raises(ValueError, match="boxes for 2"):
        ms.object_ious(pred, ids, boxes[:1])


def test_bad_boxes_raise():
    with pytest.raises(ValueError, match="x1 < x2"):
        ms.box_mask(np.array([3, 0, 3, 2]), 4, 4)
    with pytest.raises(ValueError, match="no pixel"):
        ms.box_mask(np.array([10, 10, 12, 12]), 4, 4)


def test_read_vis_stack_and_png(tmp_path):
    stack = np.zeros((3, 4, 4), dtype=np.float32)
    stack[0] = 1.0  # a leading background channel
    stack[1, :2, :2] = 1.0
    stack[2, 1:3, 1:3] = 1.0  # overlaps channel 1 at (1, 1): the lower channel wins
    np.save(tmp_path / "m.npy", stack)
    ids = ms.read_instance_masks(tmp_path / "m.npy", skip_channels=1)
    expected = np.array([[1, 1, 0, 0], [1, 1, 2, 0], [0, 2, 2, 0], [0, 0, 0, 0]])
    np.testing.assert_array_equal(ids, expected)
    ms.write_mask_png(tmp_path / "m.png", ids)
    np.testing.assert_array_equal(ms.read_instance_masks(tmp_path / "m.png"), expected)
    big = np.zeros((2, 2), dtype=np.int64)
    big[0, 0] = 1000  # needs 16 bits
    ms.write_mask_png(tmp_path / "big.png", big)
    np.testing.assert_array_equal(ms.read_instance_masks(tmp_path / "big.png"), big)
    with pytest.raises(FileNotFoundError, match="nope.png"):
        ms.read_instance_masks(tmp_path / "nope.png")


def test_box_union_and_box_iou_by_hand():
    union = ms.box_union(np.array([[1, 0, 3, 2], [2, 1, 4, 3], [9, 9, 12, 12]]), 3, 5)  # the last box is outside
    want = np.zeros((3, 5), bool)
    want[0:2, 1:3] = want[1:3, 2:4] = True
    np.testing.assert_array_equal(union, want)
    # [0,0,2,2] and [1,1,3,3]: intersection 1, union 4 + 4 - 1
    np.testing.assert_allclose(ms.box_iou(np.array([[0, 0, 2, 2]]), np.array([[1, 1, 3, 3], [5, 5, 6, 6]])), [[1 / 7, 0]])


def test_moving_object_ious_count_moving_objects_that_have_a_box():
    ids = _two_objects()
    moving = ids == 2  # object 1 is parked
    pred = np.zeros_like(moving)
    pred[2:4, 6:9] = True  # 6 of object 2's 9 pixels
    boxes = np.array([[6, 2, 9, 5], [1, 1, 4, 3]], dtype=np.float32)
    np.testing.assert_allclose(ms.moving_object_ious(pred, ids, moving, boxes), [6 / 9])
    # a box that matches object 2 with IoU < MATCH_IOU is not a detection of it: nothing is counted
    np.testing.assert_array_equal(ms.moving_object_ious(pred, ids, moving, np.array([[0, 0, 10, 6]])), [])
    # the box alone: every pixel of the box [5, 1, 9, 5] (16 pixels, IoU with the tight box 9/16 >= 0.5)
    box = np.array([[5, 1, 9, 5]], dtype=np.float32)
    np.testing.assert_allclose(ms.moving_object_ious(ms.box_union(box, 6, 10), ids, moving, box), [9 / 16])


def test_matched_moving_objects_lists_each_moving_object_with_its_box():
    ids = _two_objects()
    boxes = np.array([[1, 1, 4, 3], [6, 2, 9, 5], [5, 1, 9, 5]], dtype=np.float32)  # object 2: IoU 1 and 9/16
    matched = ms.matched_moving_objects(ids, ids == 2, boxes)  # object 1 is parked: not listed
    assert [k for k, _ in matched] == [2]
    np.testing.assert_array_equal(matched[0][1], [6, 2, 9, 5])  # the box of largest IoU
    assert ms.matched_moving_objects(ids, ids > 0, np.zeros((0, 4))) == []
    assert [k for k, _ in ms.matched_moving_objects(ids, ids > 0, boxes)] == [1, 2]


def test_motion_errors_zero_field_true_field_and_hand_values():
    gt = np.zeros((3, 2, 2))
    gt[2] = [[1.0, 2.0], [0.0, 0.0]]  # moving pixels (0, 0) and (0, 1), along z
    mask = np.array([[True, True], [False, False]])
    zero = ms.MotionErrors()
    zero.add(np.zeros_like(gt), gt, mask)
    assert zero.summary()["epe_ratio"] == 1.0 and zero.summary()["epe"] == 1.5
    true = ms.MotionErrors()
    true.add(gt, gt, mask)
    assert true.summary()["epe"] == 0.0 and true.summary()["cosine"] == pytest.approx(1.0)
    pred = gt.copy()
    pred[0, 0, 0] = 1.0  # pixel (0,0): (1, 0, 1), error 1, cosine 1/sqrt(2)
    hand = ms.MotionErrors()
    hand.add(pred, gt, mask)
    s = hand.summary()
    assert s["epe"] == pytest.approx(0.5) and s["epe_ratio"] == pytest.approx(1 / 3)
    assert s["cosine"] == pytest.approx((1 / np.sqrt(2) + 1) / 2) and s["pixels"] == 2
    assert np.isnan(ms.MotionErrors().summary()["epe_ratio"])
    with pytest.raises(ValueError, match="NaN"):
        hand.add(np.full_like(gt, np.nan), gt, mask)

"""Tests of dacsac_lite.data.boxes: transforms against hand-computed boxes and against the masks they bound."""

import json

import pytest
import torch

from dacsac_lite.data.boxes import (
    add_random_margin,
    boxes_from_instance_mask,
    boxes_to_mask,
    clip_boxes,
    crop_boxes,
    flip_boxes,
    read_detections,
    scale_boxes,
)


def _mask() -> torch.Tensor:
    """A 10x16 id mask: object 3 on rows 1..4, columns 2..6; object 7 on rows 5..9, columns 10..15."""
    mask = torch.zeros(10, 16, dtype=torch.int64)
    mask[1:5, 2:7] = 3
    mask[5:10, 10:16] = 7
    return mask


def test_boxes_from_instance_mask_hand_values():
    boxes, ids = boxes_from_instance_mask(_mask())
    assert ids.tolist() == [3, 7]
    assert boxes.tolist() == [[2, 1, 7, 5], [10, 5, 16, 10]]  # half-open: x2 = last column + 1


def test_boxes_from_empty_mask():
    boxes, ids = boxes_from_instance_mask(torch.zeros(4, 5, dtype=torch.int32))
    assert boxes.shape == (0, 4) and ids.numel() == 0


def test_scale_hand_values():
    out = scale_boxes(torch.tensor([[10.0, 20.0, 30.0, 40.0]]), 0.5, 2.0)
    assert out.tolist() == [[5.0, 40.0, 15.0, 80.0]]


def test_boxes_follow_integer_upscaling_of_the_mask():
    """Upscaling a mask by 3 x 2 (each pixel repeated) gives exactly the scaled boxes."""
    mask = _mask()
    big = mask.repeat_interleave(2, dim=0).repeat_interleave(3, dim=1)
    expected, _ = boxes_from_instance_mask(big)
    boxes, _ = boxes_from_instance_mask(mask)
    assert torch.equal(scale_boxes(boxes, 3.0, 2.0), expected)


def test_flip_hand_values():
    # columns 2, 3, 4 of a 10-wide image go to columns 7, 6, 5: [2, 5) -> [5, 8)
    out = flip_boxes(torch.tensor([[2.0, 0.0, 5.0, 3.0]]), 10)
    assert out.tolist() == [[5.0, 0.0, 8.0, 3.0]]


def test_boxes_follow_flip_of_the_mask():
    mask = _mask()
    expected, _ = boxes_from_instance_mask(torch.flip(mask, dims=[1]))
    boxes, _ = boxes_from_instance_mask(mask)
    assert torch.equal(flip_boxes(boxes, mask.shape[1]), expected)


def test_crop_shifts_clips_and_drops():
    boxes = torch.tensor([[5.0, 5.0, 15.0, 15.0], [0.0, 0.0, 3.0, 3.0], [18.0, 2.0, 25.0, 9.0]])
    # crop [4, 14) x [4, 14): box 1 -> [1, 1, 11, 11] clipped to 10; box 2 ends left of the crop; box 3 right of it
    out = crop_boxes(boxes, 4, 4, 10, 10)
    assert out.tolist() == [[1.0, 1.0, 10.0, 10.0]]


def test_boxes_follow_crop_of_the_mask():
    mask = _mask()
    x0, y0, w, h = 4, 2, 9, 6  # cuts object 3 on the left, object 7 at the bottom-right
    expected, _ = boxes_from_instance_mask(mask[y0 : y0 + h, x0 : x0 + w])
    boxes, _ = boxes_from_instance_mask(mask)
    assert torch.equal(crop_boxes(boxes, x0, y0, w, h), expected)


def test_clip_hand_values():
    out = clip_boxes(torch.tensor([[-5.0, 3.0, 20.0, 12.0]]), 10, 8)
    assert out.tolist() == [[0.0, 3.0, 10.0, 8.0]]


def test_random_margin_within_ten_percent_and_random():
    g = torch.Generator().manual_seed(0)
    boxes = torch.tensor([[100.0, 100.0, 200.0, 150.0]]).repeat(2000, 1)  # w = 100, h = 50, far from the border
    out = add_random_margin(boxes, 0.1, 1000, 1000, g)
    size = torch.tensor([100.0, 50.0, 100.0, 50.0])
    fraction = (out - boxes).abs() / size  # per side, as a fraction of the box size
    assert ((out[:, :2] <= boxes[:, :2]) & (out[:, 2:] >= boxes[:, 2:])).all()  # margins widen
    assert fraction.max() <= 0.1 + 1e-6
    assert fraction.max() > 0.099 and fraction.min() < 0.001  # spans [0, 10 %]
    assert abs(fraction.mean().item() - 0.05) < 0.005  # uniform: mean 5 %
    assert not torch.equal(fraction[:, 0], fraction[:, 2])  # each side draws its own margin


def test_random_margin_stays_inside_the_image():
    g = torch.Generator().manual_seed(1)
    boxes = torch.tensor([[0.0, 0.0, 10.0, 10.0], [30.0, 15.0, 40.0, 20.0], [1.0, 1.0, 39.0, 19.0]])
    out = add_random_margin(boxes, 0.1, 40, 20, g)
    assert (out[:, 0::2] >= 0).all() and (out[:, 0::2] <= 40).all()
    assert (out[:, 1::2] >= 0).all() and (out[:, 1::2] <= 20).all()


def test_random_margin_seeded_and_zero():
    boxes = torch.tensor([[10.0, 10.0, 20.0, 30.0]])
    a = add_random_margin(boxes, 0.1, 100, 100, torch.Generator().manual_seed(5))
    b = add_random_margin(boxes, 0.1, 100, 100, torch.Generator().manual_seed(5))
    c = add_random_margin(boxes, 0.1, 100, 100, torch.Generator().manual_seed(6))
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert torch.equal(add_random_margin(boxes, 0.0, 100, 100), boxes)


@pytest.mark.parametrize(
    "boxes",
    [torch.zeros(3), torch.tensor([[1.0, 1.0, 1.0, 5.0]]), torch.tensor([[5.0, 1.0, 2.0, 5.0]]),
     torch.tensor([[0.0, float("nan"), 2.0, 5.0]]), torch.tensor([[0, 0, 2, 5]])],
)  # fmt: skip
def test_bad_boxes_rejected(boxes):
    with pytest.raises((ValueError, TypeError)):
        scale_boxes(boxes, 1.0, 1.0)


def test_bad_margin_rejected():
    with pytest.raises(ValueError, match="max_fraction"):
        add_random_margin(torch.tensor([[0.0, 0.0, 2.0, 2.0]]), 1.5, 10, 10)


def test_read_detections_json_and_txt(tmp_path):
    (tmp_path / "a.json").write_text(json.dumps([[1, 2, 5, 6, 0.9], [0, 0, 3, 3, 0.2], [2, 2, 4, 4]]))
    (tmp_path / "b.txt").write_text("1 2 5 6\n\n7 1 9 3 0.5\n")
    assert read_detections(tmp_path / "a.json", min_score=0.5).tolist() == [[1, 2, 5, 6], [2, 2, 4, 4]]
    assert read_detections(tmp_path / "b.txt").tolist() == [[1, 2, 5, 6], [7, 1, 9, 3]]
    (tmp_path / "empty.json").write_text("[]")
    assert read_detections(tmp_path / "empty.json").shape == (0, 4)


@pytest.mark.parametrize(
    "name, text", [("bad.json", "[[1, 2, 3]]"), ("bad.txt", "1 2 x 4"), ("inv.txt", "5 5 1 1"), ("bad.json", "{")]
)
def test_malformed_detections_name_the_file(tmp_path, name, text):
    (tmp_path / name).write_text(text)
    with pytest.raises(ValueError, match=name):
        read_detections(tmp_path / name)


def test_missing_detections_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothere.json"):
        read_detections(tmp_path / "nothere.json")


def test_boxes_to_mask_is_half_open_per_image():
    mask = boxes_to_mask([torch.tensor([[1.0, 0.0, 3.0, 2.0], [2.5, 1.5, 4.0, 3.0]]), torch.zeros(0, 4)], 3, 4)
    want = torch.zeros(2, 1, 3, 4, dtype=torch.bool)
    want[0, 0, 0:2, 1:3] = True  # columns 1, 2 and rows 0, 1
    want[0, 0, 2, 3] = True  # the second box holds only pixel (u, v) = (3, 2): 2.5 <= u < 4, 1.5 <= v < 3
    assert torch.equal(mask, want)

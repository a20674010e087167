"""Tests of dacsac_lite.data.frame: the frame transforms every reader shares, splatting and the splits."""

import numpy as np
import pytest
import torch

from dacsac_lite.data import format as fmt
from dacsac_lite.data.frame import (
    Frame,
    crop_frame,
    crop_intrinsics,
    resize_frame,
    scale_intrinsics,
    splat_nearest,
    write_splits,
)

K = np.array([[100.0, 0.0, 40.0], [0.0, 90.0, 30.0], [0.0, 0.0, 1.0]])


def test_intrinsics_rules():
    np.testing.assert_array_equal(scale_intrinsics(K, 0.5, 2.0), [[50, 0, 20], [0, 180, 60], [0, 0, 1]])
    np.testing.assert_array_equal(crop_intrinsics(K, 10, 5), [[100, 0, 30], [0, 90, 25], [0, 0, 1]])


def test_resize_and_crop_frame():
    instance = np.zeros((8, 16), np.int32)
    instance[2:6, 4:8] = 5
    frame = Frame(np.full((8, 16, 3), 0.25, np.float32), K, torch.tensor([[4.0, 2.0, 8.0, 6.0]]), instance)
    small = resize_frame(frame, 8, 4)
    assert small.image.shape == (4, 8, 3) and np.allclose(small.image, 0.25)
    np.testing.assert_array_equal(small.K, [[50, 0, 20], [0, 45, 15], [0, 0, 1]])
    assert small.boxes.tolist() == [[2, 1, 4, 3]]
    assert small.instance.dtype == np.int32 and (small.instance == 5).sum() == 4  # nearest: ids stay ids
    cropped = crop_frame(frame, 6, 1, 10, 6)
    assert cropped.image.shape == (6, 10, 3) and cropped.instance.shape == (6, 10)
    np.testing.assert_array_equal(cropped.K, [[100, 0, 34], [0, 90, 29], [0, 0, 1]])
    assert cropped.boxes.tolist() == [[0, 1, 2, 5]]
    with pytest.raises(ValueError, match="outside"):
        crop_frame(frame, 10, 0, 10, 8)


def test_splat_nearest_hand_values():
    cols = np.array([1, 1, 2, -1, 3, 0])
    rows = np.array([0, 0, 1, 0, 9, 1])
    depth = np.array([5.0, 3.0, 2.0, 1.0, 1.0, -4.0])  # two hits on (0, 1): 3 wins; off-image and negative dropped
    expected = np.zeros((2, 3), np.float32)
    expected[0, 1], expected[1, 2] = 3.0, 2.0
    np.testing.assert_array_equal(splat_nearest(cols, rows, depth, 2, 3), expected)


def test_write_splits(tmp_path):
    names = [f"s{i}" for i in range(10)]
    train, val = write_splits(tmp_path, names, 0.2, seed=3)
    assert len(val) == 2 and sorted(train + val) == names
    assert write_splits(tmp_path, names, 0.2, seed=3) == (train, val)  # seeded
    assert fmt.read_split(tmp_path, "val") == val
    assert len(write_splits(tmp_path, names[:2], 0.1, seed=0)[1]) == 1  # at least one of two
    assert write_splits(tmp_path, names, 1.0, seed=0) == ([], names)
    assert not (tmp_path / "train.txt").exists()  # an empty split gets no file
    with pytest.raises(ValueError, match="val_fraction"):
        write_splits(tmp_path, names, 1.5, seed=0)

"""Tests of dacsac_lite.data.prepare: the shared frame transforms, the splits, and the `prepare` command on the
fixtures of test_kitti / test_cityscapes / test_waymo, loaded back through SequenceFolder."""

import argparse

import numpy as np
import pytest
import torch
from test_cityscapes import write_cityscapes
from test_kitti import DATE, write_kitti_raw, write_kitti_sceneflow

from dacsac_lite.data import format as fmt
from dacsac_lite.data import prepare
from dacsac_lite.data.folders import SequenceFolder, collate_snippets
from dacsac_lite.data.prepare import Frame, crop_frame, crop_intrinsics, resize_frame, scale_intrinsics, splat_nearest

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
    train, val = prepare.write_splits(tmp_path, names, 0.2, seed=3)
    assert len(val) == 2 and sorted(train + val) == names
    assert prepare.write_splits(tmp_path, names, 0.2, seed=3) == (train, val)  # seeded
    assert fmt.read_split(tmp_path, "val") == val
    assert len(prepare.write_splits(tmp_path, names[:2], 0.1, seed=0)[1]) == 1  # at least one of two
    assert prepare.write_splits(tmp_path, names, 1.0, seed=0) == ([], names)
    assert not (tmp_path / "train.txt").exists()  # an empty split gets no file
    with pytest.raises(ValueError, match="val_fraction"):
        prepare.write_splits(tmp_path, names, 1.5, seed=0)


def _cli(argv):
    parser = argparse.ArgumentParser()
    prepare.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


def test_cli_defaults_are_the_paper_sizes():
    parser = argparse.ArgumentParser()
    prepare.register(parser.add_subparsers(dest="command", required=True))
    for dataset, size in (("kitti", (832, 256)), ("cityscapes", (832, 256)), ("waymo", (480, 320))):
        flag = "--raw" if dataset == "kitti" else "--root"
        args = parser.parse_args(["prepare", dataset, flag, "x", "--out", "y"])
        assert (args.width, args.height) == size


def test_cli_prepare_kitti_then_snippets_batch(tmp_path):
    raw = write_kitti_raw(tmp_path / "raw", drives=(1, 2, 3), frames=4)
    out = tmp_path / "out"
    scenes = tmp_path / "test_scenes.txt"
    scenes.write_text(f"{DATE}_drive_0003\n")
    assert _cli(["prepare", "kitti", "--raw", str(raw), "--out", str(out), "--width", "12", "--height", "5",
                 "--test-scenes", str(scenes), "--val-fraction", "0.5", "--no-progress"]) == 0  # fmt: skip
    train, val = fmt.read_split(out, "train"), fmt.read_split(out, "val")
    assert len(train) == 1 and len(val) == 1 and not (out / f"{DATE}_drive_0003_sync_02").exists()
    ds = SequenceFolder(out, split="train", sequence_length=3, augment=True, box_margin=0.1)
    batch = collate_snippets([ds[0], ds[1]])
    assert batch["images"].shape == (2, 3, 3, 5, 12) and batch["gt_depth"].shape == (2, 3, 1, 5, 12)
    assert batch["K"].shape == (2, 3, 3)


def test_cli_prepare_cityscapes_and_sceneflow(tmp_path):
    root = write_cityscapes(tmp_path / "cs")
    assert _cli(["prepare", "cityscapes", "--root", str(root), "--out", str(tmp_path / "cs_out"), "--width", "16",
                 "--height", "5", "--no-progress"]) == 0  # fmt: skip
    ds = SequenceFolder(tmp_path / "cs_out", split=None, sequence_length=3)
    assert len(ds) == 2 and len(ds[0]["boxes"][1]) == 1  # the gtFine frame (the middle one) has the car
    write_kitti_sceneflow(tmp_path / "sf", tmp_path / "calib")
    sf = ["--root", str(tmp_path / "sf"), "--calib", str(tmp_path / "calib"), "--out", str(tmp_path / "sf_out")]
    assert _cli(["prepare", "kitti-sceneflow", *sf, "--width", "12", "--height", "5", "--no-progress"]) == 0
    ds = SequenceFolder(tmp_path / "sf_out", split="val", sequence_length=2)
    assert len(ds) == 2 and ds[0]["images"].shape == (2, 3, 5, 12)


def test_cli_prepare_waymo(tmp_path):
    pytest.importorskip("pyarrow")
    from test_waymo import write_waymo

    root = write_waymo(tmp_path / "wod")
    assert _cli(["prepare", "waymo", "--root", str(root), "--out", str(tmp_path / "out"), "--width", "24",
                 "--height", "16", "--no-progress"]) == 0  # fmt: skip
    ds = SequenceFolder(tmp_path / "out", split="train", sequence_length=3)
    assert ds[0]["images"].shape == (3, 3, 16, 24) and len(ds[0]["boxes"][0]) == 1



def test_prepare_never_clobbers_and_leaves_nothing_half_written(tmp_path):
    """Finding 2 of issue 18: `prepare` into a non-empty folder used to overwrite frames, rewrite train.txt and
    delete the user's val.txt; a truncated PNG left a half-written sequence in `--out`."""
    from dacsac_lite.outputs import UsageError

    raw = write_kitti_raw(tmp_path / "raw", drives=(1, 2), frames=3)
    argv = ["prepare", "kitti", "--raw", str(raw), "--width", "12", "--height", "5", "--no-progress"]
    out = tmp_path / "mine"
    out.mkdir()
    (out / "val.txt").write_text("my_sequence\n")
    with pytest.raises(UsageError, match="not empty.*--overwrite"):
        _cli([*argv, "--out", str(out)])
    assert [p.name for p in out.iterdir()] == ["val.txt"] and (out / "val.txt").read_text() == "my_sequence\n"
    with pytest.raises(UsageError, match="inside the output folder"):
        _cli([*argv, "--out", str(tmp_path), "--overwrite"])  # replacing it would delete the raw data

    png = raw / DATE / f"{DATE}_drive_0002_sync" / "image_02" / "data" / "0000000002.png"
    intact = png.read_bytes()
    png.write_bytes(intact[: len(intact) // 2])  # the last frame read
    with pytest.raises(ValueError, match="not a readable image"):
        _cli([*argv, "--out", str(tmp_path / "new")])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine", "raw"]  # no `new`, no staging folder left

    png.write_bytes(intact)
    assert _cli([*argv, "--out", str(out), "--overwrite"]) == 0  # --overwrite replaces it, once complete
    assert sorted(p.name for p in out.iterdir()) == [f"{DATE}_drive_0001_sync_02", f"{DATE}_drive_0002_sync_02",
                                                     "train.txt", "val.txt"]  # fmt: skip
    assert fmt.read_split(out, "val") != ["my_sequence"]

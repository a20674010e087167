"""Tests of dacsac_lite.data.prepare: the `prepare` command on the fixtures of test_kitti / test_cityscapes /
test_waymo, loaded back through SequenceFolder."""

import argparse

import pytest
from test_cityscapes import write_cityscapes
from test_kitti import DATE, write_kitti_raw, write_kitti_sceneflow

from dacsac_lite.data import format as fmt
from dacsac_lite.data import prepare
from dacsac_lite.data.folders import SequenceFolder, collate_snippets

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

"""Tests of dacsac_lite.data.cityscapes on tiny files written here in the Cityscapes layout."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from dacsac_lite.data import cityscapes, fixtures
from dacsac_lite.data import format as fmt
from dacsac_lite.data.folders import SequenceFolder

CAMERA = {
    "baseline": 0.209313,
    "extrinsic": {"baseline": 0.209313, "pitch": 0.038, "roll": 0.0, "x": 1.7, "y": 0.1, "yaw": -0.0195, "z": 1.18},
    "intrinsic": {"fx": 40.0, "fy": 44.0, "u0": 16.0, "v0": 8.0},
}


def write_cityscapes(root: Path, split: str = "train", snippets=(("aachen", 0), ("bochum", 3)), frames: int = 3,
                     width: int = 32, height: int = 20, annotated: int = 1) -> Path:  # fmt: skip
    """`leftImg8bit_sequence` snippets of `frames` frames (grey 100, the bottom quarter white 255 like a
    bonnet), a camera file and gtFine instance ids for the `annotated`-th frame of each: a car (26001) on rows
    2..9, columns 4..11, a person (24000) on the bottom rows (inside the ego-car crop), road (7) and ego
    vehicle (1) without instances."""
    for city, seq in snippets:
        first = 1000 * seq
        for f in range(first, first + frames):
            stem = f"{city}_{seq:06d}_{f:06d}"
            path = Path(root) / "leftImg8bit_sequence" / split / city / f"{stem}_leftImg8bit.png"
            path.parent.mkdir(parents=True, exist_ok=True)
            image = np.full((height, width, 3), 100, np.uint8)
            image[height - height // 4 :] = 255
            cv2.imwrite(str(path), image)
        stem = f"{city}_{seq:06d}_{first + annotated:06d}"
        camera = Path(root) / "camera" / split / city / f"{stem}_camera.json"
        camera.parent.mkdir(parents=True, exist_ok=True)
        camera.write_text(json.dumps(CAMERA))
        ids = np.full((height, width), 7, np.uint16)
        ids[2:10, 4:12] = 26001
        ids[height - 3 :, 20:24] = 24000
        ids[height - 1, :3] = 1
        gt = Path(root) / "gtFine" / split / city / f"{stem}_gtFine_instanceIds.png"
        gt.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(gt), ids)
    return Path(root)


def test_read_camera(tmp_path):
    path = tmp_path / "c_camera.json"
    path.write_text(json.dumps(CAMERA))
    K, extrinsic = cityscapes.read_camera(path)
    np.testing.assert_array_equal(K, [[40, 0, 16], [0, 44, 8], [0, 0, 1]])
    assert extrinsic["pitch"] == 0.038 and extrinsic["z"] == 1.18


@pytest.mark.parametrize("text", ["{", json.dumps({"extrinsic": {}}), json.dumps({**CAMERA, "intrinsic": {"fx": 1}})])
def test_malformed_camera_named(tmp_path, text):
    path = tmp_path / "bad_camera.json"
    path.write_text(text)
    with pytest.raises(ValueError, match="bad_camera.json"):
        cityscapes.read_camera(path)


def test_missing_files_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothere_camera.json"):
        cityscapes.read_camera(tmp_path / "nothere_camera.json")
    with pytest.raises(FileNotFoundError, match="leftImg8bit_sequence"):
        cityscapes.list_snippets(tmp_path)
    root = write_cityscapes(tmp_path / "cs")
    (root / "camera" / "train" / "aachen" / "aachen_000000_000001_camera.json").unlink()
    with pytest.raises(FileNotFoundError, match="aachen_000000_\\*_camera.json"):
        cityscapes.prepare_cityscapes(root, tmp_path / "out", progress=False)


def test_list_snippets(tmp_path):
    root = write_cityscapes(tmp_path)
    snippets = cityscapes.list_snippets(root)
    assert [(s.name, s.frames) for s in snippets] == [
        ("aachen_000000", (0, 1, 2)),
        ("bochum_000003", (3000, 3001, 3002)),
    ]
    bad = root / "leftImg8bit_sequence" / "train" / "aachen" / "aachen_x_leftImg8bit.png"
    bad.write_bytes(b"")
    with pytest.raises(ValueError, match="aachen_x_leftImg8bit.png"):
        cityscapes.list_snippets(root)


def test_instance_ids_keep_only_instances(tmp_path):
    root = write_cityscapes(tmp_path)
    ids = cityscapes.read_instance_ids(root / "gtFine/train/aachen/aachen_000000_000001_gtFine_instanceIds.png")
    assert set(np.unique(ids)) == {0, 24000, 26001}


def test_prepare_crop_resize_and_boxes(tmp_path):
    root = write_cityscapes(tmp_path / "cs")
    # 32x20 -> top 15 rows (SfMLearner's bottom crop keeps 75 %) -> 16x5: sx = 1/2, sy = 1/3
    summary = cityscapes.prepare_cityscapes(root, tmp_path / "out", width=16, height=5, progress=False)
    assert summary["sequences"] == 2 and summary["frames"] == 6 and summary["frames_with_gtFine"] == 2
    seq = tmp_path / "out" / "aachen_000000"
    np.testing.assert_allclose(fmt.read_intrinsics(seq), [[20, 0, 8], [0, 44 / 3, 8 / 3], [0, 0, 1]], rtol=1e-6)
    image = fmt.read_image(seq / "000002.png")
    assert image.shape == (5, 16, 3) and np.allclose(image, 100 / 255)  # nothing of the white bonnet is left
    # the car [4, 2, 12, 10] scaled; the person (bottom rows) is cropped away with the ego car
    np.testing.assert_allclose(fmt.read_boxes(seq, 1), [[2, 2 / 3, 6, 10 / 3]], atol=1e-3)
    assert not (seq / "boxes" / "000000.json").exists()  # no gtFine, no detections: no box source
    assert fmt.read_gt(seq, 1)["instance"].shape == (5, 16)
    assert sorted(fmt.read_split(tmp_path / "out", "train") + fmt.read_split(tmp_path / "out", "val")) == [
        "aachen_000000", "bochum_000003"]  # fmt: skip
    ds = SequenceFolder(tmp_path / "out", split=None, sequence_length=3)
    assert len(ds) == 2 and ds[0]["images"].shape == (3, 3, 5, 16)


def test_prepare_detections_where_no_gtFine(tmp_path):
    root = write_cityscapes(tmp_path / "cs", snippets=(("aachen", 0),))
    det = tmp_path / "det" / "train" / "aachen"
    det.mkdir(parents=True)
    (det / "aachen_000000_000000_leftImg8bit.json").write_text(json.dumps([[0, 0, 8, 6, 0.9]]))
    (det / "aachen_000000_000002_leftImg8bit.txt").write_text("")
    cityscapes.prepare_cityscapes(root, tmp_path / "out", width=16, height=5, detections=tmp_path / "det",
                                  progress=False)  # fmt: skip
    seq = tmp_path / "out" / "aachen_000000"
    np.testing.assert_allclose(fmt.read_boxes(seq, 0), [[0, 0, 4, 2]])
    assert fmt.read_boxes(seq, 2).shape == (0, 4) and (seq / "boxes" / "000002.json").exists()
    np.testing.assert_allclose(fmt.read_boxes(seq, 1), [[2, 2 / 3, 6, 10 / 3]], atol=1e-3)  # gtFine wins
    (det / "aachen_000000_000002_leftImg8bit.txt").unlink()
    with pytest.raises(FileNotFoundError, match="aachen_000000_000002_leftImg8bit.json"):
        cityscapes.prepare_cityscapes(root, tmp_path / "o2", width=16, height=5, detections=tmp_path / "det",
                                      progress=False)  # fmt: skip


def test_cityscapes_disparity_to_depth_hand_values(tmp_path):
    png, camera = tmp_path / "d.png", tmp_path / "c.json"
    cv2.imwrite(str(png), np.array([[0, 1, 257, 513]], np.uint16))  # none, d = 0 (none), d = 1, d = 2
    camera.write_text(json.dumps(fixtures.cityscapes_camera(np.array([[100.0, 0, 2], [0, 100, 1], [0, 0, 1]]))))
    depth = cityscapes.read_cityscapes_depth(png, camera)
    b = fixtures.CITYSCAPES_BASELINE
    np.testing.assert_allclose(depth, [[0.0, 0.0, 100 * b, 50 * b]], rtol=1e-6)


def test_root_prepare_and_depth_test_frames(tmp_path):
    root = fixtures.write_cityscapes(tmp_path / "cs", train_snippets=1, test_snippets=2, frames=3, height=24, width=64)
    summary = cityscapes.prepare_cityscapes_root(root, tmp_path / "out", width=32, height=12, progress=False)
    assert summary["train"]["sequences"] == 1 and summary["train"]["val"] == 0  # no validation split
    assert len(fmt.read_boxes(tmp_path / "out" / "prepared" / "aachen_000000", 0))  # boxes from detections/
    frames, depths = cityscapes.depth_test_frames(root)
    assert len(frames) == len(depths) == 2  # the annotated frame of each test snippet
    camera = root / "camera/test/berlin/berlin_000000_000001_camera.json"
    np.testing.assert_array_equal(frames[0].K, cityscapes.read_camera(camera)[0])  # a crop at the top-left corner
    assert frames[0].image.shape == (24, 64, 3) and depths[0].shape == (32, 64)  # top 75 %; depth at full size
    with pytest.raises(FileNotFoundError, match="disparity"):
        cityscapes.depth_test_frames(root, "val")

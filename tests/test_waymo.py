"""Tests of dacsac_lite.data.waymo on tiny parquet files written here with the Waymo Open Dataset v2 columns."""

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")

from dacsac_lite.data import format as fmt  # noqa: E402
from dacsac_lite.data import waymo  # noqa: E402
from dacsac_lite.data.folders import SequenceFolder  # noqa: E402

SEGMENT = "10023947602400723454_1120_000_1140_000"
FRONT_EXTRINSIC = [1, 0, 0, 1.5, 0, 1, 0, 0, 0, 0, 1, 2.0, 0, 0, 0, 1]  # camera at (1.5, 0, 2), vehicle axes
IDENTITY = [1.0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]
RANGE_SHAPE = (2, 8, 4)  # rows (beams), columns (azimuths), channels (range, intensity, elongation, no-label zone)


def _jpeg(width: int, height: int, seed: int) -> bytes:
    image = np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)
    return cv2.imencode(".jpg", image)[1].tobytes()


def _range_image() -> np.ndarray:
    """One return at row 1, column 3 (10 m) and one at column 7 (behind the camera)."""
    ri = np.zeros(RANGE_SHAPE, np.float32)
    ri[1, 3, 0] = 10.0
    ri[0, 7, 0] = 10.0
    return ri


def write_waymo(root: Path, frames: int = 3, width: int = 48, height: int = 32, lidar: bool = True,
                range_shape=RANGE_SHAPE, segment: str = SEGMENT) -> Path:  # fmt: skip
    """Components camera_image, camera_calibration, camera_box (+ lidar, lidar_calibration) of one segment.

    Front camera f 40, principal point (25, 16.4); a side camera (name 2) whose rows must be ignored. The vehicle
    moves 1 m forward per frame. Boxes per frame: a vehicle centred (20, 10) of size 8 x 6 and a sign (type 3).
    LiDAR: `_range_image()` for the default shape, random ranges (2-75 m) for any other.
    """
    root = Path(root)
    stamps = [1_000_000 + 100_000 * i for i in range(frames)]
    poses = [[1.0, 0, 0, float(i), 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1] for i in range(frames)]
    tables = {
        "camera_image": {
            "key.segment_context_name": [segment] * 2 * frames,
            "key.frame_timestamp_micros": stamps[::-1] + stamps,  # stored out of time order
            "key.camera_name": [1] * frames + [2] * frames,
            "[CameraImageComponent].image": [_jpeg(width, height, i) for i in range(frames)]
            + [_jpeg(8, 8, i) for i in range(frames)],
            "[CameraImageComponent].pose.transform": poses[::-1] + poses,
        },
        "camera_calibration": {
            "key.segment_context_name": [segment] * 2,
            "key.camera_name": [2, 1],
            "[CameraCalibrationComponent].intrinsic.f_u": [1.0, 40.0],
            "[CameraCalibrationComponent].intrinsic.f_v": [1.0, 40.0],
            "[CameraCalibrationComponent].intrinsic.c_u": [1.0, 25.0],
            "[CameraCalibrationComponent].intrinsic.c_v": [1.0, 16.4],
            "[CameraCalibrationComponent].extrinsic.transform": [IDENTITY, FRONT_EXTRINSIC],
            "[CameraCalibrationComponent].width": [8, width],
            "[CameraCalibrationComponent].height": [8, height],
        },
        "camera_box": {
            "key.segment_context_name": [segment] * 2 * frames,
            "key.frame_timestamp_micros": [t for t in stamps for _ in range(2)],
            "key.camera_name": [1] * 2 * frames,
            "key.camera_object_id": [f"obj{k}" for k in range(2 * frames)],
            "[CameraBoxComponent].box.center.x": [20.0, 40.0] * frames,
            "[CameraBoxComponent].box.center.y": [10.0, 5.0] * frames,
            "[CameraBoxComponent].box.size.x": [8.0, 4.0] * frames,
            "[CameraBoxComponent].box.size.y": [6.0, 4.0] * frames,
            "[CameraBoxComponent].type": [1, 3] * frames,
        },
    }
    if lidar:
        rng = np.random.default_rng(0)
        ri = _range_image() if range_shape == RANGE_SHAPE else rng.uniform(2, 75, range_shape).astype(np.float32)
        tables["lidar"] = {
            "key.segment_context_name": [segment] * frames,
            "key.frame_timestamp_micros": stamps,
            "key.laser_name": [1] * frames,
            "[LiDARComponent].range_image_return1.values": [ri.ravel().tolist()] * frames,
            "[LiDARComponent].range_image_return1.shape": [list(range_shape)] * frames,
        }
        tables["lidar_calibration"] = {
            "key.segment_context_name": [segment],
            "key.laser_name": [1],
            "[LiDARCalibrationComponent].extrinsic.transform": [IDENTITY],
            "[LiDARCalibrationComponent].beam_inclination.min": [-0.1],
            "[LiDARCalibrationComponent].beam_inclination.max": [0.1],
            "[LiDARCalibrationComponent].beam_inclination.values": pa.array([None], type=pa.list_(pa.float64())),
        }
    for component, columns in tables.items():
        (root / component).mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.table(columns), root / component / f"{segment}.parquet")
    return root


def test_range_image_to_points_hand_values():
    # inclinations low to high: -0.1 + (i + 0.5) / 2 * 0.2 = (-0.05, 0.05); row 0 is the highest beam
    inc = waymo.beam_inclinations(None, -0.1, 0.1, 2)
    np.testing.assert_allclose(inc, [-0.05, 0.05])
    points = waymo.range_image_to_points(_range_image(), np.eye(4), inc)
    # column 3 of 8: azimuth ((8 - 3 - 0.5) / 8 * 2 - 1) pi = pi / 8; column 7: -7 pi / 8 (behind)
    a, b = math.pi / 8, -0.05
    expected_1 = [10 * math.cos(a) * math.cos(b), 10 * math.sin(a) * math.cos(b), 10 * math.sin(b)]
    a, b = -7 * math.pi / 8, 0.05
    expected_0 = [10 * math.cos(a) * math.cos(b), 10 * math.sin(a) * math.cos(b), 10 * math.sin(b)]
    np.testing.assert_allclose(points, [expected_0, expected_1], atol=1e-6)


def test_prepare_waymo_front_camera(tmp_path):
    root = write_waymo(tmp_path / "wod")
    summary = waymo.prepare_waymo(root, tmp_path / "out", width=24, height=16, progress=False)
    assert summary == {"sequences": 1, "frames": 3, "frames_with_depth": 3, "train": 1, "val": 0}
    seq = tmp_path / "out" / SEGMENT
    assert fmt.list_frames(seq) == [0, 1, 2] and fmt.read_image(seq / "000000.png").shape == (16, 24, 3)
    np.testing.assert_allclose(fmt.read_intrinsics(seq), [[20, 0, 12.5], [0, 20, 8.2], [0, 0, 1]])
    # the vehicle box [16, 7, 24, 13] halved; the sign is left out
    assert fmt.read_boxes(seq, 1).tolist() == [[8.0, 3.5, 12.0, 6.5]]
    # frames in time order: camera-to-world = vehicle pose @ extrinsic @ (OpenCV -> Waymo axes)
    poses = fmt.read_poses(seq)
    np.testing.assert_allclose(poses[:, :3, 3], [[1.5, 0, 2], [2.5, 0, 2], [3.5, 0, 2]])
    np.testing.assert_allclose(poses[0, :3, :3], [[0, 0, 1], [-1, 0, 0], [0, -1, 0]])  # z forward, x right, y down
    # the return at azimuth pi/8, inclination -0.05, 10 m: vehicle point p, OpenCV camera X = (-p_y, 2 - p_z, p_x - 1.5)
    a, b = math.pi / 8, -0.05
    p = 10 * np.array([math.cos(a) * math.cos(b), math.sin(a) * math.cos(b), math.sin(b)])
    X = np.array([-p[1], -(p[2] - 2.0), p[0] - 1.5])
    u, v = 20 * X[0] / X[2] + 12.5, 20 * X[1] / X[2] + 8.2  # 2.61, 14.67 -> column 2, row 14 (pixel = floor)
    depth = fmt.read_gt(seq, 2)["depth"]
    assert (depth > 0).sum() == 1 and depth[14, 2] == pytest.approx(X[2], rel=1e-6)
    assert (math.floor(u), math.floor(v)) == (2, 14)
    ds = SequenceFolder(tmp_path / "out", split="train", sequence_length=3)
    item = ds[0]
    assert item["gt_pose"].shape == (3, 4, 4) and item["gt_depth"].shape == (3, 1, 16, 24)


def test_prepare_waymo_without_lidar_and_boxes(tmp_path):
    """The test split has no labels: no camera_box means no box files; no lidar means no depth."""
    root = write_waymo(tmp_path / "wod", frames=2, lidar=False)
    (root / "camera_box" / f"{SEGMENT}.parquet").unlink()
    summary = waymo.prepare_waymo(root, tmp_path / "out", width=24, height=16, progress=False)
    seq = tmp_path / "out" / SEGMENT
    assert summary["frames_with_depth"] == 0 and not (seq / "gt" / "000000.npz").exists()
    assert not (seq / "boxes").exists() and fmt.list_frames(seq) == [0, 1]


def test_missing_and_malformed_components_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="camera_image"):
        waymo.list_segments(tmp_path)
    root = write_waymo(tmp_path / "wod", frames=1)
    (root / "lidar_calibration" / f"{SEGMENT}.parquet").unlink()
    with pytest.raises(FileNotFoundError, match=f"lidar_calibration/{SEGMENT}.parquet"):
        waymo.prepare_waymo(root, tmp_path / "out", progress=False)
    (root / "camera_calibration" / f"{SEGMENT}.parquet").write_bytes(b"not parquet")
    with pytest.raises(ValueError, match=f"camera_calibration/{SEGMENT}.parquet"):
        waymo.read_front_calibration(root, SEGMENT)
    pq.write_table(pa.table({"key.camera_name": [1]}), root / "camera_calibration" / f"{SEGMENT}.parquet")
    with pytest.raises(ValueError, match=f"camera_calibration/{SEGMENT}.parquet"):  # the columns are missing
        waymo.read_front_calibration(root, SEGMENT)


def test_malformed_range_image_named(tmp_path):
    root = write_waymo(tmp_path / "wod", frames=1, range_shape=(3, 8, 4))  # 3 rows, values for 3 x 8 x 4
    table = pq.read_table(root / "lidar" / f"{SEGMENT}.parquet")
    table = table.set_column(4, "[LiDARComponent].range_image_return1.shape", pa.array([[2, 9, 4]]))
    pq.write_table(table, root / "lidar" / f"{SEGMENT}.parquet")
    with pytest.raises(ValueError, match=f"lidar/{SEGMENT}.parquet"):
        waymo.prepare_waymo(root, tmp_path / "out", progress=False)


def test_bad_jpeg_named():
    with pytest.raises(ValueError, match="timestamp 7"):
        waymo.decode_jpeg(b"\x00\x01", "timestamp 7")


def test_prepare_waymo_root(tmp_path):
    from dacsac_lite.data import fixtures

    root = fixtures.write_waymo(tmp_path / "wod", training=2, validation=1, frames=2, height=32, width=48)
    summary = waymo.prepare_waymo_root(root, tmp_path / "out", width=24, height=16, progress=False)
    assert summary["training"]["sequences"] == 2 and summary["validation"]["val"] == 1
    assert fmt.read_split(tmp_path / "out" / "validation", "val") == ["validation_segment_0000"]
    assert not (tmp_path / "out" / "validation" / "train.txt").exists()  # all of validation/ is evaluation data
    assert fmt.read_image(tmp_path / "out" / "prepared" / "training_segment_0001" / "000000.png").shape == (16, 24, 3)

"""Tests of dacsac_lite.data.kitti on tiny files written here in the KITTI layouts, and on the real KITTI raw
frames of `../shared/real/kitti_raw_mini/` and split lists of `../shared/splits/kitti/` when they exist."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from dacsac_lite.data import format as fmt
from dacsac_lite.data import kitti
from dacsac_lite.data.folders import SequenceFolder
from dacsac_lite.data.sceneflow_maps import write_disparity_png, write_flow_png
from dacsac_lite.eval import odometry, sceneflow

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
REAL = SHARED / "real" / "kitti_raw_mini"
SPLITS = SHARED / "splits" / "kitti"
DATE = "2011_09_26"

# Fixture calibration: Velodyne axes (x forward, y left, z up) -> camera (x right, y down, z forward), the camera
# 0.5 m in front of the Velodyne; rectification = identity; P_rect_02 = f 10, principal point (11.2, 4.2).
CAM_TO_CAM = """calib_time: 09-Jan-2012 13:57:47
S_rect_02: {W} {H}
R_rect_00: 1 0 0 0 1 0 0 0 1
P_rect_02: 10 0 11.2 0 0 10 4.2 0 0 0 1 0
S_rect_03: {W} {H}
P_rect_03: 10 0 11.2 -5 0 10 4.2 0 0 0 1 0
"""
VELO_TO_CAM = "R: 0 -1 0 0 0 -1 1 0 0\nT: 0 0 -0.5\n"
# Velodyne points (x, y, z, reflectance) and where the devkit puts them in the 24x10 image (round(u) - 1):
POINTS = np.array(
    [
        [10.0, 0.0, 0.0, 0.5],  # camera (0, 0, 9.5): u = 11.2, v = 4.2 -> column 10, row 3, depth 9.5
        [5.0, 1.0, 0.0, 0.5],  # camera (-1, 0, 4.5): u = 10 * -1/4.5 + 11.2 = 8.98 -> column 8, row 3, depth 4.5
        [20.0, 0.0, 0.0, 0.5],  # same pixel as the first, farther (19.5 m): the nearest wins
        [-10.0, 0.0, 0.0, 0.5],  # behind the Velodyne: dropped
        [2.0, 5.0, 0.0, 0.5],  # camera (-5, 0, 1.5): u = -22.1, outside the image
    ],
    dtype=np.float32,
)


def write_kitti_raw(root: Path, drives=(1,), frames: int = 4, width: int = 24, height: int = 10, extra_points: int = 0,
                    seed: int = 0) -> Path:  # fmt: skip
    """A KITTI raw tree `root/<date>/<date>_drive_<n>_sync/` with images, scans and the fixture calibration."""
    rng = np.random.default_rng(seed)
    day = Path(root) / DATE
    day.mkdir(parents=True, exist_ok=True)
    (day / "calib_cam_to_cam.txt").write_text(CAM_TO_CAM.format(W=width, H=height))
    (day / "calib_velo_to_cam.txt").write_text(VELO_TO_CAM)
    for n in drives:
        drive = day / f"{DATE}_drive_{n:04d}_sync"
        (drive / "image_02" / "data").mkdir(parents=True)
        (drive / "velodyne_points" / "data").mkdir(parents=True)
        for f in range(frames):
            image = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
            cv2.imwrite(str(drive / "image_02" / "data" / f"{f:010d}.png"), image)
            extra = np.c_[rng.uniform(-50, 50, (extra_points, 3)), rng.uniform(0, 1, extra_points)]
            scan = np.concatenate([POINTS, extra.astype(np.float32)])
            scan.tofile(drive / "velodyne_points" / "data" / f"{f:010d}.bin")
    return Path(root)


def write_kitti_odometry(root: Path, number: str = "09", frames: int = 3, width: int = 24, height: int = 10) -> Path:
    """`root/sequences/<NN>/image_2/*.png`, `calib.txt`, `root/poses/<NN>.txt` (cam0 moves 1 m forward a frame)."""
    seq = Path(root) / "sequences" / number
    (seq / "image_2").mkdir(parents=True)
    rng = np.random.default_rng(1)
    for f in range(frames):
        cv2.imwrite(str(seq / "image_2" / f"{f:06d}.png"), rng.integers(0, 256, (height, width, 3), dtype=np.uint8))
    calib = "\n".join(f"P{i}: 10 0 12 {20 * (i == 2)} 0 10 5 0 0 0 1 0" for i in range(4))
    (seq / "calib.txt").write_text(calib + "\nTr: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    (Path(root) / "poses").mkdir(exist_ok=True)
    (Path(root) / "poses" / f"{number}.txt").write_text(
        "".join(f"1 0 0 0 0 1 0 0 0 0 1 {f}\n" for f in range(frames))
    )
    return Path(root)


def write_kitti_sceneflow(root: Path, calib_root: Path, frames: int = 2, width: int = 24, height: int = 10):
    """KITTI scene flow 2015 `training/` (images, disp_occ_0/1, flow_occ, obj_map) and its calibration."""
    rng = np.random.default_rng(2)
    training = Path(root) / "training"
    for i in range(frames):
        name = f"{i:06d}_10.png"
        for suffix in ("10", "11"):
            path = training / "image_2" / f"{i:06d}_{suffix}.png"
            path.parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(path), rng.integers(0, 256, (height, width, 3), dtype=np.uint8))
        disp = rng.uniform(1, 50, (height, width))
        valid = rng.uniform(size=(height, width)) > 0.3
        write_disparity_png(training / "disp_occ_0" / name, disp, valid)
        write_disparity_png(training / "disp_occ_1" / name, disp * 0.9, valid)
        write_flow_png(training / "flow_occ" / name, rng.uniform(-20, 20, (2, height, width)), valid)
        obj = np.zeros((height, width), np.uint8)
        obj[2:6, 4:10] = 1  # one object: columns 4..9, rows 2..5
        (training / "obj_map").mkdir(exist_ok=True)
        cv2.imwrite(str(training / "obj_map" / name), obj)
        calib = Path(calib_root) / "training" / "calib_cam_to_cam" / f"{i:06d}.txt"
        calib.parent.mkdir(parents=True, exist_ok=True)
        calib.write_text(CAM_TO_CAM.format(W=width, H=height))


def _drive(root: Path, n: int = 1) -> Path:
    return Path(root) / DATE / f"{DATE}_drive_{n:04d}_sync"


# ----------------------------------------------------------------------------------------------
# Calibration and ground-truth depth on the fixture (hand-computed)
# ----------------------------------------------------------------------------------------------


def test_read_calib_every_key(tmp_path):
    root = write_kitti_raw(tmp_path)
    calib = kitti.read_calib(root / DATE)
    assert calib.cam_to_cam["calib_time"] == "09-Jan-2012 13:57:47"
    assert calib.cam_to_cam["P_rect_03"].tolist() == [10, 0, 11.2, -5, 0, 10, 4.2, 0, 0, 0, 1, 0]
    assert calib.velo_to_cam["T"].tolist() == [0, 0, -0.5]
    assert calib.image_size(2) == (10, 24)
    np.testing.assert_array_equal(calib.velo_to_cam0()[:3, :3], [[0, -1, 0], [0, 0, -1], [1, 0, 0]])
    assert calib.P_rect(2).shape == (3, 4)


def test_gt_depth_hand_values(tmp_path):
    root = write_kitti_raw(tmp_path)
    depth = kitti.gt_depth_from_velodyne(root / DATE, _drive(root) / "velodyne_points/data/0000000000.bin")
    expected = np.zeros((10, 24), np.float32)
    expected[3, 10], expected[3, 8] = 9.5, 4.5
    np.testing.assert_allclose(depth, expected, atol=1e-6)


def test_gt_depth_velodyne_distance_and_resized(tmp_path):
    root = write_kitti_raw(tmp_path)
    velo = _drive(root) / "velodyne_points/data/0000000000.bin"
    depth = kitti.gt_depth_from_velodyne(root / DATE, velo, velodyne_depth=True)
    assert depth[3, 10] == 10.0 and depth[3, 8] == 5.0 and (depth > 0).sum() == 2  # Velodyne x, not camera z
    # at 12x5 the projection is scaled by 0.5: u = 5.6 -> column 5, u = 4.49 -> column 3; v = 2.1 -> row 1
    small = kitti.gt_depth_from_velodyne(root / DATE, velo, size=(5, 12))
    expected = np.zeros((5, 12), np.float32)
    expected[1, 5], expected[1, 3] = 9.5, 4.5
    np.testing.assert_allclose(small, expected, atol=1e-6)


def test_points_behind_the_velodyne_dropped():
    """With the camera 0.5 m behind the Velodyne, a point 0.3 m behind the Velodyne is in front of the camera
    (z = 0.2) and would land on column 10; the devkit keeps only x >= 0."""
    calib = kitti.KittiCalib(
        cam_to_cam={"S_rect_02": np.array([24.0, 10]), "R_rect_00": np.eye(3).ravel(),
                    "P_rect_02": np.array([10.0, 0, 11.2, 0, 0, 10, 4.2, 0, 0, 0, 1, 0])},
        velo_to_cam={"R": np.array([0.0, -1, 0, 0, 0, -1, 1, 0, 0]), "T": np.array([0.0, 0, 0.5])},
        calib_dir=Path("memory"),
    )  # fmt: skip
    points = np.array([[-0.3, 0.0, 0.0, 1.0], [1.5, 0.0, 0.0, 1.0]], np.float32)
    depth = kitti.depth_from_velodyne(points, calib)
    assert (depth > 0).sum() == 1 and depth[3, 10] == pytest.approx(2.0)


def test_missing_and_malformed_files_named(tmp_path):
    root = write_kitti_raw(tmp_path)
    day = root / DATE
    with pytest.raises(FileNotFoundError, match="calib_cam_to_cam.txt"):
        kitti.read_calib(tmp_path)
    (day / "calib_velo_to_cam.txt").write_text("R 0 -1 0\n")
    with pytest.raises(ValueError, match="calib_velo_to_cam.txt"):
        kitti.read_calib(day)
    (day / "calib_velo_to_cam.txt").write_text("R: 0 -1 x 0 0 -1 1 0 0\nT: 0 0 0\n")
    with pytest.raises(ValueError, match="calib_velo_to_cam.txt"):
        kitti.read_calib(day)
    (day / "calib_velo_to_cam.txt").write_text(VELO_TO_CAM)
    (day / "calib_cam_to_cam.txt").write_text("P_rect_02: 1 2 3\nS_rect_02: 24 10\nR_rect_00: 1 0 0 0 1 0 0 0 1\n")
    with pytest.raises(ValueError, match="calib_cam_to_cam.txt"):
        kitti.read_calib(day).P_rect(2)
    with pytest.raises(KeyError, match="calib_cam_to_cam.txt"):
        kitti.read_calib(day).P_rect(3)
    bad = tmp_path / "bad.bin"
    np.zeros(5, np.float32).tofile(bad)
    with pytest.raises(ValueError, match="bad.bin"):
        kitti.read_velodyne(bad)
    with pytest.raises(FileNotFoundError, match="nothere.bin"):
        kitti.read_velodyne(tmp_path / "nothere.bin")


def test_split_files_parsed_and_malformed_named(tmp_path):
    eigen = tmp_path / "eigen_test_files.txt"
    eigen.write_text("2011_09_26/2011_09_26_drive_0002_sync 0000000069 l\n2011_09_26/x_sync 7 r\n")
    assert kitti.read_eigen_test_files(eigen) == [("2011_09_26/2011_09_26_drive_0002_sync", 69, 2),
                                                  ("2011_09_26/x_sync", 7, 3)]  # fmt: skip
    static = tmp_path / "static_frames.txt"
    static.write_text("2011_09_26 2011_09_26_drive_0009_sync 0000000386\n")
    assert kitti.read_static_frames(static) == {("2011_09_26_drive_0009_sync", 386)}
    scenes = tmp_path / "test_scenes.txt"
    scenes.write_text("2011_09_26_drive_0117\n\n2011_09_28_drive_0002\n")
    assert kitti.read_test_scenes(scenes) == {"2011_09_26_drive_0117", "2011_09_28_drive_0002"}
    for path, text in ((eigen, "2011_09_26/d_sync 12 x\n"), (static, "2011_09_26 d_sync\n"), (eigen, "a/b c l\n")):
        path.write_text(text)
        with pytest.raises(ValueError, match=path.name):
            (kitti.read_eigen_test_files if path == eigen else kitti.read_static_frames)(path)
    with pytest.raises(FileNotFoundError, match="absent.txt"):
        kitti.read_test_scenes(tmp_path / "absent.txt")


# ----------------------------------------------------------------------------------------------
# prepare kitti on the fixture
# ----------------------------------------------------------------------------------------------


def test_prepare_kitti_raw_fixture(tmp_path):
    root = write_kitti_raw(tmp_path / "raw", drives=(1, 2))
    static = tmp_path / "static_frames.txt"
    static.write_text(f"{DATE} {DATE}_drive_0001_sync 0000000001\n")
    eigen = tmp_path / "eigen_test_files.txt"
    eigen.write_text(f"{DATE}/{DATE}_drive_0002_sync 0000000003 l\n")
    out = tmp_path / "out"
    summary = kitti.prepare_kitti_raw(root, out, width=12, height=5, static_frames=static, eigen_test=eigen,
                                      progress=False)  # fmt: skip
    assert summary["sequences"] == 1 and summary["frames"] == 3 and summary["eigen_test_images"] == 1
    seq = out / f"{DATE}_drive_0001_sync_02"
    assert fmt.list_frames(seq) == [0, 2, 3]  # static frame 1 left out, drive 2 (Eigen test) left out
    assert not (out / f"{DATE}_drive_0002_sync_02").exists()
    # cam.txt = P_rect_02 scaled by 12/24, 5/10
    np.testing.assert_allclose(fmt.read_intrinsics(seq), [[5, 0, 5.6], [0, 5, 2.1], [0, 0, 1]], atol=1e-6)
    assert fmt.read_image(seq / "000002.png").shape == (5, 12, 3)
    depth = fmt.read_gt(seq, 2)["depth"]
    assert depth[1, 5] == pytest.approx(9.5) and depth[1, 3] == pytest.approx(4.5) and (depth > 0).sum() == 2
    depths, files = kitti.read_eigen_gt(out / "eigen_test_gt.npz")
    assert files == [f"{DATE}/{DATE}_drive_0002_sync 0000000003 l"]
    assert depths[0].shape == (10, 24) and depths[0][3, 10] == 10.0 and depths[0][3, 8] == 5.0
    assert fmt.read_split(out, "train") == [seq.name]
    # snippets never span the static gap: frames (2, 3) are the only pair of consecutive frames
    ds = SequenceFolder(out, split="train", sequence_length=2)
    assert [frames for _, frames in ds.samples] == [[2, 3]]
    assert ds[0]["gt_depth"].shape == (2, 1, 5, 12)


def test_prepare_kitti_boxes_from_detections_and_masks(tmp_path):
    root = write_kitti_raw(tmp_path / "raw", frames=2)
    rel = Path(DATE) / f"{DATE}_drive_0001_sync" / "image_02" / "data"
    det = tmp_path / "det" / rel
    det.mkdir(parents=True)
    (det / "0000000000.txt").write_text("4 2 12 8 0.9\n-6 0 2 4 0.8\n30 1 40 5 0.9\n1 1 3 3 0.1\n")
    (det / "0000000001.json").write_text("[]")
    out = kitti.prepare_kitti_raw(root, tmp_path / "a", width=12, height=5, detections=tmp_path / "det",
                                  min_score=0.5, depth=False, progress=False)  # fmt: skip
    seq = tmp_path / "a" / f"{DATE}_drive_0001_sync_02"
    # [4,2,12,8] scaled by 0.5; [-6,0,2,4] clipped to [0,0,2,4] first; [30,1,40,5] is outside; score 0.1 dropped
    assert fmt.read_boxes(seq, 0).tolist() == [[2, 1, 6, 4], [0, 0, 1, 2]]
    assert fmt.read_boxes(seq, 1).shape == (0, 4) and (seq / "boxes" / "000001.json").exists()
    assert out["frames"] == 2 and not (seq / "gt").exists()
    (det / "0000000001.json").unlink()
    with pytest.raises(FileNotFoundError, match="0000000001.json"):
        kitti.prepare_kitti_raw(root, tmp_path / "b", width=12, height=5, detections=tmp_path / "det", progress=False)

    inst = tmp_path / "inst" / rel
    inst.mkdir(parents=True)
    for f in range(2):
        mask = np.zeros((10, 24), np.uint16)
        mask[2:8, 4:12] = 1001  # columns 4..11, rows 2..7 -> box [4, 2, 12, 8]
        cv2.imwrite(str(inst / f"{f:010d}.png"), mask)
    kitti.prepare_kitti_raw(root, tmp_path / "c", width=12, height=5, instances=tmp_path / "inst", progress=False)
    seq = tmp_path / "c" / f"{DATE}_drive_0001_sync_02"
    assert fmt.read_boxes(seq, 1).tolist() == [[2, 1, 6, 4]]
    gt = fmt.read_gt(seq, 1)
    assert gt["instance"].shape == (5, 12) and set(np.unique(gt["instance"])) == {0, 1001}


def test_prepare_kitti_bad_image_named(tmp_path):
    root = write_kitti_raw(tmp_path / "raw", frames=1)
    path = _drive(root) / "image_02" / "data" / "0000000000.png"
    cv2.imwrite(str(path), np.zeros((11, 24, 3), np.uint8))
    with pytest.raises(ValueError, match="0000000000.png"):
        kitti.prepare_kitti_raw(root, tmp_path / "out", width=12, height=5, progress=False)
    path.write_bytes(b"not a png")
    with pytest.raises(ValueError, match="0000000000.png"):
        kitti.prepare_kitti_raw(root, tmp_path / "out", width=12, height=5, progress=False)


# ----------------------------------------------------------------------------------------------
# KITTI odometry and scene flow 2015 on fixtures, through the evaluation's metrics
# ----------------------------------------------------------------------------------------------


def test_prepare_kitti_odometry_poses_of_camera_2(tmp_path):
    root = write_kitti_odometry(tmp_path / "odo")
    kitti.prepare_kitti_odometry(root, tmp_path / "out", sequences=["09"], width=12, height=5, progress=False)
    seq = tmp_path / "out" / "odometry_09"
    assert fmt.list_frames(seq) == [0, 1, 2]
    np.testing.assert_allclose(fmt.read_intrinsics(seq), [[5, 0, 6], [0, 5, 2.5], [0, 0, 1]])
    poses = fmt.read_poses(seq)
    # P2 = K [I | b] with K b = (20, 0, 0): b = (2, 0, 0), camera 2 sits at x = -2 in camera-0 coordinates
    np.testing.assert_allclose(poses[:, :3, 3], [[-2, 0, 0], [-2, 0, 1], [-2, 0, 2]])
    np.testing.assert_allclose(poses[:, :3, :3], np.tile(np.eye(3), (3, 1, 1)))
    errors = odometry.kitti_odometry_errors(poses, poses, align=None, lengths=(1,), step=1)
    assert errors["t_err"] == pytest.approx(0.0, abs=1e-9)
    (root / "poses" / "09.txt").write_text("1 0 0\n")
    with pytest.raises(ValueError, match="09.txt"):
        kitti.prepare_kitti_odometry(root, tmp_path / "bad", sequences=["09"], width=12, height=5, progress=False)


def test_kitti_sceneflow_reader_and_prepare(tmp_path):
    write_kitti_sceneflow(tmp_path / "sf", tmp_path / "calib")
    sample = kitti.read_sceneflow_sample(tmp_path / "sf", 1, tmp_path / "calib")
    assert sample.image_10.shape == (10, 24, 3) and sample.gt.flow.shape == (2, 10, 24)
    np.testing.assert_allclose(sample.K, [[10, 0, 11.2], [0, 10, 4.2], [0, 0, 1]])
    rates = sceneflow.evaluate_scene_flow([(sample.gt, sample.gt, sample.obj_map)])
    assert rates["d1"]["all"] == 0.0 and rates["fl"]["all"] == 0.0  # wired: ground truth against itself
    summary = kitti.prepare_kitti_sceneflow(tmp_path / "sf", tmp_path / "out", tmp_path / "calib", width=12,
                                            height=5, progress=False)  # fmt: skip
    assert summary == {"sequences": 2, "frames": 4, "train": 0, "val": 2}
    seq = tmp_path / "out" / "sceneflow_000001"
    assert fmt.list_frames(seq) == [0, 1]
    assert fmt.read_boxes(seq, 0).tolist() == [[2, 1, 5, 3]]  # obj_map box [4, 2, 10, 6] scaled by 0.5
    assert fmt.read_gt(seq, 0)["instance"].shape == (5, 12)
    (tmp_path / "sf" / "training" / "flow_occ" / "000000_10.png").unlink()
    with pytest.raises(FileNotFoundError, match="000000_10.png"):
        kitti.read_sceneflow_sample(tmp_path / "sf", 0)


# ----------------------------------------------------------------------------------------------
# The real KITTI raw frames and split lists (skipped where ../shared is absent)
# ----------------------------------------------------------------------------------------------

needs_real = pytest.mark.skipif(not REAL.is_dir(), reason="../shared/real/kitti_raw_mini not present")
needs_splits = pytest.mark.skipif(not SPLITS.is_dir(), reason="../shared/splits/kitti not present")


def _parse_calib(path: Path) -> dict:
    """Independent parse: every `key: numbers` line (the date line does not parse and is skipped)."""
    out = {}
    for line in path.read_text().splitlines():
        key, _, value = line.partition(":")
        try:
            out[key] = np.array(value.split(), dtype=np.float64)
        except ValueError:
            continue
    return out


def _recompute_depth(frame: int) -> np.ndarray:
    """The devkit chain step by step, duplicates resolved by np.minimum.at instead of sorting."""
    cam, velo = _parse_calib(REAL / DATE / "calib_cam_to_cam.txt"), _parse_calib(REAL / DATE / "calib_velo_to_cam.txt")
    scan = np.fromfile(REAL / DATE / f"{DATE}_drive_0000_sync/velodyne_points/data/{frame:010d}.bin", np.float32)
    X = scan.reshape(-1, 4)[:, :3].astype(np.float64)
    X = X[X[:, 0] >= 0]
    cam0 = X @ velo["R"].reshape(3, 3).T + velo["T"]
    rect = cam0 @ cam["R_rect_00"].reshape(3, 3).T
    P = cam["P_rect_02"].reshape(3, 4)
    img = rect @ P[:, :3].T + P[:, 3]
    img = img[img[:, 2] > 0]
    u = np.round(img[:, 0] / img[:, 2]).astype(int) - 1
    v = np.round(img[:, 1] / img[:, 2]).astype(int) - 1
    W, H = cam["S_rect_02"].astype(int)
    ok = (u >= 0) & (v >= 0) & (u < W) & (v < H)
    depth = np.full((H, W), np.inf)
    np.minimum.at(depth, (v[ok], u[ok]), img[ok, 2])
    depth[np.isinf(depth)] = 0.0
    return depth


@needs_real
def test_real_calibration_parsed():
    calib = kitti.read_calib(REAL / DATE)
    assert calib.image_size(2) == (375, 1242)
    np.testing.assert_allclose(calib.P_rect(2)[0], [7.215377e02, 0, 6.095593e02, 4.485728e01])
    assert calib.velo_to_cam["R"].shape == (9,) and len(calib.cam_to_cam) == 34  # calib_time + 33 matrices
    R = calib.velo_to_cam0()[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-5)  # a rotation


@needs_real
@pytest.mark.parametrize("frame", [0, 19])
def test_real_gt_depth_ranges_and_recomputation(frame):
    depth = kitti.gt_depth_from_velodyne(
        REAL / DATE, REAL / DATE / f"{DATE}_drive_0000_sync/velodyne_points/data/{frame:010d}.bin"
    )
    assert depth.shape == (375, 1242) and depth.dtype == np.float32
    valid = depth > 0
    # an HDL-64E scan has ~120k points; about a quarter lie in the camera's field of view, fewer hit pixels
    assert 10_000 < valid.sum() < 30_000
    assert 1.0 < depth[valid].min() < 10.0 and 40.0 < depth[valid].max() < 120.0
    assert valid[:100].sum() < 0.05 * valid.sum()  # the Velodyne sees little above the horizon rows
    expected = _recompute_depth(frame)
    both = valid & (expected > 0)
    np.testing.assert_array_equal(valid, expected > 0)
    np.testing.assert_allclose(depth[both], expected[both], rtol=1e-5)


REAL_FRAMES = 4  # prepared in the tests (all 20 take several seconds on a busy CPU)


@pytest.fixture(scope="module")
def real_prepared(tmp_path_factory):
    """The first REAL_FRAMES real frames, linked into a raw tree of their own, prepared at 832x256."""
    raw, out = tmp_path_factory.mktemp("kitti_real_raw"), tmp_path_factory.mktemp("kitti_real")
    (raw / DATE).mkdir()
    for name in ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt"):
        (raw / DATE / name).symlink_to(REAL / DATE / name)
    for folder, suffix in (("image_02", "png"), ("velodyne_points", "bin")):
        data = raw / DATE / f"{DATE}_drive_0000_sync" / folder / "data"
        data.mkdir(parents=True)
        for f in range(REAL_FRAMES):
            name = f"{f:010d}.{suffix}"
            (data / name).symlink_to(REAL / DATE / f"{DATE}_drive_0000_sync" / folder / "data" / name)
    return out, kitti.prepare_kitti_raw(raw, out, progress=False)


@needs_real
def test_real_prepared_cam_is_scaled_P_rect_02(real_prepared):
    out, summary = real_prepared
    assert summary["frames"] == REAL_FRAMES
    seq = out / f"{DATE}_drive_0000_sync_02"
    P = _parse_calib(REAL / DATE / "calib_cam_to_cam.txt")["P_rect_02"].reshape(3, 4)
    expected = np.diag([832 / 1242, 256 / 375, 1.0]) @ P[:, :3]
    np.testing.assert_allclose(fmt.read_intrinsics(seq), expected, rtol=1e-6)
    assert fmt.read_image(seq / "000003.png").shape == (256, 832, 3)
    depth = fmt.read_gt(seq, 0)["depth"]
    assert depth.shape == (256, 832) and 10_000 < (depth > 0).sum() < 30_000


@needs_real
def test_real_prepared_loads_through_sequence_folder(real_prepared):
    out, _ = real_prepared
    ds = SequenceFolder(out, split="train", sequence_length=3)
    assert len(ds) == REAL_FRAMES - 2
    item = ds[1]
    assert item["images"].shape == (3, 3, 256, 832) and item["gt_depth"].shape == (3, 1, 256, 832)


@needs_splits
def test_real_split_files_parsed():
    eigen = kitti.read_eigen_test_files(SPLITS / "eigen_test_files.txt")
    assert len(eigen) == 697 and {cam for _, _, cam in eigen} == {2}
    assert len(kitti.read_test_scenes(SPLITS / "test_scenes.txt")) == 28
    static = kitti.read_static_frames(SPLITS / "static_frames.txt")
    assert len(static) == 8044 and ("2011_09_26_drive_0009_sync", 386) in static
    # the Eigen test images come from the test scenes
    scenes = kitti.read_test_scenes(SPLITS / "test_scenes.txt")
    assert {Path(folder).name.removesuffix("_sync") for folder, _, _ in eigen} <= scenes


def test_zero_filled_or_non_finite_velodyne_scans_are_refused(tmp_path):
    """Finding 2 of issue 18: a scan cut off at a point boundary and zero-filled (an interrupted, pre-allocated
    copy) used to load as a scan whose last points sit at the origin."""
    points = np.tile(np.array([[5.0, 1.0, 0.5, 0.3]], np.float32), (6, 1))
    path = tmp_path / "scan.bin"
    np.concatenate([points, np.zeros((2, 4), np.float32)]).tofile(path)  # 32 bytes of zeros: a 16-byte boundary
    with pytest.raises(ValueError, match="last 2 of 8 points are all zeros"):
        kitti.read_velodyne(path)
    points[3, 1] = np.nan
    points.tofile(path)
    with pytest.raises(ValueError, match="NaN or inf"):
        kitti.read_velodyne(path)
    points[3, 1] = 1.0
    points.tofile(path)
    np.testing.assert_array_equal(kitti.read_velodyne(path), points)


def test_kitti_root_and_the_eigen_test_frames(tmp_path):
    raw = write_kitti_raw(tmp_path / "raw", drives=(1,), frames=2)
    src = kitti.KittiRoot.find(tmp_path)
    assert src.raw == raw and src.eigen_test is None and src.scene_flow is None and src.odometry is None
    assert kitti.KittiRoot.find(raw).raw == raw  # a raw root itself
    split = kitti.all_frames_split(raw, tmp_path / "all.txt")
    assert kitti.read_eigen_test_files(split) == [(f"{DATE}/{DATE}_drive_0001_sync", f, 2) for f in (0, 1)]
    frames = kitti.eigen_test_frames(raw, split)
    calib = kitti.read_calib(raw / DATE)
    assert len(frames) == 2 and frames[0].image.shape[:2] == calib.image_size(2)
    np.testing.assert_array_equal(frames[1].K, calib.P_rect(2)[:, :3])

"""Stand-ins for the real datasets: the synthetic world (DESIGN §4) written in the layouts of KITTI (raw, the
Eigen split file, scene flow 2015, odometry), Cityscapes and Waymo Open Dataset v2.

The readers (`data.kitti`, `data.cityscapes`, `data.waymo`) and the full run (`dacsac_lite.fullrun`) then run
end to end without the data, on scenes whose ground truth is known exactly. Numbers measured on them say that
the code runs; they are not comparable to the paper's, which come from real images.

Every writer turns one rendered sequence into the files a sensor would have produced:

- LiDAR: a point for every ground-truth pixel closer than `LIDAR_RANGE` (the sky is out of range) on every
  `lidar_every`-th row, placed on its pixel's ray, so each reader projects it back onto that pixel with that
  depth (KITTI: the devkit's 1-based pixels, `round(u) - 1`; Waymo: `floor(u)` of a range-image ray);
- stereo (KITTI scene flow, Cityscapes): disparity `f b / z`, and for KITTI 2015 the disparity and flow of the
  moved points at t+1 (`data.sceneflow_maps.motion_to_scene_flow` with the world's own motion);
- boxes: the world's tight car boxes, as detections (Cityscapes, Waymo) or object maps (KITTI 2015).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import torch

from dacsac_lite import geometry
from dacsac_lite.data.synthetic import SyntheticSequence, render_sequence
from dacsac_lite.data.waymo import OPENCV_TO_WAYMO
from dacsac_lite.data.sceneflow_maps import (
    depth_to_disparity,
    motion_to_scene_flow,
    write_disparity_png,
    write_flow_png,
)

LIDAR_RANGE = 80.0  # metres: no return beyond (the synthetic sky is 85 m away)
KITTI_DATE = "2011_09_26"
KITTI_TRAIN_DRIVE, KITTI_TEST_DRIVE = 1, 2  # drive 2 is the fixture's Eigen test drive
# rotation Velodyne (x forward, y left, z up) -> camera (x right, y down, z forward)
VELO_TO_CAM_R = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
CITYSCAPES_CAR = 26  # gtFine class id of "car" (instance ids are class * 1000 + k)
CITYSCAPES_BASELINE = 0.209313  # metres, the Cityscapes stereo rig
WAYMO_CAMERA_OFFSET = (1.5, 0.0, 2.0)  # front camera (and the fixture's LiDAR) in the vehicle frame, metres


def _uint8(image: torch.Tensor) -> np.ndarray:
    """[3,H,W] float in [0,1] -> BGR uint8 [H,W,3] (for cv2)."""
    rgb = np.clip(np.rint(image.permute(1, 2, 0).numpy() * 255.0), 0, 255).astype(np.uint8)
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)


def _write_png(path: Path, image: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), image):
        raise OSError(f"could not write {path}")


def lidar_pixels(depth: torch.Tensor, every: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixels of depth [H,W] that a LiDAR hits: every `every`-th row, closer than LIDAR_RANGE -> (u, v, z) [N]."""
    z = depth.double().numpy()
    rows = np.zeros_like(z, dtype=bool)
    rows[::every] = True
    v, u = np.nonzero(rows & (z > 0) & (z < LIDAR_RANGE))
    return u.astype(np.float64), v.astype(np.float64), z[v, u]


# ----------------------------------------------------------------------------------------------
# KITTI
# ----------------------------------------------------------------------------------------------


def _p_rect_line(K: np.ndarray) -> str:
    """`[K | 0]` as the 12 numbers of a KITTI `P_rect_02:` / `P2:` line."""
    return " ".join(f"{x:.6e}" for x in np.concatenate([K, np.zeros((3, 1))], axis=1).ravel())


def kitti_cam_to_cam(K: np.ndarray, height: int, width: int) -> str:
    """A `calib_cam_to_cam.txt` with the keys the readers use: rectification identity, `P_rect_02 = [K | 0]`."""
    return (f"calib_time: 09-Jan-2012 13:57:47\nS_rect_02: {width:.6e} {height:.6e}\n"
            f"R_rect_00: 1 0 0 0 1 0 0 0 1\nP_rect_02: {_p_rect_line(K)}\n")  # fmt: skip


def velodyne_scan(depth: torch.Tensor, K: torch.Tensor, every: int = 2) -> np.ndarray:
    """A Velodyne scan [N,4] (x, y, z, reflectance) of depth [H,W] seen through the fixture calibration.

    The point of pixel (u, v) is `z K^-1 (u + 1, v + 1, 1)` in the camera: the devkit's pixels are 1-based, so
    its `round(u') - 1` puts the point back on (u, v) with depth z. Velodyne = camera rotated by `VELO_TO_CAM_R`.
    """
    u, v, z = lidar_pixels(depth, every)
    rays = np.linalg.inv(K.double().numpy()) @ np.stack([u + 1.0, v + 1.0, np.ones_like(u)])
    cam = rays * z
    velo = VELO_TO_CAM_R.T @ cam
    return np.concatenate([velo.T, np.full((len(z), 1), 0.5)], axis=1).astype(np.float32)


def write_kitti_drive(raw: Path, drive: int, seq: SyntheticSequence, lidar_every: int = 2) -> Path:
    """One `<date>_drive_<NNNN>_sync` folder of KITTI raw (image_02 PNGs, Velodyne scans), the date's calibration."""
    day = Path(raw) / KITTI_DATE
    H, W = seq.images.shape[-2:]
    day.mkdir(parents=True, exist_ok=True)
    (day / "calib_cam_to_cam.txt").write_text(kitti_cam_to_cam(seq.K.double().numpy(), H, W))
    (day / "calib_velo_to_cam.txt").write_text(
        "R: " + " ".join(f"{x:g}" for x in VELO_TO_CAM_R.ravel()) + "\nT: 0 0 0\n"
    )
    folder = day / f"{KITTI_DATE}_drive_{drive:04d}_sync"
    (folder / "velodyne_points" / "data").mkdir(parents=True, exist_ok=True)
    for t in range(seq.images.shape[0]):
        _write_png(folder / "image_02" / "data" / f"{t:010d}.png", _uint8(seq.images[t]))
        velodyne_scan(seq.depth[t, 0], seq.K, lidar_every).tofile(folder / "velodyne_points" / "data" / f"{t:010d}.bin")
    return folder


def write_kitti_sceneflow_pair(root: Path, calib_root: Path, index: int, seq: SyntheticSequence) -> None:
    """Frame `index` of KITTI scene flow 2015 `training/` from frames 0, 1 of `seq` (and its calibration file).

    disp_occ_0 = `f b / z_t`, disp_occ_1 and flow_occ = the moved points of frame t seen from camera t+1,
    valid where the ground truth is closer than LIDAR_RANGE and the moved point stays in front of the camera;
    obj_map = the car ids of frame t.
    """
    training, name = Path(root) / "training", f"{index:06d}_10.png"
    for suffix, t in (("10", 0), ("11", 1)):
        _write_png(training / "image_2" / f"{index:06d}_{suffix}.png", _uint8(seq.images[t]))
    K = seq.K.double()[None]
    depth = seq.depth[0:1].double()
    T01 = geometry.invert_pose(seq.cam_to_world[1:2].double()) @ seq.cam_to_world[0:1].double()
    z1, flow = motion_to_scene_flow(depth, T01, K, seq.residual[0:1].double())
    z0, z1, flow = depth[0, 0].numpy(), z1[0, 0].numpy(), flow[0].numpy()
    focal = float(K[0, 0, 0])
    valid = (z0 < LIDAR_RANGE) & seq.flow_valid[0, 0].numpy() & (z1 > 1e-3)
    write_disparity_png(training / "disp_occ_0" / name, depth_to_disparity(z0, focal), valid)
    write_disparity_png(training / "disp_occ_1" / name, depth_to_disparity(z1, focal), valid)
    write_flow_png(training / "flow_occ" / name, flow, valid)
    _write_png(training / "obj_map" / name, seq.instance_masks[0, 0].numpy().astype(np.uint8))
    H, W = seq.images.shape[-2:]
    calib = Path(calib_root) / "training" / "calib_cam_to_cam" / f"{index:06d}.txt"
    calib.parent.mkdir(parents=True, exist_ok=True)
    calib.write_text(kitti_cam_to_cam(seq.K.double().numpy(), H, W))


def write_kitti_odometry_sequence(root: Path, number: str, seq: SyntheticSequence) -> None:
    """`sequences/<NN>/image_2`, `calib.txt` (P2 = [K | 0], so camera 2 = camera 0) and `poses/<NN>.txt`."""
    folder = Path(root) / "sequences" / number
    for t in range(seq.images.shape[0]):
        _write_png(folder / "image_2" / f"{t:06d}.png", _uint8(seq.images[t]))
    P = _p_rect_line(seq.K.double().numpy())
    (folder / "calib.txt").write_text("".join(f"P{i}: {P}\n" for i in range(4)) + "Tr: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    (Path(root) / "poses").mkdir(parents=True, exist_ok=True)
    poses = seq.cam_to_world.double().numpy()[:, :3, :4].reshape(-1, 12)
    np.savetxt(Path(root) / "poses" / f"{number}.txt", poses, fmt="%.9e")


def write_kitti(
    root: Path,
    frames: int = 12,
    height: int = 128,
    width: int = 416,
    seed: int = 0,
    sceneflow_pairs: int = 2,
    odometry_frames: int = 120,
    odometry_size: tuple[int, int] = (32, 104),
) -> Path:
    """A KITTI root in the layout of `kitti.KittiRoot`: `raw/` (a training drive and an
    Eigen test drive of `frames` frames each), `splits/eigen_test_files.txt`, `scene_flow/` + `scene_flow_calib/`
    (`sceneflow_pairs` pairs; 0 = none) and `odometry/` (sequence 09 of `odometry_frames` frames at
    `odometry_size` (height, width); 0 = none; the devkit's segments need at least 100 m, about 110 frames)."""
    root = Path(root)
    for drive in (KITTI_TRAIN_DRIVE, KITTI_TEST_DRIVE):
        write_kitti_drive(root / "raw", drive, render_sequence(frames, height, width, seed=seed + drive))
    split = root / "splits" / "eigen_test_files.txt"
    split.parent.mkdir(parents=True, exist_ok=True)
    test = f"{KITTI_DATE}/{KITTI_DATE}_drive_{KITTI_TEST_DRIVE:04d}_sync"
    split.write_text("".join(f"{test} {t:010d} l\n" for t in range(frames)))
    for index in range(sceneflow_pairs):
        pair = render_sequence(2, height, width, seed=seed + 100 + index)
        write_kitti_sceneflow_pair(root / "scene_flow", root / "scene_flow_calib", index, pair)
    if odometry_frames:
        drive = render_sequence(odometry_frames, *odometry_size, seed=seed + 200)
        write_kitti_odometry_sequence(root / "odometry", "09", drive)
    return root


# ----------------------------------------------------------------------------------------------
# Cityscapes
# ----------------------------------------------------------------------------------------------


def _with_bonnet(image: torch.Tensor) -> np.ndarray:
    """[3,h,W] -> BGR uint8 [4h/3,W,3]: the image on the top 75 % of the rows, a dark ego-car bonnet below."""
    top = _uint8(image)
    bonnet = np.full((top.shape[0] // 3, top.shape[1], 3), 40, np.uint8)
    return np.concatenate([top, bonnet])


def cityscapes_camera(K: np.ndarray) -> dict:
    """A `*_camera.json` of intrinsics K (the extrinsics are the real rig's, unused by the readers)."""
    extrinsic = {"baseline": CITYSCAPES_BASELINE, "pitch": 0.038, "roll": 0.0, "x": 1.7, "y": 0.1, "yaw": -0.0195,
                 "z": 1.18}  # fmt: skip
    intrinsic = {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "u0": float(K[0, 2]), "v0": float(K[1, 2])}
    return {"baseline": CITYSCAPES_BASELINE, "extrinsic": extrinsic, "intrinsic": intrinsic}


def write_cityscapes_snippet(root: Path, split: str, city: str, number: int, seq: SyntheticSequence,
                             annotated: int) -> None:  # fmt: skip
    """One `<city>_<seq>` snippet: frames with a bonnet under the rendered image, detections (the world's boxes)
    for every frame, and for frame `annotated` its camera file, gtFine instance ids and disparity PNG
    (`256 d + 1`, 0 = invalid beyond LIDAR_RANGE), as Cityscapes ships them for its 20th frames."""
    K = seq.K.double().numpy()
    h, W = seq.images.shape[-2:]
    first = 1000 * number
    for t in range(seq.images.shape[0]):
        stem = f"{city}_{number:06d}_{first + t:06d}"
        image = Path(root) / "leftImg8bit_sequence" / split / city / f"{stem}_leftImg8bit.png"
        _write_png(image, _with_bonnet(seq.images[t]))
        det = Path(root) / "detections" / split / city / f"{stem}_leftImg8bit.json"
        det.parent.mkdir(parents=True, exist_ok=True)
        det.write_text(json.dumps(seq.boxes[t].tolist()))
        if t != annotated:
            continue
        camera = Path(root) / "camera" / split / city / f"{stem}_camera.json"
        camera.parent.mkdir(parents=True, exist_ok=True)
        camera.write_text(json.dumps(cityscapes_camera(K)))
        ids = np.full((h * 4 // 3, W), 7, np.uint16)  # road
        ids[h:] = 1  # ego vehicle
        cars = seq.instance_masks[t, 0].numpy()
        ids[:h][cars > 0] = CITYSCAPES_CAR * 1000 + cars[cars > 0]
        _write_png(Path(root) / "gtFine" / split / city / f"{stem}_gtFine_instanceIds.png", ids)
        z = seq.depth[t, 0].double().numpy()
        raw = np.zeros((h * 4 // 3, W), np.uint16)
        raw[:h] = np.where(z < LIDAR_RANGE, np.rint(256.0 * CITYSCAPES_BASELINE * K[0, 0] / z + 1.0), 0)
        _write_png(Path(root) / "disparity" / split / city / f"{stem}_disparity.png", raw)


def write_cityscapes(root: Path, train_snippets: int = 2, test_snippets: int = 2, frames: int = 6,
                     height: int = 96, width: int = 416, seed: int = 0) -> Path:  # fmt: skip
    """A Cityscapes root: `train` and `test` snippets of `frames` frames of `4 height / 3` x `width` (the bottom
    quarter a bonnet), annotated (camera, gtFine, disparity) at their middle frame. `height` must divide by 3."""
    if height % 3:
        raise ValueError(f"height must be a multiple of 3 (the image is the top 75 % of the frame), got {height}")
    for split, count, city, offset in (("train", train_snippets, "aachen", 0), ("test", test_snippets, "berlin", 50)):
        for number in range(count):
            seq = render_sequence(frames, height, width, seed=seed + offset + number)
            write_cityscapes_snippet(root, split, city, number, seq, annotated=frames // 2)
    return Path(root)


# ----------------------------------------------------------------------------------------------
# Waymo Open Dataset v2
# ----------------------------------------------------------------------------------------------


def waymo_camera_to_vehicle() -> np.ndarray:
    """Front camera extrinsic [4,4] in Waymo camera axes (x forward, y left, z up): looking along the vehicle's x."""
    E = np.eye(4)
    E[:3, 3] = WAYMO_CAMERA_OFFSET
    return E


def waymo_range_image(depth: torch.Tensor, K: torch.Tensor, rows: int, columns: int) -> tuple[np.ndarray, float, float]:
    """Range image [rows, columns, 4] of a LiDAR at the camera (vehicle axes) seeing depth [H,W] -> (image, low, high).

    Beam k (low to high) has inclination `low + (k + 0.5) / rows (high - low)` on row `rows - 1 - k`; column j
    the azimuth `((columns - j - 0.5) / columns * 2 - 1) pi` (`data.waymo.range_image_to_points` with an identity
    rotation). A ray landing on pixel `floor(u), floor(v)` gets the range that gives the point that pixel's depth.
    """
    H, W = depth.shape
    fx, fy, cx, cy = (float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))
    low, high = -float(np.arctan((H - cy) / fy)), float(np.arctan(cy / fy))  # bottom and top rows of the image
    inclination = low + (np.arange(rows) + 0.5) / rows * (high - low)
    inc = inclination[::-1][:, None]
    az = ((columns - np.arange(columns) - 0.5) / columns * 2.0 - 1.0) * np.pi
    forward = np.cos(az)[None] * np.cos(inc)  # camera z of the unit ray
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.floor(fx * (-np.sin(az)[None] * np.cos(inc)) / forward + cx)
        v = np.floor(fy * (-np.sin(inc) * np.ones_like(az)[None]) / forward + cy)
    hit = (forward > 1e-6) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    z = np.zeros_like(forward)
    z[hit] = depth.double().numpy()[v[hit].astype(int), u[hit].astype(int)]
    hit &= (z > 0) & (z < LIDAR_RANGE)
    image = np.zeros((rows, columns, 4), np.float32)
    image[..., 0][hit] = z[hit] / forward[hit]
    return image, low, high


def write_waymo_segment(root: Path, segment: str, seq: SyntheticSequence, lidar_rows: int = 32) -> None:
    """The components camera_image, camera_calibration, camera_box, lidar, lidar_calibration of one segment."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    T, (H, W) = seq.images.shape[0], seq.images.shape[-2:]
    K = seq.K.double().numpy()
    E = waymo_camera_to_vehicle()
    camera_cv = E @ OPENCV_TO_WAYMO  # OpenCV camera -> vehicle
    vehicle_to_world = seq.cam_to_world.double().numpy() @ np.linalg.inv(camera_cv)
    stamps = [1_000_000 + 100_000 * t for t in range(T)]
    jpegs = [cv2.imencode(".jpg", _uint8(seq.images[t]), [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes() for t in range(T)]
    columns = int(np.ceil(2 * np.pi * K[0, 0]))  # about one column per pixel
    ranges = [waymo_range_image(seq.depth[t, 0], seq.K, lidar_rows, columns) for t in range(T)]
    boxes = [(t, b) for t in range(T) for b in seq.boxes[t].tolist()]
    tables = {
        "camera_image": {
            "key.segment_context_name": [segment] * T, "key.frame_timestamp_micros": stamps, "key.camera_name": [1] * T,
            "[CameraImageComponent].image": jpegs,
            "[CameraImageComponent].pose.transform": [p.ravel().tolist() for p in vehicle_to_world],
        },
        "camera_calibration": {
            "key.segment_context_name": [segment], "key.camera_name": [1],
            **{f"[CameraCalibrationComponent].intrinsic.{name}": [K[i, j]]
               for name, (i, j) in {"f_u": (0, 0), "f_v": (1, 1), "c_u": (0, 2), "c_v": (1, 2)}.items()},
            "[CameraCalibrationComponent].extrinsic.transform": [E.ravel().tolist()],
            "[CameraCalibrationComponent].width": [W], "[CameraCalibrationComponent].height": [H],
        },
        "camera_box": {
            "key.segment_context_name": [segment] * len(boxes),
            "key.frame_timestamp_micros": [stamps[t] for t, _ in boxes], "key.camera_name": [1] * len(boxes),
            "key.camera_object_id": [f"car{k}" for k in range(len(boxes))],
            "[CameraBoxComponent].box.center.x": [(b[0] + b[2]) / 2 for _, b in boxes],
            "[CameraBoxComponent].box.center.y": [(b[1] + b[3]) / 2 for _, b in boxes],
            "[CameraBoxComponent].box.size.x": [b[2] - b[0] for _, b in boxes],
            "[CameraBoxComponent].box.size.y": [b[3] - b[1] for _, b in boxes],
            "[CameraBoxComponent].type": [1] * len(boxes),
        },
        "lidar": {
            "key.segment_context_name": [segment] * T, "key.frame_timestamp_micros": stamps, "key.laser_name": [1] * T,
            "[LiDARComponent].range_image_return1.values": [r.ravel().tolist() for r, _, _ in ranges],
            "[LiDARComponent].range_image_return1.shape": [list(r.shape) for r, _, _ in ranges],
        },
        "lidar_calibration": {
            "key.segment_context_name": [segment], "key.laser_name": [1],
            "[LiDARCalibrationComponent].extrinsic.transform": [E.ravel().tolist()],
            "[LiDARCalibrationComponent].beam_inclination.min": [ranges[0][1]],
            "[LiDARCalibrationComponent].beam_inclination.max": [ranges[0][2]],
            "[LiDARCalibrationComponent].beam_inclination.values": pa.array([None], type=pa.list_(pa.float64())),
        },
    }  # fmt: skip
    for component, columns_ in tables.items():
        (Path(root) / component).mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.table(columns_), Path(root) / component / f"{segment}.parquet")


def write_waymo(root: Path, training: int = 1, validation: int = 1, frames: int = 6, height: int = 160,
                width: int = 240, seed: int = 0) -> Path:  # fmt: skip
    """A Waymo v2 root with `training/` and `validation/` folders of segments of `frames` frames (needs pyarrow)."""
    for split, count, offset in (("training", training, 0), ("validation", validation, 50)):
        for k in range(count):
            seq = render_sequence(frames, height, width, seed=seed + offset + k)
            write_waymo_segment(Path(root) / split, f"{split}_segment_{k:04d}", seq)
    return Path(root)

"""Waymo Open Dataset v2 reader: the front camera of each segment's parquet components, with its boxes, poses
and LiDAR depth, written to the prepared format (DESIGN §5) at the paper's 480x320 (§4.1). A whole root holds
`ROOT/training/<component>/` and `ROOT/validation/<component>/` (`prepare_waymo_root`).

Needs pyarrow (`pip install "dacsac-lite[waymo]"`). Layout of v2 (one parquet file per segment and component):

```
ROOT/camera_image/<segment>.parquet        key.segment_context_name, key.frame_timestamp_micros,
                                           key.camera_name, [CameraImageComponent].image (JPEG bytes),
                                           [CameraImageComponent].pose.transform (vehicle-to-world, 16)
ROOT/camera_calibration/<segment>.parquet  key.camera_name, [CameraCalibrationComponent].intrinsic.f_u, .f_v,
                                           .c_u, .c_v, .extrinsic.transform (camera-to-vehicle, 16), .width, .height
ROOT/camera_box/<segment>.parquet          key.frame_timestamp_micros, key.camera_name,
                                           [CameraBoxComponent].box.center.x, .center.y, .size.x, .size.y, .type
ROOT/lidar/<segment>.parquet               key.frame_timestamp_micros, key.laser_name,
                                           [LiDARComponent].range_image_return1.values, .shape ([H,W,4])
ROOT/lidar_calibration/<segment>.parquet   key.laser_name, [LiDARCalibrationComponent].extrinsic.transform,
                                           .beam_inclination.min, .max, .values
```

Column names and conventions are those of the Waymo Open Dataset v2 sources
(github.com/waymo-research/waymo-open-dataset, `src/waymo_open_dataset/v2/perception/camera_image.py`,
`context.py`, `box.py`, `lidar.py` and their `*_test.py` listing the flattened column names;
`utils/range_image_utils.py` for the range-image geometry). Front camera = `camera_name` 1; box types
1 vehicle, 2 pedestrian, 3 sign, 4 cyclist (signs do not move and are left out).

The Waymo camera frame has x forward, y left, z up; ours is OpenCV (x right, y down, z forward), so
`camera_to_vehicle = extrinsic @ OPENCV_TO_WAYMO`. LiDAR depth is approximate, stated plainly: points
are taken in the frame's vehicle pose (no per-pixel rolling-shutter pose) and projected with the pinhole K
(no lens distortion); pixel = floor(u), Waymo putting coordinate 0 at the left edge of the first pixel.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm.auto import tqdm

from dacsac_lite.data import format as fmt
from dacsac_lite.data.boxes import crop_boxes
from dacsac_lite.data.frame import Frame, resize_frame, scale_intrinsics, splat_nearest, write_frame, write_splits

FRONT = 1  # CameraName.FRONT
MOVABLE_TYPES = (1, 2, 4)  # BoxType: vehicle, pedestrian, cyclist
# columns of an OpenCV-camera point in Waymo camera axes: x_w = z_cv, y_w = -x_cv, z_w = -y_cv
OPENCV_TO_WAYMO = np.array([[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])

_KEY_TS, _KEY_CAM, _KEY_LASER = "key.frame_timestamp_micros", "key.camera_name", "key.laser_name"
_IMG, _CAL, _BOX = "[CameraImageComponent]", "[CameraCalibrationComponent]", "[CameraBoxComponent]"
_LIDAR, _LCAL = "[LiDARComponent]", "[LiDARCalibrationComponent]"


def _parquet():
    try:
        import pyarrow.parquet as pq
    except ImportError as err:
        raise ImportError('the Waymo reader needs pyarrow: pip install "dacsac-lite[waymo]"') from err
    return pq


def read_component(root: Path, component: str, segment: str, columns: list[str], filters=None) -> dict[str, list]:
    """Columns of `root/<component>/<segment>.parquet` as {name: list} (errors name the file)."""
    pq = _parquet()
    path = Path(root) / component / f"{segment}.parquet"
    if not path.is_file():
        raise FileNotFoundError(f"missing Waymo component file: {path}")
    try:
        table = pq.read_table(path, columns=columns, filters=filters)
    except Exception as err:  # pyarrow raises ArrowInvalid, KeyError, OSError... for bad files or columns
        raise ValueError(f"malformed Waymo component file {path}: {err}") from err
    return table.to_pydict()


def list_segments(root: Path) -> list[str]:
    """Segment names of `root/camera_image/*.parquet`, sorted."""
    folder = Path(root) / "camera_image"
    segments = sorted(p.stem for p in folder.glob("*.parquet"))
    if not segments:
        raise FileNotFoundError(f"no Waymo v2 camera_image parquet file: {folder}/*.parquet")
    return segments


def read_front_calibration(root: Path, segment: str) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """Front camera of a segment -> (K [3,3], camera_to_vehicle [4,4] for OpenCV axes, (height, width))."""
    names = ["f_u", "f_v", "c_u", "c_v"]
    columns = [f"{_CAL}.intrinsic.{n}" for n in names] + [f"{_CAL}.extrinsic.transform", f"{_CAL}.width",
                                                            f"{_CAL}.height"]  # fmt: skip
    rows = read_component(root, "camera_calibration", segment, columns, filters=[(_KEY_CAM, "=", FRONT)])
    if len(rows[columns[0]]) != 1:
        raise ValueError(f"camera_calibration of {segment} has {len(rows[columns[0]])} front-camera rows, expected 1")
    f_u, f_v, c_u, c_v = (float(rows[c][0]) for c in columns[:4])
    K = np.array([[f_u, 0.0, c_u], [0.0, f_v, c_v], [0.0, 0.0, 1.0]])
    extrinsic = np.asarray(rows[f"{_CAL}.extrinsic.transform"][0], dtype=np.float64).reshape(4, 4)
    size = (int(rows[f"{_CAL}.height"][0]), int(rows[f"{_CAL}.width"][0]))
    return K, extrinsic @ OPENCV_TO_WAYMO, size


def decode_jpeg(data: bytes, where: str) -> np.ndarray:
    """JPEG bytes -> RGB float32 [H,W,3] in [0,1] (`where` names the source in errors)."""
    bgr = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR) if data else None
    if bgr is None:
        raise ValueError(f"not a decodable JPEG image: {where}")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB).astype(np.float32) / 255.0


def read_front_boxes(root: Path, segment: str, types: tuple[int, ...] = MOVABLE_TYPES) -> dict[int, torch.Tensor]:
    """Front-camera boxes of a segment -> {timestamp: [N,4] (x1, y1, x2, y2)} for the given box types."""
    cols = [_KEY_TS, f"{_BOX}.box.center.x", f"{_BOX}.box.center.y", f"{_BOX}.box.size.x", f"{_BOX}.box.size.y",
            f"{_BOX}.type"]  # fmt: skip
    rows = read_component(root, "camera_box", segment, cols, filters=[(_KEY_CAM, "=", FRONT)])
    cx, cy, sx, sy = (np.asarray(rows[c], dtype=np.float64) for c in cols[1:5])
    boxes = np.stack([cx - sx / 2, cy - sy / 2, cx + sx / 2, cy + sy / 2], axis=1).reshape(-1, 4)
    keep = np.isin(np.asarray(rows[f"{_BOX}.type"]), types)
    stamps = np.asarray(rows[_KEY_TS], dtype=np.int64)
    return {
        int(t): torch.from_numpy(boxes[keep & (stamps == t)]).float() for t in np.unique(stamps[keep])
    }


def range_image_to_points(range_image: np.ndarray, extrinsic: np.ndarray, inclination: np.ndarray) -> np.ndarray:
    """Waymo range image [H,W,C] (channel 0 = range) -> vehicle-frame points [M,3] of the returns (range > 0).

    `range_image_utils.compute_range_image_polar` / `_cartesian`: row i has inclination `inclination[H-1-i]`
    (inclinations listed from low to high, rows from high to low), column j the azimuth
    `((W - j - 0.5) / W * 2 - 1) pi - atan2(E[1,0], E[0,0])`; the point
    `r (cos az cos inc, sin az cos inc, sin inc)` is moved by the LiDAR-to-vehicle extrinsic E [4,4].
    """
    height, width = range_image.shape[:2]
    if len(inclination) != height:
        raise ValueError(f"{len(inclination)} beam inclinations for a range image of {height} rows")
    r = range_image[..., 0].astype(np.float64)
    az_correction = np.arctan2(extrinsic[1, 0], extrinsic[0, 0])
    azimuth = ((width - np.arange(width) - 0.5) / width * 2.0 - 1.0) * np.pi - az_correction
    inc = np.asarray(inclination, dtype=np.float64)[::-1][:, None]
    points = np.stack([np.cos(azimuth) * np.cos(inc) * r, np.sin(azimuth) * np.cos(inc) * r, np.sin(inc) * r], -1)
    points = points[r > 0]
    return points @ extrinsic[:3, :3].T + extrinsic[:3, 3]


def beam_inclinations(values: list[float] | None, low: float, high: float, height: int) -> np.ndarray:
    """Inclination of every beam, low to high: the calibration's list, or uniform (`compute_inclination`)."""
    if values is not None and len(values) > 0:
        return np.asarray(values, dtype=np.float64)
    return low + (np.arange(height) + 0.5) / height * (high - low)


def project_to_camera(points: np.ndarray, camera_to_vehicle: np.ndarray, K: np.ndarray):
    """Vehicle-frame points [N,3] -> (cols, rows, z) in the camera (floor of the pinhole pixel, z > 0 kept)."""
    X = (points - camera_to_vehicle[:3, 3]) @ camera_to_vehicle[:3, :3]  # inverse rigid transform
    X = X[X[:, 2] > 0]
    u = K[0, 0] * X[:, 0] / X[:, 2] + K[0, 2]
    v = K[1, 1] * X[:, 1] / X[:, 2] + K[1, 2]
    return np.floor(u).astype(np.int64), np.floor(v).astype(np.int64), X[:, 2]


def read_lidar_projections(
    root: Path, segment: str, camera_to_vehicle: np.ndarray, K: np.ndarray
) -> dict[int, list[tuple[np.ndarray, np.ndarray, np.ndarray]]]:
    """First returns of every LiDAR of a segment projected into the camera -> {timestamp: [(cols, rows, z)]}."""
    pq = _parquet()
    cal = read_component(
        root, "lidar_calibration", segment,
        [_KEY_LASER, f"{_LCAL}.extrinsic.transform", f"{_LCAL}.beam_inclination.min",
         f"{_LCAL}.beam_inclination.max", f"{_LCAL}.beam_inclination.values"],
    )  # fmt: skip
    lasers = {
        int(name): (np.asarray(E, dtype=np.float64).reshape(4, 4), values, low, high)
        for name, E, low, high, values in zip(cal[_KEY_LASER], cal[f"{_LCAL}.extrinsic.transform"],
                                              cal[f"{_LCAL}.beam_inclination.min"],
                                              cal[f"{_LCAL}.beam_inclination.max"],
                                              cal[f"{_LCAL}.beam_inclination.values"])
    }  # fmt: skip
    path = Path(root) / "lidar" / f"{segment}.parquet"
    if not path.is_file():
        raise FileNotFoundError(f"missing Waymo component file: {path}")
    columns = [_KEY_TS, _KEY_LASER, f"{_LIDAR}.range_image_return1.values", f"{_LIDAR}.range_image_return1.shape"]
    out: dict[int, list] = {}
    try:
        batches = pq.ParquetFile(path).iter_batches(batch_size=16, columns=columns)
        for batch in batches:
            for stamp, laser, values, shape in zip(*(batch.column(c) for c in columns)):
                shape = shape.as_py()
                if laser.as_py() not in lasers:
                    raise ValueError(f"laser {laser.as_py()} has no row in lidar_calibration")
                E, inc_values, low, high = lasers[laser.as_py()]
                ri = values.values.to_numpy(zero_copy_only=False).reshape(shape)
                points = range_image_to_points(ri, E, beam_inclinations(inc_values, low, high, shape[0]))
                out.setdefault(stamp.as_py(), []).append(project_to_camera(points, camera_to_vehicle, K))
    except (ValueError, KeyError, OSError) as err:
        raise ValueError(f"malformed Waymo component file {path}: {err}") from err
    return out


def prepare_waymo(
    root: Path,
    out_dir: Path,
    width: int = 480,
    height: int = 320,
    depth: bool = True,
    val_fraction: float = 0.1,
    seed: int = 0,
    progress: bool = True,
) -> dict:
    """Waymo v2 segments -> prepared sequences `<segment>` (front camera, frames in time order) at
    `width x height`: images, cam.txt, `gt/poses.txt` (camera-to-world from the image pose and the
    extrinsic), boxes where the segment has a `camera_box` component (movable types; the test split has
    none) and, with `depth` and a `lidar` component, LiDAR depth."""
    root, out_dir = Path(root), Path(out_dir)
    segments = list_segments(root)
    n_frames, n_depth = 0, 0
    for segment in tqdm(segments, desc="waymo", disable=not progress):
        K, camera_to_vehicle, size = read_front_calibration(root, segment)
        rows = read_component(root, "camera_image", segment, [_KEY_TS, f"{_IMG}.image", f"{_IMG}.pose.transform"],
                              filters=[(_KEY_CAM, "=", FRONT)])  # fmt: skip
        order = np.argsort(rows[_KEY_TS], kind="stable")
        if len(order) == 0:
            raise ValueError(f"camera_image of {segment} has no front-camera image")
        boxes = read_front_boxes(root, segment) if (root / "camera_box" / f"{segment}.parquet").is_file() else None
        scaled_K = scale_intrinsics(K, width / size[1], height / size[0])
        lidar = {}
        if depth and (root / "lidar" / f"{segment}.parquet").is_file():
            lidar = read_lidar_projections(root, segment, camera_to_vehicle, scaled_K)
        seq = out_dir / segment
        poses = []
        for index, i in enumerate(order):
            stamp = int(rows[_KEY_TS][i])
            image = decode_jpeg(rows[f"{_IMG}.image"][i], f"camera_image/{segment}.parquet, timestamp {stamp}")
            if image.shape[:2] != size:
                raise ValueError(f"front image of {segment} at {stamp} is {image.shape[:2]}, calibration says {size}")
            frame_boxes = None if boxes is None else boxes.get(stamp, torch.zeros(0, 4))
            if frame_boxes is not None and len(frame_boxes):
                frame_boxes = crop_boxes(frame_boxes, 0, 0, size[1], size[0])
            item = resize_frame(Frame(image, K, boxes=frame_boxes), width, height)
            gt = {}
            if stamp in lidar:
                cols, rws, z = (np.concatenate(parts) for parts in zip(*lidar[stamp]))
                gt["depth"] = splat_nearest(cols, rws, z, height, width)
                n_depth += 1
            write_frame(seq, index, item, **gt)
            vehicle_to_world = np.asarray(rows[f"{_IMG}.pose.transform"][i], dtype=np.float64).reshape(4, 4)
            poses.append(vehicle_to_world @ camera_to_vehicle)
        fmt.write_intrinsics(seq, scaled_K)
        fmt.write_poses(seq, np.stack(poses))
        n_frames += len(order)
    train, val = write_splits(out_dir, segments, val_fraction, seed)
    return {"sequences": len(segments), "frames": n_frames, "frames_with_depth": n_depth, "train": len(train),
            "val": len(val)}  # fmt: skip


def prepare_waymo_root(root: Path, out: Path, width: int, height: int, progress: bool = True) -> dict:
    """A root holding the v2 `training/` and `validation/` folders -> `out/prepared` (training) and
    `out/validation` (every segment in val.txt, for the depth evaluation)."""
    root, out = Path(root), Path(out)
    return {
        "training": prepare_waymo(root / "training", out / "prepared", width=width, height=height, progress=progress),
        "validation": prepare_waymo(root / "validation", out / "validation", width=width, height=height,
                                    val_fraction=1.0, progress=progress),
    }  # fmt: skip

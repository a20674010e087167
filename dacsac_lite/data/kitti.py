"""KITTI readers: raw drives (images, Velodyne scans, calibration, LiDAR ground-truth depth), the community's
split files, KITTI odometry and KITTI scene flow 2015, each written to the prepared format (DESIGN §5), and a
whole KITTI root (`KittiRoot`: the parts in one folder, as the full run takes them).

Layouts, as KITTI distributes them (Geiger, Lenz, Stiller, Urtasun, IJRR 2013; Menze & Geiger, CVPR 2015):

```
raw        RAW/<date>/calib_cam_to_cam.txt, calib_velo_to_cam.txt
           RAW/<date>/<date>_drive_<NNNN>_sync/image_0{0,1,2,3}/data/<frame:010d>.png
           RAW/<date>/<date>_drive_<NNNN>_sync/velodyne_points/data/<frame:010d>.bin   (float32 x, y, z, r)
odometry   ROOT/sequences/<NN>/image_2/<frame:06d>.png, ROOT/sequences/<NN>/calib.txt (P0..P3, Tr)
           ROOT/poses/<NN>.txt                                   (cam0-to-world 3x4 per line, sequences 00-10)
scene flow ROOT/training/image_2/<i:06d>_10.png, _11.png; disp_occ_0/, disp_occ_1/, flow_occ/, obj_map/
           (<i:06d>_10.png each); CALIB/training/calib_cam_to_cam/<i:06d>.txt
```

Ground-truth depth from a Velodyne scan follows the devkit chain as Monodepth2's `generate_depth_map`
(Godard et al. 2019, `kitti_utils.py`) implements it: `x_img = P_rect_0c @ R_rect_00 @ [R|T]_velo_to_cam @ x`,
points in front of the Velodyne (`x >= 0`) and of the camera (`z > 0`), pixel = `round(u) - 1` (the devkit's
MATLAB coordinates are 1-based), nearest point per pixel, 0 = no point.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from dacsac_lite.data import format as fmt
from dacsac_lite.data.format import read_image  # the image reader of every layout here: float32 [H,W,3] in [0,1]
from dacsac_lite.data.frame import (
    Frame,
    find_detection_file,
    read_instance_png,
    resize_frame,
    scale_intrinsics,
    splat_nearest,
    with_detections,
    with_mask_boxes,
    write_frame,
    write_splits,
)
from dacsac_lite.data.sceneflow_maps import SceneFlowFrame, read_frame, read_obj_map

# ----------------------------------------------------------------------------------------------
# Calibration
# ----------------------------------------------------------------------------------------------


def read_calib_file(path: Path) -> dict[str, np.ndarray | str]:
    """Read a KITTI `key: v1 v2 ...` calibration file -> {key: float64 array}; `calib_time` stays a string."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"missing KITTI calibration file: {path}")
    data: dict[str, np.ndarray | str] = {}
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        key, sep, value = line.partition(":")
        if not sep:
            raise ValueError(f"malformed calibration file {path}, line {number}: no 'key:' in {line!r}")
        key = key.strip()
        if key == "calib_time":
            data[key] = value.strip()
            continue
        try:
            data[key] = np.array([float(v) for v in value.split()], dtype=np.float64)
        except ValueError as err:
            raise ValueError(f"malformed calibration file {path}, line {number} ({key}): {err}") from err
    return data


def _matrix(data: dict, key: str, shape: tuple[int, int], path: Path) -> np.ndarray:
    """Entry `key` of a parsed calibration file reshaped to `shape` (errors name the file)."""
    if key not in data:
        raise KeyError(f"calibration file {path} has no {key!r}")
    value = np.asarray(data[key])
    if value.size != shape[0] * shape[1]:
        raise ValueError(f"malformed calibration file {path}: {key} has {value.size} values, expected {shape}")
    return value.reshape(shape)


@dataclass(frozen=True)
class KittiCalib:
    """Both calibration files of a KITTI raw date folder (every key as a float64 array, as in the files)."""

    cam_to_cam: dict[str, np.ndarray]
    velo_to_cam: dict[str, np.ndarray]
    calib_dir: Path

    def P_rect(self, cam: int) -> np.ndarray:
        """Rectified projection `P_rect_0<cam>` [3,4] (pixels of the rectified image of that camera)."""
        return _matrix(self.cam_to_cam, f"P_rect_0{cam}", (3, 4), self.calib_dir / "calib_cam_to_cam.txt")

    def R_rect_00(self) -> np.ndarray:
        """Rectifying rotation of camera 0 as a 4x4 transform."""
        T = np.eye(4)
        T[:3, :3] = _matrix(self.cam_to_cam, "R_rect_00", (3, 3), self.calib_dir / "calib_cam_to_cam.txt")
        return T

    def velo_to_cam0(self) -> np.ndarray:
        """`[R|T]` of calib_velo_to_cam.txt as a 4x4 transform (Velodyne -> unrectified camera 0)."""
        path = self.calib_dir / "calib_velo_to_cam.txt"
        T = np.eye(4)
        T[:3, :3] = _matrix(self.velo_to_cam, "R", (3, 3), path)
        T[:3, 3] = _matrix(self.velo_to_cam, "T", (3, 1), path)[:, 0]
        return T

    def image_size(self, cam: int) -> tuple[int, int]:
        """(height, width) of the rectified images of camera `cam` (`S_rect_0<cam>` holds width, height)."""
        width, height = _matrix(self.cam_to_cam, f"S_rect_0{cam}", (1, 2), self.calib_dir / "calib_cam_to_cam.txt")[0]
        return int(height), int(width)

    def velo_to_image(self, cam: int, size: tuple[int, int] | None = None) -> np.ndarray:
        """[3,4] projection Velodyne -> image of camera `cam`: `P_rect @ R_rect_00 @ [R|T]`, optionally
        with rows 0 and 1 scaled to an image resized to `size` = (height, width)."""
        P = self.P_rect(cam)
        if size is not None:
            height, width = self.image_size(cam)
            P = np.diag([size[1] / width, size[0] / height, 1.0]) @ P
        return P @ self.R_rect_00() @ self.velo_to_cam0()


def read_calib(calib_dir: Path) -> KittiCalib:
    """Read `calib_cam_to_cam.txt` and `calib_velo_to_cam.txt` of a KITTI raw date folder."""
    calib_dir = Path(calib_dir)
    return KittiCalib(
        cam_to_cam=read_calib_file(calib_dir / "calib_cam_to_cam.txt"),
        velo_to_cam=read_calib_file(calib_dir / "calib_velo_to_cam.txt"),
        calib_dir=calib_dir,
    )


# ----------------------------------------------------------------------------------------------
# Velodyne and ground-truth depth
# ----------------------------------------------------------------------------------------------


def read_velodyne(path: Path) -> np.ndarray:
    """Read a Velodyne scan `.bin` -> float32 [N,4] (x forward, y left, z up in metres; reflectance)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"missing Velodyne scan: {path}")
    points = np.fromfile(path, dtype=np.float32)
    if points.size == 0 or points.size % 4:
        raise ValueError(f"malformed Velodyne scan {path}: {points.size} floats, expected a non-empty multiple of 4")
    points = points.reshape(-1, 4)
    if not np.isfinite(points).all():
        raise ValueError(f"malformed Velodyne scan {path}: NaN or inf coordinates")
    nonzero = np.flatnonzero(points.any(axis=1))  # a copy cut off and zero-filled ends in points 0 0 0 0
    tail = len(points) - (int(nonzero[-1]) + 1 if len(nonzero) else 0)
    if tail:
        raise ValueError(f"damaged Velodyne scan {path}: its last {tail} of {len(points)} points are all zeros "
                         "(a truncated, zero-filled file?)")
    return points


def depth_from_velodyne(
    points: np.ndarray,
    calib: KittiCalib,
    cam: int = 2,
    size: tuple[int, int] | None = None,
    velodyne_depth: bool = False,
) -> np.ndarray:
    """Devkit projection of a scan [N,4] into camera `cam` -> depth [H,W] float32 (0 = no point).

    size: (height, width) of a resized image (default: the raw image size `S_rect_0<cam>`).
    velodyne_depth: store the Velodyne's forward coordinate x instead of the camera z, as Monodepth2's
    `export_gt_depth.py` does for the Eigen benchmark (`vel_depth=True`).
    """
    points = points[points[:, 0] >= 0]  # devkit: in front of the Velodyne
    P = calib.velo_to_image(cam, size)
    image = np.concatenate([points[:, :3].astype(np.float64), np.ones((len(points), 1))], axis=1) @ P.T
    front = image[:, 2] > 0  # in front of the camera
    image, points = image[front], points[front]
    cols = np.round(image[:, 0] / image[:, 2]).astype(np.int64) - 1
    rows = np.round(image[:, 1] / image[:, 2]).astype(np.int64) - 1
    depth = points[:, 0].astype(np.float64) if velodyne_depth else image[:, 2]
    height, width = size if size is not None else calib.image_size(cam)
    return splat_nearest(cols, rows, depth, height, width)


def gt_depth_from_velodyne(
    calib_dir: Path,
    velo_file: Path,
    cam: int = 2,
    size: tuple[int, int] | None = None,
    velodyne_depth: bool = False,
) -> np.ndarray:
    """Ground-truth depth [H,W] float32 of camera `cam` (raw size, e.g. [375,1242]) from one Velodyne scan."""
    return depth_from_velodyne(read_velodyne(velo_file), read_calib(calib_dir), cam, size, velodyne_depth)


# ----------------------------------------------------------------------------------------------
# Raw drives and the community's split files
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Drive:
    """One `<date>_drive_<NNNN>_sync` folder of KITTI raw."""

    path: Path

    @property
    def name(self) -> str:
        return self.path.name  # e.g. 2011_09_26_drive_0001_sync

    @property
    def scene(self) -> str:
        return self.name.removesuffix("_sync")  # e.g. 2011_09_26_drive_0001, as test_scenes.txt names it

    @property
    def calib_dir(self) -> Path:
        return self.path.parent

    def image_path(self, frame: int, cam: int = 2) -> Path:
        return self.path / f"image_0{cam}" / "data" / f"{frame:010d}.png"

    def velodyne_path(self, frame: int) -> Path:
        return self.path / "velodyne_points" / "data" / f"{frame:010d}.bin"

    def frames(self, cam: int = 2) -> list[int]:
        """Frame numbers of camera `cam`, sorted."""
        folder = self.path / f"image_0{cam}" / "data"
        if not folder.is_dir():
            raise FileNotFoundError(f"missing image folder of a KITTI drive: {folder}")
        return sorted(int(p.stem) for p in folder.glob("*.png") if p.stem.isdigit())


def list_drives(raw_dir: Path) -> list[Drive]:
    """Every `<date>/<date>_drive_*_sync` folder under the KITTI raw root, sorted by name."""
    raw_dir = Path(raw_dir)
    if not raw_dir.is_dir():
        raise FileNotFoundError(f"KITTI raw folder not found: {raw_dir}")
    drives = sorted(raw_dir.glob("*/*_drive_*_sync"))
    if not drives:
        raise FileNotFoundError(f"no <date>/<date>_drive_*_sync folder under {raw_dir}")
    return [Drive(p) for p in drives if p.is_dir()]


def _split_lines(path: Path, fields: int, example: str) -> list[tuple[int, list[str]]]:
    """Non-blank lines of a split file as (line number, fields), each with exactly `fields` fields."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"missing split file: {path}")
    lines = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) != fields:
            raise ValueError(f"malformed split file {path}, line {number}: {line!r} (expected e.g. {example!r})")
        lines.append((number, parts))
    return lines


def _frame_number(path: Path, number: int, text: str) -> int:
    if not text.isdigit():
        raise ValueError(f"malformed split file {path}, line {number}: frame {text!r} is not a number")
    return int(text)


def read_eigen_test_files(path: Path) -> list[tuple[str, int, int]]:
    """`eigen_test_files.txt` (`<date>/<drive>_sync <frame> <l|r>`) -> [(date/drive, frame, camera 2 or 3)]."""
    items = []
    for number, (folder, frame, side) in _split_lines(path, 3, "2011_09_26/2011_09_26_drive_0002_sync 69 l"):
        if side not in ("l", "r") or folder.count("/") != 1:
            raise ValueError(f"malformed split file {path}, line {number}: expected '<date>/<drive> <frame> <l|r>'")
        items.append((folder, _frame_number(path, number, frame), 2 if side == "l" else 3))
    return items


def read_static_frames(path: Path) -> set[tuple[str, int]]:
    """`static_frames.txt` (`<date> <drive>_sync <frame>`) -> {(drive, frame)}."""
    return {
        (drive, _frame_number(path, number, frame))
        for number, (_, drive, frame) in _split_lines(path, 3, "2011_09_26 2011_09_26_drive_0009_sync 0000000386")
    }


def read_test_scenes(path: Path) -> set[str]:
    """`test_scenes.txt` (`<date>_drive_<NNNN>`, one per line) -> {scene}."""
    return {scene for _, (scene,) in _split_lines(path, 1, "2011_09_26_drive_0117")}


def eigen_test_gt(raw_dir: Path, split_file: Path, progress: bool = False) -> list[np.ndarray]:
    """Ground-truth depth [H,W] of every line of `eigen_test_files.txt`, at the raw image size, as
    Monodepth2's `export_gt_depth.py` makes it (Velodyne forward distance as depth, nearest per pixel)."""
    raw_dir = Path(raw_dir)
    calibs: dict[str, KittiCalib] = {}
    depths = []
    for folder, frame, cam in tqdm(read_eigen_test_files(split_file), desc="eigen gt", disable=not progress):
        date = folder.split("/")[0]
        if date not in calibs:
            calibs[date] = read_calib(raw_dir / date)
        points = read_velodyne(Drive(raw_dir / folder).velodyne_path(frame))
        depths.append(depth_from_velodyne(points, calibs[date], cam, velodyne_depth=True))
    return depths


def export_eigen_gt(raw_dir: Path, split_file: Path, out_file: Path, progress: bool = False) -> int:
    """Write the Eigen test ground truth to `out_file` (.npz): `depth_0000` ... [H,W] float32 in split order
    and `files` (the split lines). Returns the number of images."""
    depths = eigen_test_gt(raw_dir, split_file, progress)
    lines = [" ".join(parts) for _, parts in _split_lines(split_file, 3, "")]
    out_file = Path(out_file)
    out_file.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out_file, files=np.array(lines), **{f"depth_{i:04d}": d for i, d in enumerate(depths)})
    return len(depths)


def read_eigen_gt(path: Path) -> tuple[list[np.ndarray], list[str]]:
    """Read a file written by `export_eigen_gt` -> (depth maps [H,W] in split order, split lines)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"missing Eigen ground-truth file: {path}")
    with np.load(path) as data:
        if "files" not in data.files:
            raise ValueError(f"malformed Eigen ground-truth file {path}: no 'files' array")
        files = [str(f) for f in data["files"]]
        keys = [f"depth_{i:04d}" for i in range(len(files))]
        missing = [k for k in keys if k not in data.files]
        if missing:
            raise ValueError(f"malformed Eigen ground-truth file {path}: missing {missing[:3]}")
        return [data[k] for k in keys], files


def prepare_kitti_raw(
    raw_dir: Path,
    out_dir: Path,
    width: int = 832,
    height: int = 256,
    eigen_test: Path | None = None,
    static_frames: Path | None = None,
    test_scenes: Path | None = None,
    detections: Path | None = None,
    min_score: float = 0.0,
    instances: Path | None = None,
    seed: int = 0,
    depth: bool = True,
    val_fraction: float = 0.1,
    progress: bool = True,
) -> dict:
    """KITTI raw -> prepared sequences `<drive>_02` (left colour camera) at `width x height`.

    cam.txt: `P_rect_02[:, :3]` scaled to the prepared size. Drives of `test_scenes` and of `eigen_test`
    are left out; frames of `static_frames` are left out (snippets never span the gap). With `eigen_test`,
    its ground truth is exported to `out_dir/eigen_test_gt.npz`. Boxes: from `detections` (a folder
    mirroring the raw tree: `<date>/<drive>/image_02/data/<frame>.json|.txt`) or tight boxes of
    `instances` (id PNGs mirroring the raw tree). Depth (`gt/<frame>.npz`, where the drive has
    `velodyne_points`): the scan projected at the prepared size.
    """
    if detections is not None and instances is not None:
        raise ValueError("give either detections or instance masks as the box source, not both")
    raw_dir, out_dir = Path(raw_dir), Path(out_dir)
    drives = list_drives(raw_dir)
    excluded = read_test_scenes(test_scenes) if test_scenes else set()
    eigen = read_eigen_test_files(eigen_test) if eigen_test else []
    excluded |= {Path(folder).name.removesuffix("_sync") for folder, _, _ in eigen}
    static = read_static_frames(static_frames) if static_frames else set()
    kept = [d for d in drives if d.scene not in excluded]
    frames = {d.name: [f for f in d.frames(2) if (d.name, f) not in static] for d in kept}
    bar = tqdm(total=sum(map(len, frames.values())), desc="kitti", disable=not progress)
    names = []
    for drive in kept:
        if not frames[drive.name]:
            continue
        calib, seq = read_calib(drive.calib_dir), out_dir / f"{drive.name}_02"
        K, (H, W) = calib.P_rect(2)[:, :3], calib.image_size(2)
        for frame in frames[drive.name]:
            image_path = drive.image_path(frame)
            item = Frame(image=read_image(image_path), K=K)
            if item.image.shape[:2] != (H, W):
                raise ValueError(f"{image_path} is {item.image.shape[:2]}, S_rect_02 says {(H, W)}")
            stem = image_path.relative_to(raw_dir).with_suffix("")
            if detections is not None:
                item = with_detections(item, find_detection_file(detections, stem), min_score)
            if instances is not None:
                item.instance = read_instance_png(Path(instances) / f"{stem}.png")
                item = with_mask_boxes(item)
            gt = {}
            if depth and (drive.path / "velodyne_points").is_dir():
                points = read_velodyne(drive.velodyne_path(frame))
                gt["depth"] = depth_from_velodyne(points, calib, 2, (height, width))
            write_frame(seq, frame, resize_frame(item, width, height), **gt)
            bar.update()
        fmt.write_intrinsics(seq, scale_intrinsics(K, width / W, height / H))
        names.append(seq.name)
    bar.close()
    if not names:
        raise ValueError(f"no frame of {raw_dir} left to prepare (all drives or frames excluded?)")
    n_frames = sum(len(frames[d.name]) for d in kept)
    summary = {"sequences": len(names), "frames": n_frames, "excluded_drives": len(drives) - len(kept)}
    if eigen_test:
        summary["eigen_test_images"] = export_eigen_gt(raw_dir, eigen_test, out_dir / "eigen_test_gt.npz", progress)
    train, val = write_splits(out_dir, names, val_fraction, seed)
    summary.update(train=len(train), val=len(val))
    return summary


# ----------------------------------------------------------------------------------------------
# KITTI odometry
# ----------------------------------------------------------------------------------------------


def read_odometry_poses(path: Path) -> np.ndarray:
    """KITTI odometry ground truth `poses/<NN>.txt` -> camera-0-to-world [N,4,4] (`format.read_pose_file`)."""
    try:
        return fmt.read_pose_file(path)
    except ValueError as err:
        raise ValueError(f"malformed KITTI pose file {path}: {err}") from err


def odometry_cam2_poses(cam0_poses: np.ndarray, P2: np.ndarray) -> np.ndarray:
    """Camera-0 poses [N,4,4] (the odometry ground truth) -> camera-2 poses [N,4,4].

    The rectified cameras share their rotation; `P2 = K [I | b]` gives the offset `X_cam2 = X_cam0 + b`,
    `b = K^-1 P2[:, 3]`, so `T_cam2_to_world = T_cam0_to_world @ [I | -b]`.
    """
    offset = np.eye(4)
    offset[:3, 3] = -np.linalg.solve(P2[:, :3], P2[:, 3])
    return cam0_poses @ offset


def prepare_kitti_odometry(
    root: Path,
    out_dir: Path,
    sequences: tuple[str, ...] | list[str] = ("09", "10"),
    width: int = 832,
    height: int = 256,
    val_fraction: float = 0.0,
    seed: int = 0,
    progress: bool = True,
) -> dict:
    """KITTI odometry sequences -> prepared sequences `odometry_<NN>` (camera 2) at `width x height`,
    with `gt/poses.txt` (camera-2-to-world) where `poses/<NN>.txt` exists (sequences 00-10)."""
    root, out_dir = Path(root), Path(out_dir)
    names, frames = [], 0
    for number in sequences:
        seq_src = root / "sequences" / number
        calib_path = seq_src / "calib.txt"
        P2 = _matrix(read_calib_file(calib_path), "P2", (3, 4), calib_path)
        image_dir = seq_src / "image_2"
        paths = sorted(image_dir.glob("*.png"))
        if not paths:
            raise FileNotFoundError(f"no image of KITTI odometry sequence {number}: {image_dir}/*.png")
        seq = out_dir / f"odometry_{number}"
        for index, path in enumerate(tqdm(paths, desc=f"odometry {number}", disable=not progress)):
            if not path.stem.isdigit() or int(path.stem) != index:
                raise ValueError(f"KITTI odometry frames must be numbered 0, 1, ...: found {path}")
            item = Frame(image=read_image(path), K=P2[:, :3])
            if index == 0:
                h, w = item.image.shape[:2]
                fmt.write_intrinsics(seq, scale_intrinsics(item.K, width / w, height / h))
            write_frame(seq, index, resize_frame(item, width, height))
        pose_path = root / "poses" / f"{number}.txt"
        if pose_path.is_file():
            poses = read_odometry_poses(pose_path)
            if len(poses) != len(paths):
                raise ValueError(f"{pose_path} has {len(poses)} poses for {len(paths)} images")
            fmt.write_poses(seq, odometry_cam2_poses(poses, P2))
        names.append(seq.name)
        frames += len(paths)
    train, val = write_splits(out_dir, names, val_fraction, seed)
    return {"sequences": len(names), "frames": frames, "train": len(train), "val": len(val)}


# ----------------------------------------------------------------------------------------------
# KITTI scene flow 2015
# ----------------------------------------------------------------------------------------------


@dataclass
class SceneFlowSample:
    """One KITTI 2015 training frame: the image pair, its ground truth (`sceneflow_maps`), obj_map, K."""

    image_10: np.ndarray  # [H,W,3] float32, frame t
    image_11: np.ndarray  # [H,W,3] float32, frame t+1
    gt: SceneFlowFrame  # disp_occ_0 (D1), disp_occ_1 (D2), flow_occ (Fl), with valid masks
    obj_map: np.ndarray  # [H,W] int32, 0 = background, > 0 = object
    K: np.ndarray | None  # [3,3] `P_rect_02[:, :3]` of the calibration file, None without calib_root


def sceneflow_indices(root: Path) -> list[int]:
    """Frame indices of `root/training/image_2/<i:06d>_10.png`, sorted."""
    folder = Path(root) / "training" / "image_2"
    indices = sorted(int(p.name[:6]) for p in folder.glob("*_10.png") if p.name[:6].isdigit())
    if not indices:
        raise FileNotFoundError(f"no KITTI scene flow image: {folder}/<i:06d>_10.png")
    return indices


def read_sceneflow_calib(calib_root: Path, index: int) -> np.ndarray:
    """`calib_root/training/calib_cam_to_cam/<i:06d>.txt` -> K [3,3] (`P_rect_02[:, :3]`)."""
    path = Path(calib_root) / "training" / "calib_cam_to_cam" / f"{index:06d}.txt"
    return _matrix(read_calib_file(path), "P_rect_02", (3, 4), path)[:, :3]


def read_sceneflow_sample(root: Path, index: int, calib_root: Path | None = None, kind: str = "occ") -> SceneFlowSample:
    """Frame `index` of KITTI scene flow 2015 `training/` (ground truth `kind` "occ" or "noc")."""
    if kind not in ("occ", "noc"):
        raise ValueError(f"kind must be 'occ' or 'noc', got {kind!r}")
    folder, name = Path(root) / "training", f"{index:06d}_10.png"
    gt = read_frame(folder / f"disp_{kind}_0" / name, folder / f"disp_{kind}_1" / name,
                    folder / f"flow_{kind}" / name)  # fmt: skip
    image_10 = read_image(folder / "image_2" / name)
    image_11 = read_image(folder / "image_2" / f"{index:06d}_11.png")
    obj_map = read_obj_map(folder / "obj_map" / name)
    for what, array in (("image_11", image_11), ("obj_map", obj_map), ("disp_0", gt.disp0)):
        if array.shape[:2] != image_10.shape[:2]:
            raise ValueError(f"{what} of KITTI scene flow frame {index} is {array.shape[:2]}, "
                             f"image_2/{name} is {image_10.shape[:2]}")  # fmt: skip
    K = read_sceneflow_calib(calib_root, index) if calib_root is not None else None
    return SceneFlowSample(image_10, image_11, gt, obj_map, K)


def prepare_kitti_sceneflow(
    root: Path,
    out_dir: Path,
    calib_root: Path,
    width: int = 832,
    height: int = 256,
    val_fraction: float = 1.0,
    seed: int = 0,
    progress: bool = True,
) -> dict:
    """KITTI scene flow 2015 `training/` -> prepared two-frame sequences `sceneflow_<i:06d>` (frames 0 = `_10`,
    1 = `_11`) at `width x height`; frame 0 carries obj_map as `instance` and its tight boxes. The disparity and
    flow ground truth stays at the native size, for `read_sceneflow_sample` and `eval.sceneflow`."""
    if calib_root is None:
        raise ValueError("KITTI scene flow needs the calibration (data_scene_flow_calib) for cam.txt")
    root, out_dir = Path(root), Path(out_dir)
    names = []
    for index in tqdm(sceneflow_indices(root), desc="kitti scene flow", disable=not progress):
        sample = read_sceneflow_sample(root, index, calib_root)
        seq = out_dir / f"sceneflow_{index:06d}"
        first = resize_frame(with_mask_boxes(Frame(sample.image_10, sample.K, instance=sample.obj_map)), width, height)
        write_frame(seq, 0, first)
        write_frame(seq, 1, resize_frame(Frame(sample.image_11, sample.K), width, height))
        fmt.write_intrinsics(seq, first.K)
        names.append(seq.name)
    train, val = write_splits(out_dir, names, val_fraction, seed)
    return {"sequences": len(names), "frames": 2 * len(names), "train": len(train), "val": len(val)}


# ----------------------------------------------------------------------------------------------
# A KITTI root: every part in the folder its distributor ships it as (the full run's input)
# ----------------------------------------------------------------------------------------------

ODOMETRY_SEQUENCES = ("09", "10")  # the test sequences of Tables 7 and 8


@dataclass(frozen=True)
class KittiRoot:
    """Where the parts of a KITTI root are; None = not there. Optional parts add tables to the full run:

    ```
    ROOT/raw/<date>/...                      KITTI raw; or ROOT itself is the raw root
    ROOT/splits/eigen_test_files.txt         Eigen test split (+ static_frames.txt, test_scenes.txt)
    ROOT/instances/ or ROOT/detections/      optional box source of the raw frames (configs/splits/README.md)
    ROOT/scene_flow/training/, ROOT/scene_flow_calib/training/   optional: Tables 4, 5 (KITTI 2015)
    ROOT/odometry/sequences/, ROOT/odometry/poses/               optional: Tables 7, 8 (sequences 09, 10)
    ```
    """

    raw: Path
    eigen_test: Path | None
    static_frames: Path | None
    test_scenes: Path | None
    instances: Path | None
    detections: Path | None
    scene_flow: Path | None
    scene_flow_calib: Path | None
    odometry: Path | None

    @classmethod
    def find(cls, root: Path) -> KittiRoot:
        root = Path(root)
        if not root.is_dir():
            raise FileNotFoundError(f"KITTI root not found: {root}")

        def part(*names: str) -> Path | None:
            path = root.joinpath(*names)
            return path if path.exists() else None

        return cls(raw=part("raw") or root, eigen_test=part("splits", "eigen_test_files.txt"),
                   static_frames=part("splits", "static_frames.txt"), test_scenes=part("splits", "test_scenes.txt"),
                   instances=part("instances"), detections=part("detections"), scene_flow=part("scene_flow"),
                   scene_flow_calib=part("scene_flow_calib"), odometry=part("odometry"))  # fmt: skip


def prepare_kitti_root(root: Path, out: Path, width: int, height: int, progress: bool = True) -> dict:
    """A `KittiRoot` -> `out/prepared` (raw minus the Eigen test drives) and, where present, `out/scene_flow`
    (KITTI 2015) and `out/odometry` (sequences 09, 10), each at `width x height`."""
    src, out = KittiRoot.find(root), Path(out)
    summary = {"raw": prepare_kitti_raw(
        src.raw, out / "prepared", width=width, height=height, eigen_test=src.eigen_test,
        static_frames=src.static_frames, test_scenes=src.test_scenes, instances=src.instances,
        detections=src.detections, progress=progress,
    )}  # fmt: skip
    if src.scene_flow is not None and src.scene_flow_calib is not None:
        summary["scene_flow"] = prepare_kitti_sceneflow(src.scene_flow, out / "scene_flow", src.scene_flow_calib,
                                                        width=width, height=height, progress=progress)  # fmt: skip
    if src.odometry is not None:
        numbers = [n for n in ODOMETRY_SEQUENCES if (src.odometry / "sequences" / n).is_dir()]
        if numbers:
            summary["odometry"] = prepare_kitti_odometry(src.odometry, out / "odometry", sequences=numbers,
                                                         width=width, height=height, progress=progress)  # fmt: skip
    return summary


def all_frames_split(raw: Path, path: Path) -> Path:
    """Write every left-camera frame of a raw root as an Eigen-format split file (`<date>/<drive> <frame> l`)."""
    lines = [f"{d.calib_dir.name}/{d.name} {f:010d} l\n" for d in list_drives(raw) for f in d.frames(2)]
    path.write_text("".join(lines))
    return path


def eigen_test_frames(raw_dir: Path, split_file: Path) -> list[Frame]:
    """The source frame (image, K = `P_rect[:, :3]` of its camera) of every line of an Eigen-format split file."""
    raw_dir = Path(raw_dir)
    calibs: dict[str, KittiCalib] = {}
    frames = []
    for folder, frame, cam in read_eigen_test_files(split_file):
        date = folder.split("/")[0]
        calibs.setdefault(date, read_calib(raw_dir / date))
        image = read_image(Drive(raw_dir / folder).image_path(frame, cam))
        frames.append(Frame(image, calibs[date].P_rect(cam)[:, :3]))
    return frames

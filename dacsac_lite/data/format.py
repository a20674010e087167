"""The prepared-sequence format (DESIGN §5): one folder per sequence, written by every reader.

```
root/
  train.txt, val.txt                 sequence names, one per line
  <sequence>/
    000000.png, 000001.png, ...      RGB frames, uint8
    cam.txt                          3x3 intrinsics K in pixels of those frames
    boxes/000000.json, ...           optional: list of [x1, y1, x2, y2] in pixels (half-open)
    gt/                              optional ground truth, where the source has it
      000000.npz, ...                per frame: any of `depth` [H,W] float32 (0 = unknown),
                                     `instance` [H,W] int32 (0 = no object), `flow` [2,H,W]
                                     float32 (to the next frame), `residual` [3,H,W] float32
                                     (object motion, see `data.synthetic`), `moving` [H,W] bool
      poses.txt                      optional: camera-to-world 3x4 per frame (KITTI pose format)
```

Frames are named by a zero-padded integer index (`FRAME_DIGITS`). These helpers are the only
code that touches the layout, so readers, the synthetic world and the dataset stay in step.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

FRAME_DIGITS = 6


def frame_name(index: int) -> str:
    """File stem of frame `index`, e.g. 7 -> '000007'."""
    return f"{index:0{FRAME_DIGITS}d}"


def _require(path: Path) -> Path:
    if not path.exists():
        raise FileNotFoundError(f"missing file of the prepared format: {path}")
    return path


def write_image(path: Path, image: np.ndarray) -> None:
    """Write an RGB image: uint8 [H,W,3] or float [H,W,3] in [0,1]."""
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image must be [H,W,3], got {image.shape}")
    if image.dtype != np.uint8:
        image = np.clip(np.rint(image * 255.0), 0, 255).astype(np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write image {path}")


def read_image(path: Path) -> np.ndarray:
    """Read an RGB image as float32 [H,W,3] in [0,1]."""
    bgr = cv2.imread(str(_require(Path(path))), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"not a readable image: {path}")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB).astype(np.float32) / 255.0


def write_intrinsics(seq_dir: Path, K: np.ndarray) -> None:
    """Write `cam.txt` (3x3)."""
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"K must be 3x3, got {K.shape}")
    seq_dir.mkdir(parents=True, exist_ok=True)
    np.savetxt(seq_dir / "cam.txt", K, fmt="%.8f")


def read_intrinsics(seq_dir: Path) -> np.ndarray:
    """Read `cam.txt` as float32 [3,3]."""
    path = _require(Path(seq_dir) / "cam.txt")
    try:
        K = np.loadtxt(path, dtype=np.float64).reshape(3, 3)
    except ValueError as err:
        raise ValueError(f"malformed intrinsics file {path}: {err}") from err
    return K.astype(np.float32)


def write_boxes(seq_dir: Path, index: int, boxes: np.ndarray) -> None:
    """Write `boxes/<frame>.json` from [N,4] (x1, y1, x2, y2)."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    path = seq_dir / "boxes" / f"{frame_name(index)}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps([[round(float(c), 3) for c in b] for b in boxes]))


def read_boxes(seq_dir: Path, index: int) -> np.ndarray:
    """Read the boxes of a frame as float32 [N,4]; no file means no boxes ([0,4])."""
    path = Path(seq_dir) / "boxes" / f"{frame_name(index)}.json"
    if not path.exists():
        return np.zeros((0, 4), dtype=np.float32)
    try:
        boxes = np.asarray(json.loads(path.read_text()), dtype=np.float32).reshape(-1, 4)
    except (ValueError, json.JSONDecodeError) as err:
        raise ValueError(f"malformed box file {path}: {err}") from err
    return boxes


def write_gt(seq_dir: Path, index: int, **arrays: np.ndarray) -> None:
    """Write `gt/<frame>.npz` holding the given arrays (compressed)."""
    path = seq_dir / "gt" / f"{frame_name(index)}.npz"
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)


def read_gt(seq_dir: Path, index: int) -> dict[str, np.ndarray]:
    """Read `gt/<frame>.npz` as a dict; no file means no ground truth ({})."""
    path = Path(seq_dir) / "gt" / f"{frame_name(index)}.npz"
    if not path.exists():
        return {}
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


def check_poses(name: str, poses: np.ndarray) -> np.ndarray:
    """`poses` as float64 [N,4,4]; ValueError naming `name` for another shape or a NaN / inf entry."""
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"{name} must be [N,4,4], got {list(poses.shape)}")
    if not np.isfinite(poses).all():
        raise ValueError(f"{name} contains NaN or inf")
    return poses


def write_pose_file(path: Path, cam_to_world: np.ndarray) -> None:
    """Write [N,4,4] camera-to-world poses as a KITTI pose file: one row-major 3x4 matrix per line."""
    cam_to_world = check_poses(f"poses for {path}", cam_to_world)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, cam_to_world[:, :3, :4].reshape(-1, 12), fmt="%.12e")


def read_pose_file(path: Path) -> np.ndarray:
    """KITTI pose file (12 numbers per line, row-major 3x4 camera-to-world) -> [N,4,4] float64."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"missing pose file: {path}")
    rows = np.loadtxt(path, dtype=np.float64, ndmin=2)
    if rows.shape[1] != 12:
        raise ValueError(f"malformed pose file {path}: expected 12 numbers per line, got {rows.shape[1]}")
    poses = np.tile(np.eye(4), (rows.shape[0], 1, 1))
    poses[:, :3, :4] = rows.reshape(-1, 3, 4)
    return poses


def write_poses(seq_dir: Path, cam_to_world: np.ndarray) -> None:
    """Write `gt/poses.txt` of a sequence (KITTI pose format, `write_pose_file`)."""
    write_pose_file(Path(seq_dir) / "gt" / "poses.txt", cam_to_world)


def read_poses(seq_dir: Path) -> np.ndarray | None:
    """Read `gt/poses.txt` as float64 [N,4,4], or None where the sequence has no poses."""
    path = Path(seq_dir) / "gt" / "poses.txt"
    return read_pose_file(path) if path.exists() else None


def list_frames(seq_dir: Path) -> list[int]:
    """Indices of the frames of a sequence, sorted."""
    seq_dir = Path(seq_dir)
    if not seq_dir.is_dir():
        raise FileNotFoundError(f"sequence folder not found: {seq_dir}")
    return sorted(int(p.stem) for p in seq_dir.glob("*.png") if p.stem.isdigit())


def write_split(root: Path, name: str, sequences: list[str]) -> None:
    """Write `root/<name>.txt` (e.g. train, val) listing sequence names."""
    root.mkdir(parents=True, exist_ok=True)
    (root / f"{name}.txt").write_text("".join(f"{s}\n" for s in sequences))


def read_split(root: Path, name: str) -> list[str]:
    """Read `root/<name>.txt` as a list of sequence names."""
    path = _require(Path(root) / f"{name}.txt")
    return [line.strip() for line in path.read_text().splitlines() if line.strip()]

"""KITTI scene flow 2015 maps: the devkit's PNG codecs, one frame's maps (`SceneFlowFrame`), and the maps of a
moving scene (the disparity of a depth, the depth and flow of the moved points).

Formats of the KITTI 2015 devkit (Menze & Geiger 2015; `io_disp.h`, `io_flow.h`):

- Disparity PNG: 1 channel uint16, `d = value / 256`, value 0 = invalid. Writing truncates
  `max(d * 256, 1)` to uint16, so a valid pixel never becomes invalid.
- Flow PNG: 3 channels uint16 (R = u, G = v, B = valid), `f = (value - 2^15) / 64`, B = 0 invalid (its u, v
  are read as 0). Writing truncates `clip(f * 64 + 2^15, 0, 65535)`; invalid pixels are written as (0, 0, 0).
- `obj_map` PNG: 0 = background, > 0 = foreground (an object index).

Disparity = `f * b / z` with the focal length `f = K[0,0]` (pixels) and the KITTI baseline `b = 0.54 m`. The
readers (`data.kitti`), the fixtures (`data.fixtures`) and the evaluation (`eval.sceneflow`) share these.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from dacsac_lite import geometry
from dacsac_lite.data.frame import read_instance_png

KITTI_BASELINE = 0.54  # metres, KITTI stereo rig


# ----------------------------------------------------------------------------------------------
# PNG formats
# ----------------------------------------------------------------------------------------------


def _read_png16(path: Path, channels: int) -> np.ndarray:
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"missing KITTI PNG: {path}")
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ValueError(f"not a readable PNG: {path}")
    if image.dtype != np.uint16 or (image.ndim == 2) != (channels == 1):
        raise ValueError(f"{path} must be a {channels}-channel 16-bit PNG, got {image.dtype} {image.shape}")
    return image


def _write_png(path: Path, image: np.ndarray) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), image):
        raise OSError(f"could not write PNG {path}")


def read_disparity_png(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """KITTI disparity PNG -> (disparity float32 [H,W] with 0 where invalid, valid bool [H,W])."""
    raw = _read_png16(path, 1)
    valid = raw > 0
    return np.where(valid, raw.astype(np.float32) / 256.0, np.float32(0.0)), valid


def write_disparity_png(path: Path, disp: np.ndarray, valid: np.ndarray | None = None) -> None:
    """Write disparity [H,W] (valid defaults to `disp > 0`) in the KITTI format."""
    disp = np.asarray(disp, dtype=np.float64)
    if disp.ndim != 2:
        raise ValueError(f"disparity must be [H,W], got {disp.shape}")
    valid = disp > 0 if valid is None else np.asarray(valid, dtype=bool)
    if not np.isfinite(disp[valid]).all():
        raise ValueError("valid disparities must be finite")
    raw = np.where(valid, np.clip(disp * 256.0, 1.0, 65535.0), 0.0)
    _write_png(path, raw.astype(np.uint16))


def read_flow_png(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """KITTI flow PNG -> (flow float32 [2,H,W] as (u, v), 0 where invalid; valid bool [H,W])."""
    raw = _read_png16(path, 3)  # OpenCV order: B = valid, G = v, R = u
    valid = raw[..., 0] > 0
    flow = (np.stack([raw[..., 2], raw[..., 1]]).astype(np.float32) - 32768.0) / 64.0
    return np.where(valid, flow, np.float32(0.0)), valid


def write_flow_png(path: Path, flow: np.ndarray, valid: np.ndarray | None = None) -> None:
    """Write flow [2,H,W] (u, v) with valid [H,W] (default: every pixel) in the KITTI format."""
    flow = np.asarray(flow, dtype=np.float64)
    if flow.ndim != 3 or flow.shape[0] != 2:
        raise ValueError(f"flow must be [2,H,W], got {flow.shape}")
    valid = np.ones(flow.shape[1:], dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    if not np.isfinite(flow[:, valid]).all():
        raise ValueError("valid flow vectors must be finite")
    uv = np.where(valid, np.clip(flow * 64.0 + 32768.0, 0.0, 65535.0), 0.0)
    _write_png(path, np.stack([valid.astype(np.float64), uv[1], uv[0]], axis=-1).astype(np.uint16))


def read_obj_map(path: Path) -> np.ndarray:
    """KITTI `obj_map` PNG -> int32 [H,W] (0 = background, > 0 = object): an instance-id PNG."""
    return read_instance_png(path)


# ----------------------------------------------------------------------------------------------
# One frame's maps
# ----------------------------------------------------------------------------------------------


@dataclass
class SceneFlowFrame:
    """One frame's KITTI maps: disp0 [H,W] (D1), disp1 [H,W] (D2), flow [2,H,W] (Fl) and their valid masks."""

    disp0: np.ndarray
    disp0_valid: np.ndarray
    disp1: np.ndarray
    disp1_valid: np.ndarray
    flow: np.ndarray
    flow_valid: np.ndarray

    def __post_init__(self) -> None:
        if np.ndim(self.disp0) != 2:
            raise ValueError(f"disp0 must be [H,W], got shape {list(np.shape(self.disp0))}")
        H, W = np.shape(self.disp0)
        shapes = {
            "disp0_valid": (self.disp0_valid, (H, W)),
            "disp1": (self.disp1, (H, W)),
            "disp1_valid": (self.disp1_valid, (H, W)),
            "flow": (self.flow, (2, H, W)),
            "flow_valid": (self.flow_valid, (H, W)),
        }
        for name, (array, shape) in shapes.items():
            if np.shape(array) != shape:
                raise ValueError(f"{name} must have shape {list(shape)}, got {list(np.shape(array))}")


def read_frame(disp0: Path, disp1: Path, flow: Path) -> SceneFlowFrame:
    """Read the three KITTI PNGs of one frame."""
    d0, v0 = read_disparity_png(disp0)
    d1, v1 = read_disparity_png(disp1)
    f, vf = read_flow_png(flow)
    return SceneFlowFrame(d0, v0, d1, v1, f, vf)


def write_frame(folder: Path, name: str, frame: SceneFlowFrame) -> None:
    """Write a frame as `folder/disp_0/<name>`, `folder/disp_1/<name>`, `folder/flow/<name>` (a KITTI submission)."""
    folder = Path(folder)
    write_disparity_png(folder / "disp_0" / name, frame.disp0, frame.disp0_valid)
    write_disparity_png(folder / "disp_1" / name, frame.disp1, frame.disp1_valid)
    write_flow_png(folder / "flow" / name, frame.flow, frame.flow_valid)


# ----------------------------------------------------------------------------------------------
# The maps of a moving scene
# ----------------------------------------------------------------------------------------------


def depth_to_disparity(depth: np.ndarray, focal: float, baseline: float = KITTI_BASELINE) -> np.ndarray:
    """Stereo disparity `f * b / z` in pixels of depth [...] (metres), focal length f in pixels."""
    depth = np.asarray(depth, dtype=np.float64)
    with np.errstate(divide="ignore"):
        return np.where(depth > 0, focal * baseline / depth, 0.0)


def motion_to_scene_flow(
    depth: torch.Tensor, T_t_to_t1: torch.Tensor, K: torch.Tensor, residual: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Moved points of frame t: depth [B,1,H,W], T [B,4,4], K [B,3,3], residual [B,3,H,W] -> (z_{t+1} [B,1,H,W], flow [B,2,H,W]).

    `X_{t+1} = R X_t + t + t_res(p)` (DESIGN §2, the stage-2 motion); z_{t+1} is its depth in camera t+1 and
    the flow is `K X_{t+1} / z_{t+1} - p`.
    """
    points = geometry.transform_points(T_t_to_t1, geometry.backproject(depth, K))
    if residual is not None:
        points = points + residual
    pixels, z = geometry.project(points, K)
    B, _, H, W = depth.shape
    v, u = torch.meshgrid(
        torch.arange(H, dtype=depth.dtype, device=depth.device),
        torch.arange(W, dtype=depth.dtype, device=depth.device),
        indexing="ij",
    )
    return z, pixels - torch.stack([u, v])[None]

"""KITTI Scene Flow 2015: D1 / D2 / Fl / SF outlier rates (Table 4) and the monocular conversion.

Everything follows the KITTI 2015 devkit (Menze & Geiger 2015; `evaluate_scene_flow.cpp`); its PNG formats and
one frame's maps (`SceneFlowFrame`) are `data.sceneflow_maps`:

- Outlier: error > 3 px and error / |gt| > 5 %. Disparity error `|d_gt - d_est|`; flow error is the end-point
  error, relative to the ground-truth flow magnitude. SF outlier: outlier in D1 or D2 or Fl, counted where all
  three ground truths are valid. Rates are counted over valid ground-truth pixels, `bg` where obj_map == 0,
  `fg` where obj_map > 0; counts are summed over all images before dividing (by max(count, 1)).
- Before counting, missing (invalid) estimates are filled by the devkit's `interpolateBackground`: each gap
  inside a row takes the smaller of its two neighbours, row ends are extended, then column ends.

Monocular conversion (`frame_from_motion`): the model gives depth at t, the motion `T_{t->t+1}` and the residual
translation; D1 is the disparity of the depth at t, D2 the disparity of the moved point `X_{t+1}` seen from
camera t+1 (on the pixel grid of frame t, like `disp_occ_1`), Fl the optical flow of the moved points. Disparity
= `f * b / z` with the focal length `f = K[0,0]` (pixels) and the KITTI baseline `b = 0.54 m`. A monocular
model knows depth only up to scale, so -- as monocular methods do -- both disparities are multiplied by one
per-image median ratio `median(gt_d1) / median(est_d1)` over the pixels with valid ground-truth D1 (the flow is
scale-free: scaling depth and translation together leaves the projections unchanged).

Folder layout for `evaluate_folders` (the CLI): predictions `disp_0/`, `disp_1/`, `flow/` of KITTI PNGs named
like the ground truth (`000000_10.png`), against the KITTI 2015 `training/` folder with `disp_occ_0/`,
`disp_occ_1/`, `flow_occ/`, `obj_map/` (or the `noc` variants).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from dacsac_lite.data.sceneflow_maps import (
    KITTI_BASELINE,
    SceneFlowFrame,
    depth_to_disparity,
    motion_to_scene_flow,
    read_frame,
    read_obj_map,
)

ABS_THRESH = 3.0
REL_THRESH = 0.05
INVALID_DISPARITY = -1.0  # the devkit's value of an invalid disparity


# ----------------------------------------------------------------------------------------------
# The devkit's outlier counting
# ----------------------------------------------------------------------------------------------


def is_outlier(error: np.ndarray, magnitude: np.ndarray) -> np.ndarray:
    """KITTI outlier: `error > 3 px and error / |magnitude| > 5 %` (elementwise, bool)."""
    error, magnitude = np.asarray(error, dtype=np.float64), np.abs(np.asarray(magnitude, dtype=np.float64))
    with np.errstate(divide="ignore", invalid="ignore"):
        return (error > ABS_THRESH) & (error / magnitude > REL_THRESH)


def interpolate_background(values: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The devkit's `interpolateBackground` of values [C,H,W] with valid [H,W] -> (filled values, filled valid).

    Rows: every gap between two valid pixels takes the per-channel minimum of its two neighbours, the row's
    leading and trailing gaps copy the nearest valid pixel. Columns: leading and trailing gaps copy the nearest
    valid pixel (rows that are still empty between valid rows stay invalid, as in the devkit).
    """
    values, valid = np.array(values, dtype=np.float64), np.array(valid, dtype=bool)
    if values.ndim != 3 or valid.shape != values.shape[1:]:
        raise ValueError(f"values must be [C,H,W] and valid [H,W], got {values.shape} and {valid.shape}")
    H, W = valid.shape
    for v in range(H):
        cols = np.flatnonzero(valid[v])
        if cols.size == 0:
            continue
        for a, b in zip(cols[:-1], cols[1:]):
            if b - a > 1:
                values[:, v, a + 1 : b] = np.minimum(values[:, v, a], values[:, v, b])[:, None]
        values[:, v, : cols[0]] = values[:, v, cols[0], None]
        values[:, v, cols[-1] + 1 :] = values[:, v, cols[-1], None]
        valid[v] = True
    rows = np.flatnonzero(valid.any(axis=1))
    if rows.size:
        values[:, : rows[0]] = values[:, rows[0], None]
        values[:, rows[-1] + 1 :] = values[:, rows[-1], None]
        valid[: rows[0]] = True
        valid[rows[-1] + 1 :] = True
    return values, valid


@dataclass
class OutlierCounts:
    """Outlier and pixel counts for bg / fg / all, summed over images like the devkit's accumulators."""

    outliers: dict[str, int] = field(default_factory=lambda: {"bg": 0, "fg": 0, "all": 0})
    pixels: dict[str, int] = field(default_factory=lambda: {"bg": 0, "fg": 0, "all": 0})

    def add(self, outlier: np.ndarray, evaluated: np.ndarray, obj_map: np.ndarray) -> None:
        """Count the outliers [H,W] among the evaluated pixels [H,W], split by obj_map [H,W]."""
        regions = {"bg": evaluated & (obj_map == 0), "fg": evaluated & (obj_map > 0), "all": evaluated}
        for key, region in regions.items():
            self.outliers[key] += int((outlier & region).sum())
            self.pixels[key] += int(region.sum())

    def rates(self) -> dict[str, float]:
        """Outlier rates in percent, `100 * outliers / max(pixels, 1)` as the devkit prints them."""
        return {k: 100.0 * self.outliers[k] / max(self.pixels[k], 1) for k in ("bg", "fg", "all")}


def _interpolated_disparity(disp: np.ndarray, valid: np.ndarray) -> np.ndarray:
    filled, _ = interpolate_background(np.where(valid, disp, INVALID_DISPARITY)[None], valid)
    return filled[0]


def outlier_maps(gt: SceneFlowFrame, est: SceneFlowFrame) -> dict[str, np.ndarray]:
    """Per-pixel outliers bool [H,W] of D1, D2, Fl and SF (estimates interpolated as the devkit does)."""
    d0 = _interpolated_disparity(est.disp0, est.disp0_valid)
    d1 = _interpolated_disparity(est.disp1, est.disp1_valid)
    flow, _ = interpolate_background(np.where(est.flow_valid, est.flow, 0.0), est.flow_valid)
    out = {
        "d1": is_outlier(np.abs(gt.disp0 - d0), gt.disp0),
        "d2": is_outlier(np.abs(gt.disp1 - d1), gt.disp1),
        "fl": is_outlier(np.linalg.norm(gt.flow - flow, axis=0), np.linalg.norm(gt.flow, axis=0)),
    }
    out["sf"] = out["d1"] | out["d2"] | out["fl"]
    return out


def count_outliers(
    gt: SceneFlowFrame, est: SceneFlowFrame, obj_map: np.ndarray, totals: dict[str, OutlierCounts] | None = None
) -> dict[str, OutlierCounts]:
    """Add one frame's D1, D2, Fl, SF counts (bg / fg / all) to `totals` (new counts when None) and return them."""
    obj_map = np.asarray(obj_map)
    if obj_map.shape != np.shape(gt.disp0):
        raise ValueError(f"obj_map must be [H,W] like the ground truth, got {obj_map.shape}")
    totals = {k: OutlierCounts() for k in ("d1", "d2", "fl", "sf")} if totals is None else totals
    outliers = outlier_maps(gt, est)
    evaluated = {
        "d1": gt.disp0_valid,
        "d2": gt.disp1_valid,
        "fl": gt.flow_valid,
        "sf": gt.disp0_valid & gt.disp1_valid & gt.flow_valid,
    }
    for key, counts in totals.items():
        counts.add(outliers[key], evaluated[key], obj_map)
    return totals


def evaluate_scene_flow(frames: list[tuple[SceneFlowFrame, SceneFlowFrame, np.ndarray]]) -> dict[str, dict[str, float]]:
    """Outlier rates (%) of D1, D2, Fl, SF for bg / fg / all over (gt, est, obj_map) triples, counts summed."""
    if not frames:
        raise ValueError("no frames to evaluate")
    totals = None
    for gt, est, obj_map in frames:
        totals = count_outliers(gt, est, obj_map, totals)
    return {key: counts.rates() for key, counts in totals.items()}


# ----------------------------------------------------------------------------------------------
# Folders of KITTI PNGs
# ----------------------------------------------------------------------------------------------


def evaluate_folders(pred_dir: Path, gt_dir: Path, kind: str = "occ") -> dict[str, dict[str, float]]:
    """Evaluate `pred_dir/{disp_0,disp_1,flow}/*.png` against a KITTI 2015 training folder (`kind` occ or noc)."""
    if kind not in ("occ", "noc"):
        raise ValueError(f"kind must be 'occ' or 'noc', got {kind!r}")
    pred_dir, gt_dir = Path(pred_dir), Path(gt_dir)
    names = sorted(p.name for p in (gt_dir / "obj_map").glob("*.png"))
    if not names:
        raise FileNotFoundError(f"no ground-truth object maps found in {gt_dir / 'obj_map'}")
    frames = []
    for name in names:
        gt = read_frame(gt_dir / f"disp_{kind}_0" / name, gt_dir / f"disp_{kind}_1" / name, gt_dir / f"flow_{kind}" / name)
        est = read_frame(pred_dir / "disp_0" / name, pred_dir / "disp_1" / name, pred_dir / "flow" / name)
        if np.shape(est.disp0) != np.shape(gt.disp0):
            raise ValueError(f"{name}: prediction is {np.shape(est.disp0)}, ground truth {np.shape(gt.disp0)}")
        frames.append((gt, est, read_obj_map(gt_dir / "obj_map" / name)))
    return evaluate_scene_flow(frames)


# ----------------------------------------------------------------------------------------------
# From the model's outputs to KITTI maps
# ----------------------------------------------------------------------------------------------


def disparity_scale(gt_disp: np.ndarray, gt_valid: np.ndarray, est_disp: np.ndarray) -> float:
    """Monocular scale of the disparities: `median(gt) / median(est)` over valid gt pixels with est > 0."""
    pixels = np.asarray(gt_valid, dtype=bool) & (np.asarray(est_disp) > 0)
    if not pixels.any():
        raise ValueError("no pixel with both a valid ground-truth and a positive estimated disparity")
    return float(np.median(np.asarray(gt_disp)[pixels]) / np.median(np.asarray(est_disp)[pixels]))


def frame_from_motion(
    depth: torch.Tensor,
    T_t_to_t1: torch.Tensor,
    K: torch.Tensor,
    residual: torch.Tensor | None,
    gt_disp0: np.ndarray,
    gt_disp0_valid: np.ndarray,
    baseline: float = KITTI_BASELINE,
) -> tuple[SceneFlowFrame, float]:
    """The KITTI maps of one image from the model's outputs (batch of 1), median-scaled against gt D1 -> (frame, scale)."""
    if depth.shape[0] != 1:
        raise ValueError(f"frame_from_motion takes one image (batch 1), got batch {depth.shape[0]}")
    with torch.no_grad():
        z1, flow = motion_to_scene_flow(depth, T_t_to_t1, K, residual)
    focal = float(K[0, 0, 0])
    z0 = depth[0, 0].detach().double().cpu().numpy()
    z1 = z1[0, 0].double().cpu().numpy()
    front = z1 > 1e-3  # the moved point must stay in front of camera t+1
    disp0 = depth_to_disparity(z0, focal, baseline)
    disp1 = depth_to_disparity(np.where(front, z1, 0.0), focal, baseline)
    scale = disparity_scale(gt_disp0, gt_disp0_valid, disp0)
    frame = SceneFlowFrame(
        disp0=disp0 * scale,
        disp0_valid=np.ones_like(front),
        disp1=disp1 * scale,
        disp1_valid=front,
        flow=flow[0].double().cpu().numpy(),
        flow_valid=front,
    )
    return frame, scale

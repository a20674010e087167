"""Visual odometry metrics of Tables 7 and 8: snippet ATE (SfMLearner) and the KITTI devkit's t_err / r_err.

Poses are camera-to-world 4x4 matrices (KITTI pose files: one row-major 3x4 per line), float64 numpy arrays
`[N,4,4]`. Relative motions follow DESIGN §2: `T_{i->i+1}` maps camera-i points to camera-(i+1) points, so
`c2w_{i+1} = c2w_i @ inv(T_{i->i+1})`.

ATE (Table 7; Zhou et al. 2017, SfMLearner `kitti_eval/pose_evaluation_utils.py`, `compute_ate`): for every
snippet of 5 consecutive frames, both trajectories are expressed in the snippet's first camera (so the first
positions coincide: "align first frames"), the prediction is scaled by the least-squares factor
`s = sum(gt . pred) / sum(pred^2)`, and the snippet error is `sqrt(sum ||s pred - gt||^2) / n` with n = 5.
This is SfMLearner's formula, which every row of Table 7 uses; note that it divides by n, not sqrt(n) (the
textbook RMSE is this value times sqrt(n)). Reported: mean and standard deviation over the snippets.

t_err / r_err (Table 8; Geiger et al. 2012, KITTI odometry devkit `evaluate_odometry.cpp`):
1. `trajectoryDistances`: cumulative path length of the ground truth;
2. segments start at every `step`-th frame (10) for every length 100, 200, ..., 800 m;
   `lastFrameFromSegmentLength`: the segment ends at the first frame whose distance exceeds
   `dist[first] + length` (strictly); segments that would run past the end are skipped;
3. error of a segment: `E = inv(inv(P_first) P_last) (inv(G_first) G_last)`; translation error `||t(E)||`,
   rotation error `acos(clip((trace(R(E)) - 1) / 2, -1, 1))`, both divided by the segment length;
4. the sequence's errors are the means over all segments: t_err in % (x 100), r_err in deg/100 m
   (rad/m x 180/pi x 100), as the paper's Table 8 reports them.
Before step 3, the whole predicted trajectory is aligned to the ground truth (as in the widely used
`kitti-odom-eval` of Zhan et al.): `"7dof"` Umeyama similarity (rotation, translation, scale), `"6dof"` Umeyama
without scale, `"scale"` least-squares scale of the raw positions, or `None`. The devkit's segment errors are
invariant to a rigid motion of the whole trajectory, so only the scale of the alignment changes t_err.

Baseline (`constant_velocity_poses`): a camera that drives straight on at a constant speed, scored by the same
metrics after the same alignment. A trajectory that does not beat it has learned nothing about the motion.
"""

from __future__ import annotations

import numpy as np
import torch

from dacsac_lite.data.format import check_poses
from dacsac_lite.data.format import read_pose_file, write_pose_file  # noqa: F401  (the KITTI pose-file codecs, re-exported)
from dacsac_lite.geometry import invert_pose

KITTI_LENGTHS = (100, 200, 300, 400, 500, 600, 700, 800)
ALIGNMENTS = ("7dof", "6dof", "scale", None)


def invert_poses(T: np.ndarray) -> np.ndarray:
    """Exact SE(3) inverses `[R^T, -R^T t]` of [N,4,4] float64 (`geometry.invert_pose` on numpy arrays)."""
    return invert_pose(torch.from_numpy(check_poses("T", T))).numpy()


def chain_relative_poses(T_rel: np.ndarray, start: np.ndarray | None = None) -> np.ndarray:
    """Camera-to-world trajectory [N+1,4,4] from relative motions T_{i->i+1} [N,4,4]: `c2w_{i+1} = c2w_i inv(T)`."""
    inverses = invert_poses(T_rel)
    poses = [np.eye(4) if start is None else np.asarray(start, dtype=np.float64)]
    for T_inv in inverses:
        poses.append(poses[-1] @ T_inv)
    return np.stack(poses)


def relative_poses(poses: np.ndarray) -> np.ndarray:
    """Relative motions T_{i->i+1} = inv(c2w_{i+1}) c2w_i [N-1,4,4] of a camera-to-world trajectory [N,4,4]."""
    poses = check_poses("poses", poses)
    return invert_poses(poses[1:]) @ poses[:-1]


def constant_velocity_poses(num_frames: int) -> np.ndarray:
    """The constant-velocity baseline: camera-to-world [N,4,4] of a camera going one unit a frame along its +z, no turn.

    >>> constant_velocity_poses(3)[:, 2, 3]  # the alignment (7-DoF or scale) sets the speed and the direction
    array([0., 1., 2.])
    """
    if num_frames < 1:
        raise ValueError(f"need at least one frame, got {num_frames}")
    poses = np.tile(np.eye(4), (num_frames, 1, 1))
    poses[:, 2, 3] = np.arange(num_frames)
    return poses


# ----------------------------------------------------------------------------------------------
# ATE on snippets (Table 7)
# ----------------------------------------------------------------------------------------------


def snippet_ate(gt_xyz: np.ndarray, pred_xyz: np.ndarray) -> float:
    """SfMLearner's `compute_ate` of one snippet: positions [n,3] -> sqrt(sum ||s pred - gt||^2) / n.

    A predicted snippet that does not move at all keeps the scale 1 (SfMLearner would divide by zero).
    """
    gt_xyz, pred_xyz = np.asarray(gt_xyz, dtype=np.float64), np.asarray(pred_xyz, dtype=np.float64)
    if gt_xyz.ndim != 2 or gt_xyz.shape[1] != 3 or gt_xyz.shape != pred_xyz.shape:
        raise ValueError(f"positions must be two [n,3] arrays, got {gt_xyz.shape} and {pred_xyz.shape}")
    pred_xyz = pred_xyz + (gt_xyz[0] - pred_xyz[0])
    denom = np.sum(pred_xyz**2)
    scale = np.sum(gt_xyz * pred_xyz) / denom if denom > 0 else 1.0
    return float(np.sqrt(np.sum((scale * pred_xyz - gt_xyz) ** 2)) / gt_xyz.shape[0])


def snippet_positions(poses: np.ndarray, start: int, length: int) -> np.ndarray:
    """Positions [length,3] of frames start..start+length-1 in the camera of frame `start`."""
    local = invert_poses(poses[start : start + 1]) @ poses[start : start + length]
    return local[:, :3, 3]


def ate(gt_poses: np.ndarray, pred_poses: np.ndarray, snippet: int = 5) -> dict[str, float]:
    """Snippet ATE (module docstring) over every window of `snippet` frames: mean, std and number of snippets."""
    gt_poses, pred_poses = check_poses("gt_poses", gt_poses), check_poses("pred_poses", pred_poses)
    if gt_poses.shape != pred_poses.shape:
        raise ValueError(f"{len(pred_poses)} predicted poses for {len(gt_poses)} ground-truth poses")
    if snippet < 2 or len(gt_poses) < snippet:
        raise ValueError(f"need snippets of at least 2 frames and a trajectory of at least {snippet} frames")
    errors = np.array(
        [
            snippet_ate(snippet_positions(gt_poses, i, snippet), snippet_positions(pred_poses, i, snippet))
            for i in range(len(gt_poses) - snippet + 1)
        ]
    )
    return {"mean": float(errors.mean()), "std": float(errors.std()), "num_snippets": int(len(errors))}


# ----------------------------------------------------------------------------------------------
# KITTI devkit t_err / r_err (Table 8)
# ----------------------------------------------------------------------------------------------


def umeyama(x: np.ndarray, y: np.ndarray, with_scale: bool = True) -> tuple[np.ndarray, np.ndarray, float]:
    """Umeyama (1991): R [3,3], t [3], s minimising sum ||y - (s R x + t)||^2 for points x, y [N,3]."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3 or x.shape != y.shape or len(x) < 2:
        raise ValueError(f"need two [N,3] point sets with N >= 2, got {x.shape} and {y.shape}")
    mx, my = x.mean(0), y.mean(0)
    xc, yc = x - mx, y - my
    var_x = np.mean(np.sum(xc**2, axis=1))
    if var_x == 0:
        raise ValueError("cannot align a trajectory whose positions are all equal")
    U, D, Vt = np.linalg.svd(yc.T @ xc / len(x))
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    s = float(np.trace(np.diag(D) @ S) / var_x) if with_scale else 1.0
    return R, my - s * R @ mx, s


def align_trajectory(gt_poses: np.ndarray, pred_poses: np.ndarray, align: str | None = "7dof") -> np.ndarray:
    """The predicted trajectory aligned to the ground truth: scale the translations, then apply [R, t] on the left."""
    if align not in ALIGNMENTS:
        raise ValueError(f"align must be one of {ALIGNMENTS}, got {align!r}")
    gt_poses, pred_poses = check_poses("gt_poses", gt_poses), check_poses("pred_poses", pred_poses)
    if align is None:
        return pred_poses.copy()
    x, y = pred_poses[:, :3, 3], gt_poses[:, :3, 3]
    if align == "scale":
        R, t, s = np.eye(3), np.zeros(3), float(np.sum(x * y) / np.sum(x**2))
    else:
        R, t, s = umeyama(x, y, with_scale=align == "7dof")
    A = np.eye(4)
    A[:3, :3], A[:3, 3] = R, t
    scaled = pred_poses.copy()
    scaled[:, :3, 3] *= s
    return A @ scaled


def trajectory_distances(poses: np.ndarray) -> np.ndarray:
    """Devkit `trajectoryDistances`: cumulative path length [N] of a trajectory [N,4,4]."""
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def last_frame_from_segment_length(dist: np.ndarray, first_frame: int, length: float) -> int:
    """Devkit `lastFrameFromSegmentLength`: first frame with dist > dist[first] + length, or -1."""
    beyond = np.flatnonzero(dist[first_frame:] > dist[first_frame] + length)
    return int(first_frame + beyond[0]) if beyond.size else -1


def segment_errors(
    gt_poses: np.ndarray, pred_poses: np.ndarray, lengths=KITTI_LENGTHS, step: int = 10
) -> np.ndarray:
    """Devkit `calcSequenceErrors`: rows (first_frame, length, t_err / length, r_err / length) [M,4]."""
    dist = trajectory_distances(gt_poses)
    rows = []
    for first in range(0, len(gt_poses), step):
        for length in lengths:
            last = last_frame_from_segment_length(dist, first, length)
            if last == -1:
                continue
            delta_gt = invert_poses(gt_poses[first : first + 1])[0] @ gt_poses[last]
            delta_pred = invert_poses(pred_poses[first : first + 1])[0] @ pred_poses[last]
            error = invert_poses(delta_pred[None])[0] @ delta_gt
            r_err = np.arccos(np.clip(0.5 * (np.trace(error[:3, :3]) - 1.0), -1.0, 1.0))
            t_err = np.linalg.norm(error[:3, 3])
            rows.append((first, length, t_err / length, r_err / length))
    return np.array(rows, dtype=np.float64).reshape(-1, 4)


def kitti_odometry_errors(
    gt_poses: np.ndarray,
    pred_poses: np.ndarray,
    align: str | None = "7dof",
    lengths=KITTI_LENGTHS,
    step: int = 10,
) -> dict[str, float]:
    """KITTI devkit t_err (%) and r_err (deg/100 m) after aligning the whole trajectory (module docstring)."""
    gt_poses, pred_poses = check_poses("gt_poses", gt_poses), check_poses("pred_poses", pred_poses)
    if gt_poses.shape != pred_poses.shape:
        raise ValueError(f"{len(pred_poses)} predicted poses for {len(gt_poses)} ground-truth poses")
    aligned = align_trajectory(gt_poses, pred_poses, align)
    errors = segment_errors(gt_poses, aligned, lengths, step)
    if len(errors) == 0:
        raise ValueError(
            f"trajectory of {trajectory_distances(gt_poses)[-1]:.1f} m has no segment of the lengths {tuple(lengths)}"
        )
    return {
        "t_err": float(errors[:, 2].mean() * 100.0),
        "r_err": float(np.degrees(errors[:, 3].mean()) * 100.0),
        "num_segments": int(len(errors)),
    }

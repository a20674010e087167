"""The full run of chapters 09-11: prepare a real dataset, train the three phases (Table 1), evaluate with the
paper's protocols and print the results beside the paper's numbers (Tables 4-8).

`full_run(dataset, root, out, config)` does, for `dataset` in {"kitti", "cityscapes", "waymo"}:

1. prepare: the dataset's reader writes the prepared format (DESIGN §5) at the config's input size into
   `out/prepared/` (and the evaluation sets next to it);
2. train: `train.Trainer` runs the phases of the config (`chapter_config(dataset, "paper")` is
   `configs/<dataset>.yaml`: §4.1's settings) with `data.root` and `train.out_dir` set under `out`;
3. evaluate: depth with the protocol of Table 6 (`eval.depth.PROTOCOLS`) next to a constant depth under the same
   median scaling (the floor any learning must beat) and, where the root holds them, KITTI scene flow 2015
   (Table 4: D1, D2), object segmentation from the CSAC inliers with the box prior (Table 5) and KITTI odometry
   (Tables 7, 8);
4. `FullRunResult.report()`: the tables, each with the paper's row.

Roots: every sub-folder in the layout its distributor ships; optional ones add tables when present. Each reader
owns its root's layout: `kitti.KittiRoot` (raw, splits, box sources, scene flow 2015, odometry),
`cityscapes.prepare_cityscapes_root` / `cityscapes.depth_test_frames` (leftImg8bit_sequence, camera, gtFine,
disparity, detections) and `waymo.prepare_waymo_root` (training/, validation/; v2, needs pyarrow).

Evaluation sets: KITTI the Eigen test images (697; without `eigen_test_files.txt`, every frame of the raw root,
which are then also the training frames: said in the report); Cityscapes the test frames that have a disparity
map (`cityscapes.depth_test_frames`); Waymo the LiDAR depth of the validation segments at the prepared size.

Deviations, stated so that numbers are not over-read: no ImageNet initialisation unless `model.imagenet_weights`
names a file (nothing is downloaded); Tables 7-8 use the KITTI raw model (the usual protocol trains on odometry
sequences 00-08); Table 5 exists for KITTI only (no reader for the Cityscapes VIS annotations).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from dacsac_lite.csac import motion_segmentation
from dacsac_lite.data import cityscapes, kitti, waymo
from dacsac_lite.data import format as fmt
from dacsac_lite.data.frame import Frame, resize_frame
from dacsac_lite.data.kitti import KittiRoot
from dacsac_lite.eval import depth as depth_eval
from dacsac_lite.eval import motionseg, odometry, sceneflow
from dacsac_lite.eval.cli import DEPTH_COLUMNS, format_table
from dacsac_lite.pipeline import DacsacModel, evaluating, segment
from dacsac_lite.train.config import Config, apply_overrides, from_dict, load_config, to_dict
from dacsac_lite.train.trainer import Trainer

DATASETS = ("kitti", "cityscapes", "waymo")
CONFIGS = Path(__file__).resolve().parents[1] / "configs"
PROTOCOL = {"kitti": "kitti_eigen", "cityscapes": "cityscapes", "waymo": "waymo"}

# The paper's numbers: Table 6 (Ours, DAM+CSAC, trained and tested on the same dataset), Tables 4, 5, 7, 8.
PAPER_DEPTH = {
    "kitti": {"abs_rel": 0.114, "sq_rel": 0.876, "rmse": 4.715, "rmse_log": 0.191, "a1": 0.872, "a2": 0.955,
              "a3": 0.981},
    "cityscapes": {"abs_rel": 0.116, "sq_rel": 1.213, "rmse": 6.695, "rmse_log": 0.186, "a1": 0.852, "a2": 0.951,
                   "a3": 0.982},
    "waymo": {"abs_rel": 0.148, "sq_rel": 1.686, "rmse": 7.420, "rmse_log": 0.210},
}  # fmt: skip
PAPER_SCENEFLOW = {"d1": {"bg": 28.6, "fg": 32.5, "all": 29.8}, "d2": {"bg": 30.5, "fg": 35.7, "all": 32.6}}
PAPER_MOTIONSEG = {"kitti": 0.813, "cityscapes": 0.785}  # mean IoU after CSAC regularisation
PAPER_ATE = {"09": (0.010, 0.011), "10": (0.011, 0.009)}  # mean, std (w/ DAM)
PAPER_VO = {"09": (8.9, 3.3), "10": (9.5, 4.7)}  # t_err (%), r_err (deg/100 m) (w/ DAM)
PREPARE = {"kitti": kitti.prepare_kitti_root, "cityscapes": cityscapes.prepare_cityscapes_root,
           "waymo": waymo.prepare_waymo_root}  # fmt: skip

# CPU runs of the chapters: "lite" networks, smaller inputs (the paper's aspect ratios), short schedules.
CPU_SIZES = {"kitti": {"small": (416, 128), "fast": (208, 64)}, "cityscapes": {"small": (416, 128), "fast": (208, 64)},
             "waymo": {"small": (240, 160), "fast": (120, 80)}}  # fmt: skip
CPU_SCHEDULES = {  # optimiser steps per phase: small 54, 9, 27; fast 1, 1, 1 (Adam 1e-4 as in the paper)
    "small": ["train.epochs=[6, 1, 3]", "train.samples_per_epoch=36", "train.batch_size=4"],
    "fast": ["train.epochs=[1, 1, 1]", "train.samples_per_epoch=2", "train.batch_size=2"],
}


def chapter_config(dataset: str, mode: str = "paper", progress: bool = True) -> Config:
    """The config of a chapter's run: "paper" = `configs/<dataset>.yaml` (§4.1, for a GPU), "small" = minutes
    on a CPU, "fast" = seconds (DACSAC_FAST=1); the loss weights are always the paper's (the phase table)."""
    _check_dataset(dataset)
    if mode not in ("paper", "small", "fast"):
        raise ValueError(f"mode must be 'paper', 'small' or 'fast', got {mode!r}")
    overrides = [f"train.progress={str(progress).lower()}"]
    if mode != "paper":
        width, height = CPU_SIZES[dataset][mode]
        overrides += ["model.preset=lite", f"data.width={width}", f"data.height={height}", "data.num_workers=0",
                      "train.val_snippets=8", *CPU_SCHEDULES[mode]]  # fmt: skip
    return load_config(CONFIGS / f"{dataset}.yaml", overrides)


def _check_dataset(dataset: str) -> None:
    if dataset not in DATASETS:
        raise ValueError(f"dataset must be one of {DATASETS}, got {dataset!r}")


def with_overrides(cfg: Config, overrides: list[str]) -> Config:
    """A copy of `cfg` with `section.key=value` overrides applied."""
    return from_dict(apply_overrides(to_dict(cfg), overrides))


# ----------------------------------------------------------------------------------------------
# Prediction and depth evaluation (shared by the datasets)
# ----------------------------------------------------------------------------------------------


def _device(model: torch.nn.Module) -> torch.device:
    return next(model.parameters()).device


def image_tensor(image: np.ndarray) -> torch.Tensor:
    """[H,W,3] float32 in [0,1] -> [3,H,W]."""
    return torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float()


@torch.no_grad()
def predict_depths(model: DacsacModel, images: list[torch.Tensor], batch_size: int = 8) -> list[np.ndarray]:
    """DepthNet in eval mode on images N x [3,H,W] -> N depth maps [H,W] (float32)."""
    out = []
    with evaluating(model):
        for i in range(0, len(images), batch_size):
            batch = torch.stack(images[i : i + batch_size]).to(_device(model))
            out += list(model.depth_net(batch)[:, 0].float().cpu().numpy())
    return out


@dataclass
class DepthEvaluation:
    """Table 6 for one run: our depth and the constant depth, same protocol, same images."""

    protocol: str
    ours: depth_eval.DepthResult
    constant: depth_eval.DepthResult
    note: str = ""


def evaluate_depth_set(model: DacsacModel, images: list[torch.Tensor], gts: list[np.ndarray], protocol: str,
                       note: str = "") -> DepthEvaluation:  # fmt: skip
    """Depth of images N x [3,h,w] against ground truth N x [H,W] (0 = none) with `protocol`, and a constant depth."""
    if not images or len(images) != len(gts):
        raise ValueError(f"need as many images as ground-truth maps (> 0), got {len(images)} and {len(gts)}")
    preds = predict_depths(model, images)
    ours = depth_eval.evaluate_depth(gts, preds, protocol)
    constant = depth_eval.evaluate_depth(gts, [np.ones_like(p) for p in preds], protocol)
    return DepthEvaluation(protocol, ours, constant, note)


def network_input(image: np.ndarray, K: np.ndarray, cfg: Config) -> torch.Tensor:
    """A source image [H,W,3] at the network's input size, resized exactly as the readers prepare frames."""
    return image_tensor(resize_frame(Frame(image, K), cfg.data.width, cfg.data.height).image)


# ----------------------------------------------------------------------------------------------
# KITTI
# ----------------------------------------------------------------------------------------------


def kitti_depth(model: DacsacModel, root: Path, out: Path, cfg: Config) -> DepthEvaluation:
    """Table 6 (KITTI): the Eigen protocol on the Eigen test images (on every frame without the split file)."""
    src = KittiRoot.find(root)
    if src.eigen_test is not None:
        gts, _ = kitti.read_eigen_gt(out / "prepared" / "eigen_test_gt.npz")
        split, note = src.eigen_test, f"Eigen test split, {len(gts)} images"
    else:
        split = kitti.all_frames_split(src.raw, out / "all_frames.txt")
        gts = kitti.eigen_test_gt(src.raw, split)
        note = (f"no Eigen split file: all {len(gts)} frames of the raw root, which are also the TRAINING frames "
                "(no held-out test set)")  # fmt: skip
    images = [network_input(f.image, f.K, cfg) for f in kitti.eigen_test_frames(src.raw, split)]
    return evaluate_depth_set(model, images, gts, PROTOCOL["kitti"], note)


def _snippet_batch(images: list[torch.Tensor], K: np.ndarray, boxes: list[torch.Tensor], device) -> dict:
    """A batch of one snippet: images S x [3,H,W], K [3,3], boxes S x [N,4]."""
    K = torch.from_numpy(np.asarray(K, np.float32))[None]
    return {"images": torch.stack(images)[None].to(device), "K": K.to(device), "boxes": [[b.to(device) for b in boxes]]}


@torch.no_grad()
def kitti_sceneflow(model: DacsacModel, root: Path, out: Path) -> tuple[dict, float, float]:
    """Tables 4 and 5 on KITTI scene flow 2015: D1/D2/Fl/SF outlier rates (%), the mean IoU of the CSAC masks and
    that of the boxes themselves (every box pixel called object: the trivial answer a segmentation must beat).

    For a pair (frame 10, frame 11) the pipeline's pair with target 10 and source 11 gives D_10, `T_10_to_11`
    (its `T_2_to_1`) and the residual on frame 10's grid: exactly the moved points of `sceneflow_maps.motion_to_scene_flow`.
    Depth (through its disparity) and residual are upsampled to the ground truth's size and used with its K.
    CSAC on that residual inside the obj_map boxes, thresholded at 0.5 (§4.4), gives the masks of Table 5.
    """
    src = KittiRoot.find(root)
    frames, ious, box_ious = [], [], []
    with evaluating(model):
        for seq in sorted(p for p in (out / "scene_flow").iterdir() if (p / "cam.txt").is_file()):
            index = int(seq.name.removeprefix("sceneflow_"))
            sample = kitti.read_sceneflow_sample(src.scene_flow, index, src.scene_flow_calib)
            images = [image_tensor(fmt.read_image(seq / f"{fmt.frame_name(i)}.png")) for i in (0, 1)]
            boxes = [torch.from_numpy(fmt.read_boxes(seq, i)) for i in (0, 1)]
            batch = _snippet_batch(images, fmt.read_intrinsics(seq), boxes, _device(model))
            outputs = model(batch, residual_enabled=True, pairs=[(1, 0)])
            pair, d0 = outputs.pair(1, 0), outputs.depths[:, 0].float()
            H, W = sample.obj_map.shape
            depth = depth_eval.resize_depth(d0[0, 0].cpu().numpy(), H, W)
            residual = F.interpolate(pair.residual.float(), size=(H, W), mode="bilinear", align_corners=True)
            est, _ = sceneflow.frame_from_motion(
                torch.from_numpy(depth)[None, None], pair.T_2_to_1.double().cpu(), torch.from_numpy(sample.K)[None],
                residual.double().cpu(), sample.gt.disp0, sample.gt.disp0_valid)  # fmt: skip
            frames.append((sample.gt, est, sample.obj_map))
            csac = segment(pair.residual.float(), d0, [batch["boxes"][0][0]])
            mask = motion_segmentation(csac)[0, 0].cpu().numpy().astype(np.uint8)
            if sample.obj_map.any():
                ious.append(motionseg.object_ious(cv2.resize(mask, (W, H), interpolation=cv2.INTER_NEAREST) > 0,
                                                  sample.obj_map))  # fmt: skip
                _, tight = motionseg.instance_boxes(sample.obj_map)
                boxes_only = np.any([motionseg.box_mask(b, H, W) for b in tight], axis=0)
                box_ious.append(motionseg.object_ious(boxes_only, sample.obj_map))
    rates = sceneflow.evaluate_scene_flow(frames)
    rates["num_images"] = len(frames)
    return rates, _mean_iou(ious), _mean_iou(box_ious)


def _mean_iou(ious: list[np.ndarray]) -> float:
    return float(np.concatenate(ious).mean()) if ious else math.nan


@torch.no_grad()
def predict_trajectory(model: DacsacModel, seq: Path, batch_size: int = 8) -> np.ndarray:
    """Camera-to-world poses [N,4,4] of a prepared sequence from the model's chained ego-motions `T_{i->i+1}`."""
    images = [image_tensor(fmt.read_image(seq / f"{fmt.frame_name(i)}.png")) for i in fmt.list_frames(seq)]
    depths = [torch.from_numpy(d)[None] for d in predict_depths(model, images, batch_size)]
    device, steps = _device(model), []
    with evaluating(model):
        for i in range(0, len(images) - 1, batch_size):
            j = min(i + batch_size, len(images) - 1)
            a, b = slice(i, j), slice(i + 1, j + 1)
            I_a, I_b = torch.stack(images[a]).to(device), torch.stack(images[b]).to(device)
            D_a, D_b = torch.stack(depths[a]).to(device), torch.stack(depths[b]).to(device)
            steps.append(model.ego_motion(I_a, D_a, I_b, D_b).double().cpu().numpy())
    return odometry.chain_relative_poses(np.concatenate(steps))


def kitti_odometry(model: DacsacModel, out: Path) -> dict[str, dict]:
    """Tables 7, 8: snippet ATE and the devkit's t_err / r_err (7-DoF alignment) of every prepared sequence,
    and the same of the constant-velocity baseline (`odometry.constant_velocity_poses`) under `constant_velocity`."""
    results = {}
    for seq in sorted(p for p in (out / "odometry").iterdir() if (p / "cam.txt").is_file()):
        gt = fmt.read_poses(seq)
        if gt is None:
            continue
        number = seq.name.removeprefix("odometry_")
        results[number] = trajectory_errors(gt, predict_trajectory(model, seq))
        results[number]["constant_velocity"] = trajectory_errors(gt, odometry.constant_velocity_poses(len(gt)))
    return results


def trajectory_errors(gt: np.ndarray, pred: np.ndarray) -> dict:
    """Snippet ATE and, on a trajectory long enough for the devkit's 100 m segments, t_err / r_err (7-DoF)."""
    result = {"ate": odometry.ate(gt, pred)}
    try:
        result.update(odometry.kitti_odometry_errors(gt, pred))
    except ValueError as err:  # shorter than the devkit's 100 m segments
        result["note"] = str(err)
    return result


def _odometry_cells(r: dict) -> list[str]:
    """ATE, t_err, r_err of `trajectory_errors` as table cells ("--" where the trajectory was too short)."""
    errs = [f"{r['t_err']:.1f}", f"{r['r_err']:.1f}"] if "t_err" in r else ["--", "--"]
    return [f"{r['ate']['mean']:.3f} +- {r['ate']['std']:.3f}", *errs]


# ----------------------------------------------------------------------------------------------
# Cityscapes
# ----------------------------------------------------------------------------------------------


def cityscapes_depth(model: DacsacModel, root: Path, cfg: Config, split: str = "test") -> DepthEvaluation:
    """Table 6 (Cityscapes): every `split` frame with a disparity map; the input is its top 75 %, as prepared."""
    frames, gts = cityscapes.depth_test_frames(root, split)
    images = [network_input(f.image, f.K, cfg) for f in frames]
    note = f"{split} frames with disparity, {len(gts)} images"
    return evaluate_depth_set(model, images, gts, PROTOCOL["cityscapes"], note)


# ----------------------------------------------------------------------------------------------
# Waymo
# ----------------------------------------------------------------------------------------------


def waymo_depth(model: DacsacModel, out: Path) -> DepthEvaluation:
    """Table 6 (Waymo): every prepared validation frame with LiDAR points in the protocol's depth range."""
    images, gts = [], []
    proto = depth_eval.PROTOCOLS[PROTOCOL["waymo"]]
    for name in fmt.read_split(out / "validation", "val"):
        seq = out / "validation" / name
        for frame in fmt.list_frames(seq):
            gt = fmt.read_gt(seq, frame).get("depth")
            if gt is not None and ((gt > proto.min_depth) & (gt < proto.max_depth)).any():
                images.append(image_tensor(fmt.read_image(seq / f"{fmt.frame_name(frame)}.png")))
                gts.append(gt)
    return evaluate_depth_set(model, images, gts, PROTOCOL["waymo"], f"validation frames with LiDAR, {len(gts)} images")


# ----------------------------------------------------------------------------------------------
# The run
# ----------------------------------------------------------------------------------------------


@dataclass
class FullRunResult:
    """What `full_run` measured; `report()` prints it beside the paper."""

    dataset: str
    config: Config
    prepared: dict
    steps: int
    train_seconds: float
    device: str
    depth: DepthEvaluation
    sceneflow: dict | None = None
    motion_iou: float | None = None
    box_iou: float | None = None
    odometry: dict[str, dict] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    model: DacsacModel | None = None  # the trained networks (eval mode)

    def depth_table(self) -> str:
        """Table 6 layout: the paper's row, this run, the constant depth."""
        paper = PAPER_DEPTH[self.dataset]
        m = self.config.model
        rows = [
            [f"paper: Ours (DAM+CSAC), {self.dataset}"]
            + [f"{paper[k]:.3f}" if k in paper else "--" for _, k in DEPTH_COLUMNS],
            [f"this run ({m.preset}, {self.config.data.width}x{self.config.data.height}, {self.steps} steps)"]
            + [f"{self.depth.ours.all[k]:.3f}" for _, k in DEPTH_COLUMNS],
            ["constant depth (median-scaled)"] + [f"{self.depth.constant.all[k]:.3f}" for _, k in DEPTH_COLUMNS],
        ]  # fmt: skip
        title = f"Depth ({self.depth.protocol} protocol; {self.depth.note})"
        return f"{title}\n{format_table(['Method'] + [c for c, _ in DEPTH_COLUMNS], rows)}"

    def sceneflow_table(self) -> str:
        """Table 4 layout (D1, D2 outliers in %) and Table 5 (mean IoU)."""
        header = ["Method", "D1 bg", "D1 fg", "D1 all", "D2 bg", "D2 fg", "D2 all"]
        cells = [(d, r) for d in ("d1", "d2") for r in ("bg", "fg", "all")]
        rows = [["paper: Ours (DAM+CSAC)"] + [f"{PAPER_SCENEFLOW[d][r]:.1f}" for d, r in cells],
                ["this run"] + [f"{self.sceneflow[d][r]:.1f}" for d, r in cells]]  # fmt: skip
        seg = format_table(["Method", "mean IoU"], [
            ["paper: after reg. (KITTI-VIS)", f"{PAPER_MOTIONSEG['kitti']:.3f}"],
            ["this run (obj_map objects)", f"{self.motion_iou:.3f}"],
            ["the boxes themselves", f"{self.box_iou:.3f}"],
        ])  # fmt: skip
        n = self.sceneflow["num_images"]
        return (f"Scene flow (KITTI 2015 training, {n} images; outliers in %)\n{format_table(header, rows)}\n\n"
                f"Object segmentation with the box prior (CSAC inliers > 0.5)\n{seg}")  # fmt: skip

    def odometry_table(self) -> str:
        """Tables 7, 8 layout."""
        rows = []
        for number, r in sorted(self.odometry.items()):
            ate, *errs = _odometry_cells(r)
            if number in PAPER_ATE:
                paper_ate = f"{PAPER_ATE[number][0]:.3f} +- {PAPER_ATE[number][1]:.3f}"
                rows.append([f"paper: Ours (w/ DAM), seq {number}", paper_ate, *map(str, PAPER_VO[number])])
            rows.append([f"this run, seq {number}", ate, *errs])
            if "constant_velocity" in r:
                rows.append([f"constant velocity, seq {number}", *_odometry_cells(r["constant_velocity"])])
        return f"Visual odometry\n{format_table(['Method', 'ATE', 't_err (%)', 'r_err (deg/100m)'], rows)}"

    def report(self) -> str:
        """Every table of the run, with the paper's rows and the run's notes."""
        minutes = self.train_seconds / 60.0
        head = f"{self.dataset}: {self.steps} training steps (phases {self.config.train.phases})"
        parts = [f"{head} in {minutes:.1f} min on {self.device}", self.depth_table()]
        if self.sceneflow is not None:
            parts.append(self.sceneflow_table())
        if self.odometry:
            parts.append(self.odometry_table())
        parts += [f"note: {n}" for n in self.notes]
        return "\n\n".join(parts)


def train(cfg: Config) -> tuple[DacsacModel, int, float, str]:
    """Run the trainer on `cfg` -> (model, optimiser steps, seconds, device)."""
    trainer = Trainer(cfg)
    start = time.perf_counter()
    trainer.fit()
    return trainer.model, int(trainer.progress["global_step"]), time.perf_counter() - start, str(trainer.device)


def full_run(dataset: str, root: Path, out: Path, config: Config | None = None, progress: bool = True) -> FullRunResult:
    """Prepare `root` into `out`, train with `config` (default: the paper's), evaluate (module docstring)."""
    _check_dataset(dataset)
    root, out = Path(root), Path(out)
    cfg = config if config is not None else chapter_config(dataset, "paper", progress)
    prepared = PREPARE[dataset](root, out, cfg.data.width, cfg.data.height, progress)
    cfg = with_overrides(cfg, [f"data.root={out / 'prepared'}", f"train.out_dir={out / 'train'}"])
    model, steps, seconds, device = train(cfg)
    notes = []
    if cfg.model.imagenet_weights is None:
        notes.append("networks start from random weights (the paper starts from ImageNet: model.imagenet_weights)")
    if dataset == "kitti":
        result = FullRunResult(dataset, cfg, prepared, steps, seconds, device, kitti_depth(model, root, out, cfg))
        if "scene_flow" in prepared:
            result.sceneflow, result.motion_iou, result.box_iou = kitti_sceneflow(model, root, out)
        if "odometry" in prepared:
            result.odometry = kitti_odometry(model, out)
            notes.append("odometry with the KITTI raw model (the usual protocol trains on odometry sequences 00-08)")
    elif dataset == "cityscapes":
        result = FullRunResult(dataset, cfg, prepared, steps, seconds, device, cityscapes_depth(model, root, cfg))
        notes.append("no Cityscapes-VIS reader: Table 5 (Cityscapes) is not measured")
    else:
        result = FullRunResult(dataset, cfg, prepared, steps, seconds, device, waymo_depth(model, out))
    result.notes, result.model = notes, model.eval()
    (out / "results.json").write_text(json.dumps(result_summary(result), indent=2))
    return result


def result_summary(result: FullRunResult) -> dict:
    """The numbers of a run as plain JSON."""
    return {
        "dataset": result.dataset, "steps": result.steps, "train_seconds": result.train_seconds,
        "device": result.device,
        "depth": {"protocol": result.depth.protocol, "note": result.depth.note, "ours": result.depth.ours.all,
                  "constant": result.depth.constant.all, "num_images": result.depth.ours.num_images},
        "sceneflow": result.sceneflow, "motion_iou": result.motion_iou, "box_iou": result.box_iou,
        "odometry": result.odometry,
        "prepared": result.prepared, "notes": result.notes,
    }  # fmt: skip

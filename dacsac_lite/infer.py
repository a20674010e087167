"""`dacsac-lite infer`: a trained model on your own frames: depth, ego-motion, residual motion, CSAC inliers.

    dacsac-lite infer --checkpoint CKPT --input FOLDER_OR_VIDEO --out DIR [--boxes DIR] [--K cam.txt]

Input: a folder of images (`.png`, `.jpg`, `.jpeg`, `.bmp`, sorted by name; a prepared sequence works as
it is) or a video file (read with OpenCV). Every frame is resized to the network size of the checkpoint's
config (`data.height` x `data.width`; K and boxes follow, `data.folders.resize_item`).

Intrinsics K (pixels of the input frames): `--K FILE` (3x3 text), else `FOLDER/cam.txt` when the folder
has one, else a KITTI-like default: KITTI's focal length and principal point scaled to the frame size
(`data.synthetic.kitti_intrinsics`, about 81 degrees of horizontal field of view). Depth and motion are
only as right as K: give the real one when you know it.

Boxes (optional, the CSAC prior): `--boxes DIR` holds one JSON file per frame, named like the frame
(`000012.png` -> `000012.json`; video frames are numbered from 000000), each a list of `[x1, y1, x2, y2]`
(prepared format; `[x1, y1, x2, y2, score]` also reads); a missing file means no box in that frame.

For every frame DepthNet gives the depth; for every consecutive pair (t, t+1) the two-stage forward of
`pipeline.DacsacModel` (source t+1, target t) gives the ego-motion `T_{t->t+1}` (the reversed-input call
of the paper's footnote) and the residual motion field on frame t's grid (the convention of the
synthetic ground truth); with boxes, CSAC (`csac_loss`, a seeded generator) gives the inlier map of the
best object hypothesis in each box of frame t. The residual branch is left off (zero field) when the
checkpoint never trained it (phase 1 only) or with `--no-residual`.

Outputs in DIR:
- `depth/<frame>.png`: inverse depth, one colour range for the whole sequence (`viz.depth_to_rgb`);
- `motion/<frame>.png`: residual motion t -> t+1, hue = direction in the x-z plane, brightness = norm
  over the sequence's largest (`viz.motion_to_rgb`); `inliers/<frame>.png` with boxes: inlier scores
  over the frame (`viz.overlay_mask`);
- `sequence.gif` (or `.mp4` with `--video mp4`): every pair as a panel of frame + boxes, depth, motion and
  inliers with their colour keys; `overview.png`: the middle pair's panel and the camera path;
- `predictions.npz`: `depth` [T,H,W] (readable by `dacsac-lite eval depth`), `residual` [T-1,3,H,W],
  `ego` [T-1,4,4] (`T_{t->t+1}`), and with boxes `inliers` [T-1,H,W] and `moving` [T-1,H,W] (inlier score
  > 0.5, the motion segmentation of §4.4); `poses.txt`: the camera path,
  camera-to-world with frame 0 at the origin (KITTI format, for `dacsac-lite eval vo`); all up to the
  unknown monocular scale;
- `summary.json`: frames, sizes, the K used and where it came from, finiteness checks, ego-motion per pair.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from PIL import Image

from dacsac_lite import viz
from dacsac_lite.cli import positive_float, positive_int
from dacsac_lite.csac import motion_segmentation
from dacsac_lite.data import format as fmt
from dacsac_lite.data.boxes import crop_boxes, read_detections
from dacsac_lite.data.folders import resize_item
from dacsac_lite.data.synthetic import kitti_intrinsics
from dacsac_lite.eval.odometry import chain_relative_poses, write_pose_file
from dacsac_lite.objective import LossOptions
from dacsac_lite.pipeline import DacsacModel, segment
from dacsac_lite.train.checkpoint import load_checkpoint
from dacsac_lite.train.config import Config
from dacsac_lite.train.phases import get_phase
from dacsac_lite.train.trainer import model_from_checkpoint

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")
CHUNK = 8  # frames (or frame pairs) per network call
MOTION_PERCENTILE = 99.0  # the residual colour scale saturates at this percentile of |t_res| over the sequence
NETWORK_UNITS = "net. units"  # label of monocular depth and motion: the network's own scale, not metres


@dataclass
class Frames:
    """The input sequence at network size: images [T,3,H,W] in [0,1], K [3,3], boxes (T tensors [N,4] or None)."""

    names: list[str]
    images: torch.Tensor
    K: torch.Tensor
    boxes: list[torch.Tensor] | None
    K_source: str
    input_size: tuple[int, int]  # (H, W) of the input frames


@dataclass
class Predictions:
    """Network outputs: depth [T,1,H,W], ego T_{t->t+1} [T-1,4,4], residual [T-1,3,H,W]; with boxes the CSAC
    inlier scores [T-1,1,H,W] and the moving-object mask [T-1,1,H,W] (`motion_segmentation`), else None."""

    depth: torch.Tensor
    ego: torch.Tensor
    residual: torch.Tensor
    inliers: torch.Tensor | None
    moving: torch.Tensor | None
    residual_enabled: bool


# ----------------------------------------------------------------------------------------------
# Input
# ----------------------------------------------------------------------------------------------


def read_video(path: Path, max_frames: int | None = None) -> Iterator[np.ndarray]:
    """Frames of a video file as float32 RGB [H,W,3] in [0,1]."""
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        raise ValueError(f"OpenCV cannot open the video {path}")
    try:
        count = 0
        while max_frames is None or count < max_frames:
            ok, bgr = capture.read()
            if not ok:
                break
            count += 1
            yield cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB).astype(np.float32) / 255.0
    finally:
        capture.release()


def read_frames(path: Path, max_frames: int | None = None) -> tuple[list[str], list[np.ndarray]]:
    """(frame names, float32 RGB frames [H,W,3]) of an image folder (sorted by name) or a video file."""
    path = Path(path)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)[:max_frames]
        if not files:
            raise FileNotFoundError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in {path}")
        names, arrays = [p.stem for p in files], [fmt.read_image(p) for p in files]
    elif path.is_file():
        arrays = list(read_video(path, max_frames))
        names = [fmt.frame_name(i) for i in range(len(arrays))]
    else:
        raise FileNotFoundError(f"input not found: {path}")
    if len(arrays) < 2:
        raise ValueError(f"{path} gives {len(arrays)} frame(s); ego-motion needs at least 2")
    sizes = {a.shape for a in arrays}
    if len(sizes) > 1:
        raise ValueError(f"the frames of {path} differ in size: {sorted(sizes)}")
    return names, arrays


def read_K(path: Path) -> np.ndarray:
    """A 3x3 intrinsics text file -> float32 [3,3]."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"intrinsics file not found: {path}")
    try:
        K = np.loadtxt(path, dtype=np.float64).reshape(3, 3)
    except ValueError as err:
        raise ValueError(f"{path} must hold a 3x3 matrix: {err}") from err
    if not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"{path}: K needs finite values and positive focal lengths, got\n{K}")
    return K.astype(np.float32)


def choose_K(input_path: Path, K_file: Path | None, height: int, width: int) -> tuple[torch.Tensor, str]:
    """(K [3,3] in pixels of the input frames, where it came from): --K, the folder's cam.txt, or KITTI-like."""
    if K_file is not None:
        return torch.from_numpy(read_K(K_file)), str(K_file)
    cam = Path(input_path) / "cam.txt"
    if cam.is_file():
        return torch.from_numpy(read_K(cam)), str(cam)
    return kitti_intrinsics(height, width), f"KITTI-like default for {width}x{height}"


def read_frame_boxes(box_dir: Path, names: list[str], height: int, width: int) -> list[torch.Tensor]:
    """Boxes [N,4] of every frame from `box_dir/<name>.json`, clipped to the frame; no file = no box."""
    box_dir = Path(box_dir)
    if not box_dir.is_dir():
        raise FileNotFoundError(f"box folder not found: {box_dir}")
    paths = [box_dir / f"{name}.json" for name in names]
    if not any(p.is_file() for p in paths):
        raise FileNotFoundError(f"no box file of any frame in {box_dir} (expected e.g. {paths[0].name})")
    boxes = []
    for p in paths:
        b = read_detections(p) if p.is_file() else torch.zeros(0, 4)
        boxes.append(crop_boxes(b, 0.0, 0.0, width, height) if len(b) else b)
    return boxes


def load_frames(
    input_path: Path, size: tuple[int, int], K_file: Path | None = None, box_dir: Path | None = None,
    max_frames: int | None = None,
) -> Frames:
    """The input frames resized to `size` = (H, W) of the network, with K and boxes resized alike."""
    names, arrays = read_frames(input_path, max_frames)
    H, W = arrays[0].shape[:2]
    K, K_source = choose_K(input_path, K_file, H, W)
    boxes = read_frame_boxes(box_dir, names, H, W) if box_dir is not None else None
    item = {
        "images": torch.from_numpy(np.stack(arrays)).permute(0, 3, 1, 2).contiguous(),
        "K": K,
        "boxes": boxes if boxes is not None else [torch.zeros(0, 4) for _ in names],
    }
    item = resize_item(item, *size)
    return Frames(names, item["images"], item["K"], item["boxes"] if boxes is not None else None, K_source, (H, W))


# ----------------------------------------------------------------------------------------------
# The model
# ----------------------------------------------------------------------------------------------


def residual_trained(ckpt: dict, cfg: Config) -> bool:
    """Whether the checkpoint's residual branch was trained: a phase with it (2 or 3) was run.

    The finished and current phases of a training checkpoint, the configured phases of a weights-only one.
    """
    progress = ckpt.get("progress")
    phases = set(progress["done"]) | {progress["phase"]} if progress else set(cfg.train.phases)
    return any(get_phase(p).residual_enabled for p in phases)


@torch.no_grad()
def predict(
    model: DacsacModel, frames: Frames, residual_enabled: bool, device: torch.device, options: LossOptions | None = None
) -> Predictions:
    """Depth of every frame; ego-motion, residual field and (with boxes) CSAC inliers of every pair (t, t+1).

    Frames and pairs go through the networks `CHUNK` at a time (pairs stacked along the batch). The boxes go
    into the model's batch too: a model whose field lives in the boxes (`residual_in_boxes`, `rigid_boxes`)
    moves nothing outside them, so without boxes its residual field is zero. `options`: the run's loss
    options, for CSAC's settings (the paper's when None).
    """
    T = len(frames.names)
    frame_boxes = frames.boxes if frames.boxes is not None else [torch.zeros(0, 4) for _ in frames.names]
    images = frames.images.to(device)
    depth = torch.cat([model.depth_net(images[i : i + CHUNK]) for i in range(0, T, CHUNK)])
    K = frames.K.to(device)
    ego, residual, inliers, moving = [], [], [], []
    for t0 in range(0, T - 1, CHUNK):
        ts = range(t0, min(t0 + CHUNK, T - 1))
        batch = {"images": torch.stack([images[t : t + 2] for t in ts]), "K": K.expand(len(ts), 3, 3),
                 "boxes": [[frame_boxes[t].to(device), frame_boxes[t + 1].to(device)] for t in ts]}
        pair_depth = torch.stack([depth[t : t + 2] for t in ts])
        # the depths computed above go in as the depth override: DepthNet does not run twice per frame
        out = model(batch, residual_enabled=residual_enabled, overrides={"depth": pair_depth}, pairs=[(1, 0)])
        pair = out.pair(1, 0)
        ego.append(pair.T_2_to_1)  # ego(I_t, D_t, I_t+1, D_t+1) = T_{t->t+1}
        residual.append(pair.residual)
        if frames.boxes is not None:
            result = segment(pair.residual, pair_depth[:, 0], [b[0] for b in batch["boxes"]],
                             **(options or LossOptions()).csac_options())
            inliers.append(result.inlier_map)
            moving.append(motion_segmentation(result))
    return Predictions(
        depth.cpu(), torch.cat(ego).cpu(), torch.cat(residual).cpu(),
        torch.cat(inliers).cpu() if inliers else None, torch.cat(moving).cpu() if moving else None, residual_enabled,
    )


# ----------------------------------------------------------------------------------------------
# Pictures
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ColourRanges:
    """One colour scale for the whole sequence: inverse depth (1/m) at the top of the map, |t_res| at full brightness."""

    inv_depth_max: float
    motion_max: float


def colour_ranges(pred: Predictions) -> ColourRanges:
    """95th percentile of inverse depth (as `viz.depth_range`) and MOTION_PERCENTILE of |t_res| over all frames."""
    inv_depth_max = viz.depth_range(pred.depth.reshape(1, -1))[1]
    motion_max = float(np.percentile(pred.residual.norm(dim=1).numpy(), MOTION_PERCENTILE))
    return ColourRanges(inv_depth_max, max(motion_max, 1e-6))


def pair_panel(frames: Frames, pred: Predictions, t: int, ranges: ColourRanges) -> Figure:
    """Frame t with its boxes, its depth, the residual motion t -> t+1 and (with boxes) the inliers: a 2x2 figure."""
    fig = Figure(figsize=(11.5, 4.4), dpi=100)
    axes = fig.subplots(2, 2)
    image = frames.images[t]
    viz.show_image(axes[0, 0], image, f"frame {frames.names[t]}" + (f": {len(frames.boxes[t])} boxes" if frames.boxes else ""))
    if frames.boxes is not None:
        viz.draw_boxes(axes[0, 0], frames.boxes[t])
    viz.show_depth(axes[0, 1], pred.depth[t], "depth (monocular scale)", vmax=ranges.inv_depth_max, unit=NETWORK_UNITS)
    title = (f"residual motion {frames.names[t]} → {frames.names[t + 1]}" if pred.residual_enabled
             else "residual motion: branch off (phase-1 checkpoint)")
    viz.show_motion(axes[1, 0], pred.residual[t], title, "xz", ranges.motion_max, unit=NETWORK_UNITS)
    if pred.inliers is not None:
        viz.show_image(axes[1, 1], viz.overlay_mask(image, pred.inliers[t]), "CSAC inlier score (red = 1) in the boxes")
        viz.draw_boxes(axes[1, 1], frames.boxes[t])
    else:
        axes[1, 1].axis("off")
        axes[1, 1].text(0.5, 0.5, "no boxes given:\nno CSAC inlier map", ha="center", va="center", fontsize=11)
    fig.tight_layout()
    return fig


def render(fig: Figure) -> np.ndarray:
    """A figure as uint8 RGB [H,W,3]."""
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def write_animation(panels: list[np.ndarray], path: Path, fps: float) -> None:
    """Panels (uint8 RGB [H,W,3], one size) as an animated GIF (Pillow; 256 colours a frame, so colour maps
    band a little: the PNGs are exact) or an MP4 (OpenCV), by the suffix."""
    if path.suffix == ".gif":
        first, *rest = [Image.fromarray(p) for p in panels]
        first.save(path, save_all=True, append_images=rest, duration=int(round(1000 / fps)), loop=0)
        return
    h, w = panels[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    if not writer.isOpened():
        raise RuntimeError(f"OpenCV cannot write the video {path} (codec mp4v)")
    try:
        for p in panels:
            writer.write(cv2.cvtColor(p, cv2.COLOR_RGB2BGR))
    finally:
        writer.release()


def overview(frames: Frames, pred: Predictions, ranges: ColourRanges, path: Path) -> None:
    """The middle pair's panel above the camera path seen from above (z forward to the right, x right downwards)."""
    t = (len(frames.names) - 1) // 2
    panel = render(pair_panel(frames, pred, t, ranges))
    poses = chain_relative_poses(pred.ego.double().numpy())
    fig = Figure(figsize=(11.5, 7.6), dpi=100)
    grid = fig.add_gridspec(2, 1, height_ratios=[4.4, 3.2])
    top = fig.add_subplot(grid[0])
    top.imshow(panel)
    top.axis("off")
    ax = fig.add_subplot(grid[1])
    ax.plot(poses[:, 2, 3], poses[:, 0, 3], "k.-", lw=1, label="camera")
    ax.plot(poses[t, 2, 3], poses[t, 0, 3], "o", color="tab:red", label=f"frame {frames.names[t]} (shown above)")
    ax.set_xlabel("z: forward (monocular scale)")
    ax.set_ylabel("x: right (drawn downwards)")
    ax.invert_yaxis()
    ax.set_title(f"camera path from the predicted ego-motion, {len(frames.names)} frames, seen from above "
                 "(axes scaled separately)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)


# ----------------------------------------------------------------------------------------------
# The command
# ----------------------------------------------------------------------------------------------


def _rotation_deg(T: torch.Tensor) -> float:
    """Rotation angle of a 4x4 transform in degrees."""
    cos = ((torch.trace(T[:3, :3]) - 1.0) / 2.0).clamp(-1.0, 1.0)
    return float(torch.rad2deg(torch.arccos(cos)))


def write_outputs(frames: Frames, pred: Predictions, out: Path, video: str, fps: float, info: dict) -> dict:
    """Every output file of the module docstring; returns the summary written to summary.json."""
    out.mkdir(parents=True, exist_ok=True)
    ranges = colour_ranges(pred)
    for t, name in enumerate(frames.names):
        fmt.write_image(out / "depth" / f"{name}.png", viz.depth_to_rgb(pred.depth[t], ranges.inv_depth_max))
        if t < len(frames.names) - 1:
            fmt.write_image(out / "motion" / f"{name}.png", viz.motion_to_rgb(pred.residual[t], "xz", ranges.motion_max))
            if pred.inliers is not None:
                fmt.write_image(out / "inliers" / f"{name}.png", viz.overlay_mask(frames.images[t], pred.inliers[t]))
    panels = [render(pair_panel(frames, pred, t, ranges)) for t in range(len(frames.names) - 1)]
    animation = out / f"sequence.{video}"
    write_animation(panels, animation, fps)
    overview(frames, pred, ranges, out / "overview.png")
    arrays = {"depth": pred.depth[:, 0].numpy(), "residual": pred.residual.numpy(), "ego": pred.ego.numpy()}
    if pred.inliers is not None:
        arrays["inliers"], arrays["moving"] = pred.inliers[:, 0].numpy(), pred.moving[:, 0].numpy()
    np.savez_compressed(out / "predictions.npz", **arrays)
    write_pose_file(out / "poses.txt", chain_relative_poses(pred.ego.double().numpy()))
    H, W = frames.images.shape[-2:]
    summary = {
        **info,
        "frames": frames.names,
        "input_size": {"height": frames.input_size[0], "width": frames.input_size[1]},
        "network_size": {"height": H, "width": W},
        "K": frames.K.tolist(),
        "K_source": frames.K_source,
        "boxes": frames.boxes is not None,
        "residual_enabled": pred.residual_enabled,
        "finite": {k: bool(np.isfinite(v).all()) for k, v in arrays.items()},
        "depth_range": [float(pred.depth.min()), float(pred.depth.max())],
        "colour_ranges": {"inverse_depth_max": ranges.inv_depth_max, "motion_max": ranges.motion_max},
        "ego_motion": [
            {
                "from": frames.names[t],
                "to": frames.names[t + 1],
                "T": pred.ego[t].tolist(),
                "translation": float(pred.ego[t, :3, 3].norm()),
                "rotation_deg": _rotation_deg(pred.ego[t]),
            }
            for t in range(len(frames.names) - 1)
        ],
        "files": sorted(str(p.relative_to(out)) for p in [animation, out / "overview.png", out / "predictions.npz", out / "poses.txt"]),
    }
    if pred.moving is not None:
        summary["moving_pixels"] = [int(m.sum()) for m in pred.moving]
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def run_infer(
    checkpoint: Path, input_path: Path, out: Path, boxes: Path | None = None, K_file: Path | None = None,
    max_frames: int | None = None, residual: bool = True, video: str = "gif", fps: float = 4.0, device: str = "auto",
) -> dict:
    """Load the model, read and resize the frames, predict, write everything under `out`; returns the summary."""
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a positive finite number, got {fps}")
    if max_frames is not None and (isinstance(max_frames, bool) or not isinstance(max_frames, int) or max_frames < 1):
        raise ValueError(f"max_frames must be a positive integer (or None: every frame), got {max_frames!r}")
    dev = torch.device("cuda" if device == "auto" and torch.cuda.is_available() else "cpu" if device == "auto" else device)
    ckpt = load_checkpoint(checkpoint)
    model, cfg = model_from_checkpoint(ckpt, dev)
    trained = residual_trained(ckpt, cfg)
    frames = load_frames(input_path, (cfg.data.height, cfg.data.width), K_file, boxes, max_frames)
    if residual and not trained:
        print("the checkpoint never trained the residual branch (phase 1 only): residual motion set to zero")
    elif residual and boxes is None and (model.residual_in_boxes or model.rigid_boxes):
        print("this model's residual motion lives in the detection boxes and no --boxes were given: it is zero")
    print(f"{len(frames.names)} frames of {frames.input_size[1]}x{frames.input_size[0]} -> network "
          f"{cfg.data.width}x{cfg.data.height}; K from {frames.K_source}; boxes: {'yes' if boxes else 'no'}")
    pred = predict(model, frames, residual and trained, dev, cfg.loss)
    info = {"checkpoint": str(checkpoint), "input": str(input_path), "preset": cfg.model.preset}
    summary = write_outputs(frames, pred, Path(out), video, fps, info)
    print(f"wrote {out}: {', '.join(summary['files'])}, depth/, motion/" + (", inliers/" if boxes else ""))
    return summary


def _infer_command(args: argparse.Namespace) -> int:
    run_infer(args.checkpoint, args.input, args.out, args.boxes, args.K, args.max_frames, not args.no_residual,
              args.video, args.fps, args.device)
    return 0


def register(subparsers) -> None:
    """Add `dacsac-lite infer`."""
    p = subparsers.add_parser("infer", help="depth, ego-motion, residual motion and inliers of a trained model on a video",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", required=True, type=Path, help="a dacsac-lite checkpoint (.pt)")
    p.add_argument("--input", required=True, type=Path, help="a folder of images or a video file")
    p.add_argument("--out", required=True, type=Path, help="output folder")
    p.add_argument("--boxes", type=Path, help="folder of per-frame box files <frame>.json (enables CSAC inliers)")
    p.add_argument("--K", type=Path, help="3x3 intrinsics in pixels of the input frames (default: FOLDER/cam.txt or KITTI-like)")
    p.add_argument("--max-frames", type=positive_int, help="use only the first N frames")
    p.add_argument("--no-residual", action="store_true", help="residual motion off: depth and ego-motion only")
    p.add_argument("--video", choices=["gif", "mp4"], default="gif", help="animation format (default gif)")
    p.add_argument("--fps", type=positive_float, default=4.0, help="frames per second of the animation")
    p.add_argument("--device", default="auto", help="auto, cpu, cuda, cuda:1 ...")
    p.set_defaults(func=_infer_command)

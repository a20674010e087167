"""Cityscapes reader: `leftImg8bit_sequence` snippets with `camera/*.json` intrinsics, the ego-car crop, and
boxes from `gtFine` instance ids or detections, written to the prepared format (DESIGN §5); the ground-truth
depth of the `disparity` maps.

Layout, as Cityscapes distributes it (Cordts et al., CVPR 2016):

```
ROOT/leftImg8bit_sequence/<split>/<city>/<city>_<seq:06d>_<frame:06d>_leftImg8bit.png   30-frame snippets
ROOT/camera/<split>/<city>/<city>_<seq>_<frame>_camera.json      intrinsic {fx, fy, u0, v0}, extrinsic {...}
ROOT/gtFine/<split>/<city>/<city>_<seq>_<frame>_gtFine_instanceIds.png  (the annotated 20th frame)
ROOT/disparity/<split>/<city>/<city>_<seq>_<frame>_disparity.png      uint16 p, d = (p - 1) / 256 for p > 0
ROOT/detections/<split>/<city>/<city>_<seq>_<frame>_leftImg8bit.json|.txt   optional box source (not shipped)
```

Depth (Table 6): the test frames that have a disparity map (1525 in the real set), depth `= baseline f_x / d`
(the dataset's disparity encoding, as ManyDepth's ground truth).

Crop: SfMLearner's `cityscapes_loader.py` (Zhou et al. 2017, `crop_bottom=True`, "get rid of the car
logo") keeps the top 75 % of the rows; the bonnet of the ego car fills the bottom of every frame. We crop
the 2048x1024 frame to its top 768 rows, then resize to 832x256 (SfMLearner: 416x128), so K keeps
cx, cy (a crop at the top-left corner) and is scaled by (832/2048, 256/768).

gtFine instance ids: `id >= 1000` is `class * 1000 + instance` (person, rider, car, truck, bus, train,
motorcycle, bicycle ...), smaller ids are classes without instances (road, ego vehicle, ...) and count as
no object.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from dacsac_lite.data import format as fmt
from dacsac_lite.data.format import read_image
from dacsac_lite.data.frame import (
    Frame,
    crop_frame,
    find_detection_file,
    read_instance_png,
    resize_frame,
    with_detections,
    with_mask_boxes,
    write_frame,
    write_splits,
)

KEEP_ROWS = 0.75  # SfMLearner's crop_bottom: keep the top 75 % of the rows (the bottom holds the ego car)
_NAME = re.compile(r"^(?P<city>.+)_(?P<seq>\d{6})_(?P<frame>\d{6})_leftImg8bit\.png$")


def read_camera(path: Path) -> tuple[np.ndarray, dict[str, float]]:
    """Read a Cityscapes `*_camera.json` -> (K [3,3] float64 from fx, fy, u0, v0; extrinsic dict)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"missing Cityscapes camera file: {path}")
    try:
        camera = json.loads(path.read_text())
        intrinsic = camera["intrinsic"]
        fx, fy, u0, v0 = (float(intrinsic[k]) for k in ("fx", "fy", "u0", "v0"))
        extrinsic = {k: float(v) for k, v in camera["extrinsic"].items()}
    except (json.JSONDecodeError, KeyError, TypeError, ValueError, AttributeError) as err:
        raise ValueError(f"malformed Cityscapes camera file {path}: {err!r}") from err
    return np.array([[fx, 0.0, u0], [0.0, fy, v0], [0.0, 0.0, 1.0]]), extrinsic


def read_instance_ids(path: Path) -> np.ndarray:
    """Read a gtFine `*_instanceIds.png` -> int32 [H,W] instance ids (0 = no object; ids < 1000 cleared)."""
    ids = read_instance_png(path)
    return np.where(ids >= 1000, ids, 0).astype(np.int32)


@dataclass(frozen=True)
class Snippet:
    """The frames of one `<city>_<seq>` snippet of `leftImg8bit_sequence`."""

    split: str
    city: str
    seq: str
    frames: tuple[int, ...]

    @property
    def name(self) -> str:
        return f"{self.city}_{self.seq}"

    def stem(self, frame: int) -> str:
        return f"{self.city}_{self.seq}_{frame:06d}"

    def image_path(self, root: Path, frame: int) -> Path:
        return Path(root) / "leftImg8bit_sequence" / self.split / self.city / f"{self.stem(frame)}_leftImg8bit.png"

    def instance_path(self, root: Path, frame: int) -> Path:
        return Path(root) / "gtFine" / self.split / self.city / f"{self.stem(frame)}_gtFine_instanceIds.png"

    def camera_path(self, root: Path) -> Path:
        """The snippet's camera file (Cityscapes ships one per annotated frame; any frame's will do)."""
        folder = Path(root) / "camera" / self.split / self.city
        found = sorted(folder.glob(f"{self.city}_{self.seq}_*_camera.json"))
        if not found:
            raise FileNotFoundError(f"missing Cityscapes camera file: {folder}/{self.city}_{self.seq}_*_camera.json")
        return found[0]


def list_snippets(root: Path, split: str = "train") -> list[Snippet]:
    """Every `<city>_<seq>` snippet of `leftImg8bit_sequence/<split>`, sorted."""
    folder = Path(root) / "leftImg8bit_sequence" / split
    if not folder.is_dir():
        raise FileNotFoundError(f"Cityscapes sequence folder not found: {folder}")
    groups: dict[tuple[str, str], list[int]] = {}
    for path in folder.glob("*/*_leftImg8bit.png"):
        match = _NAME.match(path.name)
        if match is None or match["city"] != path.parent.name:
            raise ValueError(f"unexpected Cityscapes file name {path} (expected <city>_<seq>_<frame>_leftImg8bit.png)")
        groups.setdefault((match["city"], match["seq"]), []).append(int(match["frame"]))
    if not groups:
        raise FileNotFoundError(f"no *_leftImg8bit.png under {folder}/<city>/")
    return [Snippet(split, city, seq, tuple(sorted(frames))) for (city, seq), frames in sorted(groups.items())]


def prepare_cityscapes(
    root: Path,
    out_dir: Path,
    split: str = "train",
    width: int = 832,
    height: int = 256,
    detections: Path | None = None,
    min_score: float = 0.0,
    seed: int = 0,
    val_fraction: float = 0.1,
    progress: bool = True,
) -> dict:
    """Cityscapes `leftImg8bit_sequence/<split>` -> prepared sequences `<city>_<seq>` at `width x height`.

    Every frame: top `KEEP_ROWS` of the rows, resized. Boxes: tight boxes of the gtFine instance ids where
    the frame has them (also written as `gt/<frame>.npz` `instance`), otherwise from `detections` (a folder
    mirroring `leftImg8bit_sequence`: `<split>/<city>/<city>_<seq>_<frame>_leftImg8bit.json|.txt`) when given.
    """
    root, out_dir = Path(root), Path(out_dir)
    snippets = list_snippets(root, split)
    cameras = {s.name: read_camera(s.camera_path(root))[0] for s in snippets}
    bar = tqdm(total=sum(len(s.frames) for s in snippets), desc="cityscapes", disable=not progress)
    with_gt = 0
    for snippet in snippets:
        for frame in snippet.frames:
            image_path = snippet.image_path(root, frame)
            item = Frame(image=read_image(image_path), K=cameras[snippet.name])
            instance_path = snippet.instance_path(root, frame)
            if instance_path.is_file():
                item.instance = read_instance_ids(instance_path)
                item = with_mask_boxes(item)
                with_gt += 1
            elif detections is not None:
                stem = image_path.relative_to(root / "leftImg8bit_sequence").with_suffix("")
                item = with_detections(item, find_detection_file(detections, stem), min_score)
            h, w = item.image.shape[:2]
            item = resize_frame(crop_frame(item, 0, 0, w, int(h * KEEP_ROWS)), width, height)
            write_frame(out_dir / snippet.name, frame, item)
            bar.update()
        fmt.write_intrinsics(out_dir / snippet.name, item.K)
    bar.close()
    train, val = write_splits(out_dir, [s.name for s in snippets], val_fraction, seed)
    frames = sum(len(s.frames) for s in snippets)
    return {"sequences": len(snippets), "frames": frames, "frames_with_gtFine": with_gt, "train": len(train),
            "val": len(val)}  # fmt: skip


# ----------------------------------------------------------------------------------------------
# A whole root (the full run's input) and the ground-truth depth
# ----------------------------------------------------------------------------------------------


def prepare_cityscapes_root(root: Path, out: Path, width: int, height: int, progress: bool = True) -> dict:
    """The train snippets into `out/prepared`, without a validation split (the prepared Cityscapes frames have no
    depth to validate on); boxes from gtFine and, where the root has `detections/`, from its detections."""
    detections = Path(root) / "detections"
    return {"train": prepare_cityscapes(
        root, Path(out) / "prepared", split="train", width=width, height=height,
        detections=detections if detections.is_dir() else None, val_fraction=0.0, progress=progress)}  # fmt: skip


def read_cityscapes_depth(disparity_png: Path, camera_json: Path) -> np.ndarray:
    """Cityscapes ground-truth depth [H,W] (0 = none): `baseline f_x / d`, `d = (p - 1) / 256` for p > 0."""
    p = read_instance_png(disparity_png).astype(np.float64)  # a single-channel 16-bit PNG
    K, extrinsic = read_camera(camera_json)
    if "baseline" not in extrinsic:
        raise ValueError(f"Cityscapes camera file {camera_json} has no extrinsic baseline")
    d = np.where(p > 0, (p - 1.0) / 256.0, 0.0)
    with np.errstate(divide="ignore"):
        return np.where(d > 0, extrinsic["baseline"] * K[0, 0] / d, 0.0).astype(np.float32)


def depth_test_frames(root: Path, split: str = "test") -> tuple[list[Frame], list[np.ndarray]]:
    """Every `split` frame with a disparity map -> (its top `KEEP_ROWS`, as prepared; its depth [H,W] at full size)."""
    root = Path(root)
    files = sorted((root / "disparity" / split).glob("*/*_disparity.png"))
    if not files:
        raise FileNotFoundError(f"no Cityscapes disparity map: {root / 'disparity' / split}/<city>/*_disparity.png")
    frames, depths = [], []
    for path in files:
        city, stem = path.parent.name, path.name.removesuffix("_disparity.png")
        camera = root / "camera" / split / city / f"{stem}_camera.json"
        image = read_image(root / "leftImg8bit_sequence" / split / city / f"{stem}_leftImg8bit.png")
        h, w = image.shape[:2]
        frames.append(crop_frame(Frame(image, read_camera(camera)[0]), 0, 0, w, int(h * KEEP_ROWS)))
        depths.append(read_cityscapes_depth(path, camera))
    return frames, depths

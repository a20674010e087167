"""`dacsac-lite prepare ...`: real datasets -> the prepared-sequence format (DESIGN §5).

Paper §4.1: "The input resolution is set to 832 x 256 for KITTI and Cityscapes, and 480 x 320 for Waymo
Open Dataset". Boxes are stored tight (from instance masks) or as detected; the paper's "random margin up to
10 %" of the CSAC prior is drawn anew for every snippet by `SequenceFolder(box_margin=0.1)`.
The datasets are registered downloads: these commands read them from the folders the user names and write
the prepared copy elsewhere; nothing is downloaded and nothing of them ships with the project. The commands
refuse a non-empty `--out` (unless `--overwrite`) and write into a fresh sibling folder that replaces `--out`
only when it is complete (`outputs.staged_folder`): a failed run leaves nothing half-written there. The
readers (`data.kitti`, `data.cityscapes`, `data.waymo`) do the work, with the frame helpers of `data.frame`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from dacsac_lite.cli import fraction, positive_int
from dacsac_lite.data import cityscapes, kitti, waymo
from dacsac_lite.outputs import staged_folder

PAPER_SIZE = {"kitti": (832, 256), "cityscapes": (832, 256), "waymo": (480, 320)}  # (width, height), §4.1


# ----------------------------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------------------------


def _inputs(args: argparse.Namespace) -> list[Path | None]:
    """Every input path of a `prepare` command line (none may lie inside `--out`)."""
    return [v for v in vars(args).values() if isinstance(v, Path) and v is not args.out]


def _add_common(parser: argparse.ArgumentParser, dataset: str, val_fraction: float = 0.1) -> None:
    width, height = PAPER_SIZE[dataset]
    parser.add_argument("--out", type=Path, required=True, help="folder of the prepared dataset (new or empty)")
    parser.add_argument("--overwrite", action="store_true", help="replace a non-empty --out (once the new one is complete)")
    parser.add_argument("--width", type=positive_int, default=width, help=f"prepared width (paper: {width})")
    parser.add_argument("--height", type=positive_int, default=height, help=f"prepared height (paper: {height})")
    parser.add_argument("--val-fraction", type=fraction, default=val_fraction, help="fraction of sequences in val.txt")
    parser.add_argument("--seed", type=int, default=0, help="seed of the train/val split")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _add_boxes(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument("--detections", type=Path, help=f"per-frame detection folder ({what}; .json or .txt)")
    parser.add_argument("--min-score", type=float, default=0.0, help="drop detections scoring below this")


def _run_kitti(args: argparse.Namespace) -> int:
    with staged_folder(args.out, args.overwrite, _inputs(args)) as out:
        summary = kitti.prepare_kitti_raw(
            args.raw, out, width=args.width, height=args.height, eigen_test=args.eigen_test,
            static_frames=args.static_frames, test_scenes=args.test_scenes, detections=args.detections,
            min_score=args.min_score, instances=args.instances, seed=args.seed,
            depth=not args.no_depth, val_fraction=args.val_fraction, progress=not args.no_progress,
        )  # fmt: skip
    print(summary)
    return 0


def _run_kitti_odometry(args: argparse.Namespace) -> int:
    with staged_folder(args.out, args.overwrite, _inputs(args)) as out:
        summary = kitti.prepare_kitti_odometry(
            args.root, out, sequences=args.sequences, width=args.width, height=args.height,
            val_fraction=args.val_fraction, seed=args.seed, progress=not args.no_progress,
        )  # fmt: skip
    print(summary)
    return 0


def _run_kitti_sceneflow(args: argparse.Namespace) -> int:
    with staged_folder(args.out, args.overwrite, _inputs(args)) as out:
        summary = kitti.prepare_kitti_sceneflow(
            args.root, out, calib_root=args.calib, width=args.width, height=args.height,
            val_fraction=args.val_fraction, seed=args.seed, progress=not args.no_progress,
        )  # fmt: skip
    print(summary)
    return 0


def _run_cityscapes(args: argparse.Namespace) -> int:
    with staged_folder(args.out, args.overwrite, _inputs(args)) as out:
        summary = cityscapes.prepare_cityscapes(
            args.root, out, split=args.split, width=args.width, height=args.height, detections=args.detections,
            min_score=args.min_score, seed=args.seed, val_fraction=args.val_fraction,
            progress=not args.no_progress,
        )  # fmt: skip
    print(summary)
    return 0


def _run_waymo(args: argparse.Namespace) -> int:
    with staged_folder(args.out, args.overwrite, _inputs(args)) as out:
        summary = waymo.prepare_waymo(
            args.root, out, width=args.width, height=args.height, depth=not args.no_depth,
            val_fraction=args.val_fraction, seed=args.seed, progress=not args.no_progress,
        )  # fmt: skip
    print(summary)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `prepare kitti|kitti-odometry|kitti-sceneflow|cityscapes|waymo`."""
    prepare = subparsers.add_parser("prepare", help="convert a real dataset to the prepared format")
    datasets = prepare.add_subparsers(dest="dataset", required=True)

    p = datasets.add_parser("kitti", help="KITTI raw (date folders with *_sync drives)")
    p.add_argument("--raw", type=Path, required=True, help="KITTI raw root holding the date folders")
    _add_common(p, "kitti")
    p.add_argument("--eigen-test", type=Path, help="eigen_test_files.txt: export its ground truth, skip its drives")
    p.add_argument("--static-frames", type=Path, help="static_frames.txt: frames left out (car standing still)")
    p.add_argument("--test-scenes", type=Path, help="test_scenes.txt: drives left out of training")
    _add_boxes(p, "mirrors the raw tree, e.g. DET/2011_09_26/2011_09_26_drive_0001_sync/image_02/data/0000000000")
    p.add_argument("--instances", type=Path, help="instance-id PNG folder mirroring the raw tree (boxes from masks)")
    p.add_argument("--no-depth", action="store_true", help="do not write LiDAR ground-truth depth")
    p.set_defaults(func=_run_kitti)

    p = datasets.add_parser("kitti-odometry", help="KITTI odometry (sequences/NN/image_2, poses/NN.txt)")
    p.add_argument("--root", type=Path, required=True, help="folder holding sequences/ and poses/")
    p.add_argument("--sequences", nargs="+", default=["09", "10"], help="sequence numbers (default: 09 10)")
    _add_common(p, "kitti")
    p.set_defaults(func=_run_kitti_odometry)

    p = datasets.add_parser("kitti-sceneflow", help="KITTI scene flow 2015 (training/image_2 ...)")
    p.add_argument("--root", type=Path, required=True, help="folder holding training/ of data_scene_flow")
    p.add_argument(
        "--calib", type=Path, required=True, help="folder holding training/calib_cam_to_cam of data_scene_flow_calib"
    )
    _add_common(p, "kitti", val_fraction=1.0)
    p.set_defaults(func=_run_kitti_sceneflow)

    p = datasets.add_parser("cityscapes", help="Cityscapes leftImg8bit_sequence + camera (+ gtFine)")
    p.add_argument("--root", type=Path, required=True, help="folder holding leftImg8bit_sequence/, camera/, gtFine/")
    p.add_argument("--split", default="train", help="train, val or test")
    _add_common(p, "cityscapes")
    _add_boxes(p, "mirrors leftImg8bit_sequence, e.g. DET/train/aachen/aachen_000000_000019_leftImg8bit")
    p.set_defaults(func=_run_cityscapes)

    p = datasets.add_parser("waymo", help="Waymo Open Dataset v2 parquet components (needs the 'waymo' extra)")
    p.add_argument("--root", type=Path, required=True, help="folder holding camera_image/, camera_calibration/, ...")
    _add_common(p, "waymo")
    p.add_argument("--no-depth", action="store_true", help="do not project LiDAR ground-truth depth")
    p.set_defaults(func=_run_waymo)

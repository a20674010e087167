"""`dacsac-lite eval depth|sceneflow|motionseg|vo`: evaluate prediction files, print the paper's table layouts.

File formats:
- depth: predictions `.npy` [N,H,W] depth (or disparity with `--disparity`), or `.npz` holding `depth` or
  `disp`; ground truth `.npz` with `data` [N,H,W] or `data_0000`, `data_0001`, ... = the N ground-truth depth
  maps [H,W] in metres, 0 = no measurement (`prepare kitti --eigen-test` writes `depth_0000`, ..., also read);
  optional `--obj-masks` `.npz` with `data` (or `data_0000`, ...) = N object masks [H,W] at ground-truth size
  (Table 2's "obj"). Files are read without unpickling: Monodepth2's `gt_depths.npz` holds a pickled object
  array, which is refused; store its maps as `data_0000`, ... once, in a Python you trust the file in.
- sceneflow: `--pred DIR` with `disp_0/`, `disp_1/`, `flow/` KITTI PNGs against the KITTI 2015 `training/`
  folder (`disp_occ_0/`, `disp_occ_1/`, `flow_occ/`, `obj_map/`), file names as the ground truth's.
- motionseg: `--pred DIR` of PNG masks (> 0 = object), `--gt DIR` of instance masks (PNG id maps or VIS-style
  `.npy`), matched by file stem; boxes are the ground-truth objects' tight boxes.
- vo: KITTI pose files (camera-to-world 3x4 per line), `--gt` and `--pred` lists in the same order.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from dacsac_lite.eval import depth, motionseg, odometry, sceneflow

DEPTH_COLUMNS = [("AbsRel", "abs_rel"), ("SqRel", "sq_rel"), ("RMSE", "rmse"), ("RMSE log", "rmse_log"),
                 ("d<1.25", "a1"), ("d<1.25^2", "a2"), ("d<1.25^3", "a3")]


def format_table(header: list[str], rows: list[list[str]]) -> str:
    """Plain-text table with right-aligned columns."""
    widths = [max(len(str(r[i])) for r in [header] + rows) for i in range(len(header))]
    lines = ["  ".join(str(c).rjust(w) for c, w in zip(line, widths)) for line in [header] + rows]
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)


def _numbered(files: list[str], key: str) -> list[str]:
    """The names `key_0`, `key_1`, ... among `files`, in numeric order."""
    names = [k for k in files if k.startswith(f"{key}_") and k[len(key) + 1 :].isdigit()]
    return sorted(names, key=lambda k: int(k[len(key) + 1 :]))


def _load_npz_list(path: Path, keys: tuple[str, ...] = ("data",)) -> list[np.ndarray]:
    """The maps of `.npz` file `path`: array `key` [N,H,W] or arrays `key_0000`, `key_0001`, ... (any sizes),
    for the first of `keys` the file has.

    Never unpickles: an object array (Monodepth2's `gt_depths.npz`) is refused, since loading one can run code.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"missing file: {path}")
    with np.load(path, allow_pickle=False) as data:
        key = next((k for k in keys if k in data.files or _numbered(data.files, k)), None)
        if key is None:
            raise ValueError(f"{path} has no array '{keys[0]}' or '{keys[0]}_0000', ... (found {data.files})")
        try:
            if key in data.files:
                return [np.asarray(a) for a in data[key]]
            return [data[k] for k in _numbered(data.files, key)]
        except ValueError as err:
            if "allow_pickle" not in str(err):
                raise
            raise ValueError(
                f"{path}: '{key}' is a pickled object array, which dacsac-lite never loads (unpickling can run "
                f"code); store the maps as arrays '{key}_0000', '{key}_0001', ... (np.savez(out, **{{f'{key}_{{i:04d}}': m "
                f"for i, m in enumerate(maps)}}), in a Python you trust the file in)"
            ) from None


def load_depth_predictions(path: Path, disparity: bool = False) -> list[np.ndarray]:
    """Predicted depths N x [H,W] from `.npy` (depth, or disparity when `disparity`) or `.npz` (`depth` / `disp`)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"missing prediction file: {path}")
    if path.suffix == ".npz":
        with np.load(path) as data:
            if "depth" in data.files:
                preds, disparity = data["depth"], False
            elif "disp" in data.files:
                preds, disparity = data["disp"], True
            else:
                raise ValueError(f"{path} must hold an array 'depth' or 'disp' (found {data.files})")
    else:
        preds = np.load(path)
    preds = np.asarray(preds, dtype=np.float64)
    if preds.ndim == 4 and preds.shape[1] == 1:
        preds = preds[:, 0]
    if preds.ndim != 3:
        raise ValueError(f"predictions must be [N,H,W], got {preds.shape}")
    if disparity:
        if (preds <= 0).any():
            raise ValueError("predicted disparities must be strictly positive")
        preds = 1.0 / preds
    return list(preds)


def run_depth(args: argparse.Namespace) -> dict:
    preds = load_depth_predictions(args.pred, args.disparity)
    gts = _load_npz_list(args.gt, ("data", "depth"))
    obj = _load_npz_list(args.obj_masks) if args.obj_masks else None
    result = depth.evaluate_depth(gts, preds, args.protocol, not args.no_median_scaling, obj)
    out = {"protocol": args.protocol, "num_images": result.num_images, "all": result.all, "obj": result.obj,
           "scale_median": float(np.median(result.scales)),
           "scale_std": float(np.std(result.scales / np.median(result.scales)))}
    rows = [["all"] + [f"{result.all[k]:.3f}" for _, k in DEPTH_COLUMNS]]
    if result.obj is not None:
        rows.append(["obj"] + [f"{result.obj[k]:.3f}" for _, k in DEPTH_COLUMNS])
    table = format_table(["Region"] + [c for c, _ in DEPTH_COLUMNS], rows)
    summary = f"Scaling ratios | med: {out['scale_median']:.3f} | std: {out['scale_std']:.3f}"
    return {"json": out, "text": f"Depth ({args.protocol}, {result.num_images} images)\n{table}\n{summary}"}


def run_sceneflow(args: argparse.Namespace) -> dict:
    rates = sceneflow.evaluate_folders(args.pred, args.gt, args.kind)
    header = ["Region", "D1", "D2", "Fl", "SF"]
    rows = [[region] + [f"{rates[m][region]:.2f}" for m in ("d1", "d2", "fl", "sf")] for region in ("bg", "fg", "all")]
    text = f"Scene flow outliers (%, KITTI 2015 {args.kind})\n{format_table(header, rows)}"
    return {"json": rates, "text": text}


def run_motionseg(args: argparse.Namespace) -> dict:
    gt_dir, pred_dir = Path(args.gt), Path(args.pred)
    gt_files = sorted([*gt_dir.glob("*.png"), *gt_dir.glob("*.npy")])
    if not gt_files:
        raise FileNotFoundError(f"no ground-truth masks (*.png, *.npy) in {gt_dir}")
    preds, gts = [], []
    for gt_file in gt_files:
        gts.append(motionseg.read_instance_masks(gt_file, args.gt_skip_channels))
        preds.append(motionseg.read_instance_masks(pred_dir / f"{gt_file.stem}.png") > 0)
    ious = np.concatenate([motionseg.object_ious(p, g) for p, g in zip(preds, gts)])
    if ious.size == 0:
        raise ValueError("the ground-truth masks contain no objects")
    out = {"mean_iou": float(ious.mean()), "num_objects": int(ious.size), "num_images": len(gts)}
    table = format_table(["Images", "Objects", "mean IoU"], [[str(len(gts)), str(ious.size), f"{ious.mean():.3f}"]])
    return {"json": out, "text": f"Object segmentation with the box prior\n{table}"}


def run_vo(args: argparse.Namespace) -> dict:
    if len(args.gt) != len(args.pred):
        raise ValueError(f"{len(args.gt)} ground-truth files but {len(args.pred)} prediction files")
    align = None if args.align == "none" else args.align
    out, ate_rows, err_rows = {}, [], []
    for gt_file, pred_file in zip(args.gt, args.pred):
        gt, pred = odometry.read_pose_file(gt_file), odometry.read_pose_file(pred_file)
        ate = odometry.ate(gt, pred, args.snippet)
        errs = odometry.kitti_odometry_errors(gt, pred, align, step=args.step)
        name = Path(gt_file).stem
        out[name] = {"ate": ate, **errs}
        ate_rows.append([name, f"{ate['mean']:.3f} +- {ate['std']:.3f}", str(ate["num_snippets"])])
        err_rows.append([name, f"{errs['t_err']:.2f}", f"{errs['r_err']:.2f}", str(errs["num_segments"])])
    text = (
        f"ATE ({args.snippet}-frame snippets)\n{format_table(['Seq.', 'ATE', 'Snippets'], ate_rows)}\n\n"
        f"KITTI odometry errors (align: {args.align})\n"
        f"{format_table(['Seq.', 't_err (%)', 'r_err (deg/100m)', 'Segments'], err_rows)}"
    )
    return {"json": out, "text": text}


def _runner(fn):
    def run(args: argparse.Namespace) -> int:
        result = fn(args)
        print(json.dumps(result["json"], indent=2) if args.json else result["text"])
        return 0

    return run


def register(subparsers) -> None:
    """Add `eval` with the sub-commands depth, sceneflow, motionseg and vo."""
    parser = subparsers.add_parser("eval", help="evaluate predictions (depth, scene flow, motion segmentation, VO)",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="eval_command", required=True)

    p = sub.add_parser("depth", help="depth metrics (Table 6 layout)", description=depth.__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--pred", required=True, type=Path, help=".npy [N,H,W] depth (or disparity) or .npz with depth/disp")
    p.add_argument("--gt", required=True, type=Path, help=".npz with 'data' = N ground-truth depth maps")
    p.add_argument("--protocol", default="kitti_eigen", choices=sorted(depth.PROTOCOLS))
    p.add_argument("--disparity", action="store_true", help="the .npy holds disparities (depth = 1 / disp)")
    p.add_argument("--no-median-scaling", action="store_true", help="evaluate without per-image median scaling")
    p.add_argument("--obj-masks", type=Path, help=".npz with 'data' = N object masks for the 'obj' row")
    p.add_argument("--json", action="store_true", help="print JSON instead of the table")
    p.set_defaults(func=_runner(run_depth))

    p = sub.add_parser("sceneflow", help="KITTI 2015 D1/D2/Fl/SF outliers (Table 4 layout)",
                       description=sceneflow.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--pred", required=True, type=Path, help="folder with disp_0/, disp_1/, flow/ KITTI PNGs")
    p.add_argument("--gt", required=True, type=Path, help="KITTI 2015 training folder (disp_occ_0, ..., obj_map)")
    p.add_argument("--kind", default="occ", choices=["occ", "noc"], help="ground truth: all (occ) or non-occluded")
    p.add_argument("--json", action="store_true", help="print JSON instead of the table")
    p.set_defaults(func=_runner(run_sceneflow))

    p = sub.add_parser("motionseg", help="object mask mean IoU with the box prior (Table 5 layout)",
                       description=motionseg.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--pred", required=True, type=Path, help="folder of predicted PNG masks (> 0 = object)")
    p.add_argument("--gt", required=True, type=Path, help="folder of ground-truth instance masks (.png / .npy)")
    p.add_argument("--gt-skip-channels", type=int, default=0, help="leading non-instance channels of .npy stacks")
    p.add_argument("--json", action="store_true", help="print JSON instead of the table")
    p.set_defaults(func=_runner(run_motionseg))

    p = sub.add_parser("vo", help="ATE and KITTI t_err / r_err (Tables 7-8 layout)", description=odometry.__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--gt", required=True, nargs="+", type=Path, help="ground-truth KITTI pose files")
    p.add_argument("--pred", required=True, nargs="+", type=Path, help="predicted KITTI pose files (same order)")
    p.add_argument("--align", default="7dof", choices=["7dof", "6dof", "scale", "none"])
    p.add_argument("--snippet", type=int, default=5, help="frames per ATE snippet")
    p.add_argument("--step", type=int, default=10, help="frames between segment starts")
    p.add_argument("--json", action="store_true", help="print JSON instead of the table")
    p.set_defaults(func=_runner(run_vo))

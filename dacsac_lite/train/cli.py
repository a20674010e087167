"""`dacsac-lite train`: run the phases of a YAML config (`configs/*.yaml`), resume or start from a checkpoint.

    dacsac-lite train --config configs/synthetic.yaml
    dacsac-lite train --config configs/synthetic.yaml --set train.lr=1e-4 --set train.phases=[2,3] --init runs/x/phase1.pt
    dacsac-lite train --config configs/synthetic.yaml --resume runs/synthetic/last.pt
    torchrun --nproc_per_node=2 -m dacsac_lite.cli train --config configs/kitti.yaml    # DistributedDataParallel

`dacsac-lite export CKPT OUT --half` writes the weights alone (how data_samples/checkpoints/ was made).

Neither clobbers: `train` refuses a non-empty output folder unless it continues the run there (`--resume
OUT/last.pt`) or `--overwrite` starts a new run in it (the previous run's files are removed first); `export`
refuses an existing OUT unless `--overwrite`, and its own input always.
"""

from __future__ import annotations

import argparse
import json

from dacsac_lite.cli import positive_int
from dacsac_lite.outputs import UsageError, check_new_file
from dacsac_lite.train.config import load_config


def _train_command(args: argparse.Namespace) -> int:
    from dacsac_lite.train.trainer import Trainer, prepare_run_folder

    overrides = list(args.set)
    if args.out is not None:
        overrides.append(f"train.out_dir={args.out}")
    if args.no_progress:
        overrides.append("train.progress=false")
    try:
        cfg = load_config(args.config, overrides)
    except ValueError as err:  # a config no run can use: bad usage
        raise UsageError(str(err)) from err
    prepare_run_folder(cfg.train.out_dir, args.resume, args.overwrite)
    trainer = Trainer(cfg, resume=args.resume, init=args.init)
    metrics = trainer.fit(max_steps=args.max_steps)
    if trainer.dist.is_main:
        print(f"finished at step {trainer.progress['global_step']}; checkpoints and log.jsonl in {cfg.train.out_dir}")
        if metrics:
            print("last validation:", json.dumps({k: round(v, 4) for k, v in metrics.items()}))
    return 0


def _export_command(args: argparse.Namespace) -> int:
    from dacsac_lite.train.checkpoint import save_checkpoint
    from dacsac_lite.train.trainer import load_trained_model

    check_new_file(args.out, args.checkpoint, args.overwrite)
    model, cfg = load_trained_model(args.checkpoint)
    path = save_checkpoint(args.out, cfg, model, half=args.half)
    print(f"wrote {path} ({path.stat().st_size / 2**20:.1f} MiB, {'fp16' if args.half else 'fp32'} weights)")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `dacsac-lite train` and `dacsac-lite export`."""
    p = subparsers.add_parser("train", help="multi-phase training (paper Table 1) from a YAML config")
    p.add_argument("--config", help="YAML config (e.g. configs/synthetic.yaml); defaults = the paper's settings")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field, e.g. --set train.lr=1e-4 (repeatable)")
    p.add_argument("--out", help="output folder (same as --set train.out_dir=...); new or empty unless --resume / --overwrite")
    p.add_argument("--overwrite", action="store_true", help="start a new run in a non-empty output folder (removes the old run's files)")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--resume", help="training checkpoint (e.g. OUT/last.pt) to continue exactly where it stopped")
    group.add_argument("--init", help="checkpoint whose weights start this run (e.g. OUT/phase1.pt with --set train.phases=[2,3])")
    p.add_argument("--max-steps", type=positive_int, help="stop (with a checkpoint) after this many optimiser steps in all")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=_train_command)

    p = subparsers.add_parser("export", help="weights-only copy of a checkpoint (no optimiser / RNG), optionally fp16")
    p.add_argument("checkpoint", help="a checkpoint written by `dacsac-lite train`")
    p.add_argument("out", help="output file (not the input; an existing one only with --overwrite)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    p.add_argument("--half", action="store_true", help="store floating-point tensors as fp16 (half the size)")
    p.set_defaults(func=_export_command)

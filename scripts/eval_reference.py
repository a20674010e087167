"""The reference checkpoint on synthetic streets it never saw: the table of data_samples/checkpoints/README.md.

    python scripts/eval_reference.py CKPT [CKPT ...] [--json OUT.json] [--oracle depth [pose]]

Each checkpoint is scored by `train.validation.validate` (median-scaled depth, the residual's EPE on the moving
cars and its ratio to a zero field's, the moving-car IoU of the CSAC inliers with its baselines; CSAC with the
checkpoint's own loss options) on every snippet of three sets of streets, written once under out/:

- `heldout`: 12 streets of seed 11 (20 frames, 216 snippets), a seed no setting was chosen on (as the ladder's
  `--test`);
- `ci`: the first 2 of those streets (36 snippets), which `tests/test_synthetic_checkpoint.py` recomputes;
- `val`: the 8 validation streets of `scripts/train_reference.sh` (seed 7, 30 frames, 224 snippets; the run's
  log scored 32 of them), written in a folder of their own.

Validation boxes carry the §4.1 random margin, drawn once from the checkpoint's `train.seed`. `--oracle depth`
(or `depth pose`) feeds the true depth (and camera motion) in place of the networks' (`pipeline.oracle_overrides`):
what the same motion weights give when the depth is right.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import torch

from dacsac_lite.data.synthetic import write_splits
from dacsac_lite.train.trainer import build_dataset, load_trained_model
from dacsac_lite.train.validation import evenly_spaced_batches, validate

REPO = Path(__file__).resolve().parents[1]
# name: (root, seed, streets, frames)
STREET_SETS = {
    "heldout": (REPO / "out" / "reference_test11", 11, 12, 20),
    "ci": (REPO / "out" / "reference_ci11", 11, 2, 20),
    "val": (REPO / "out" / "reference_val7", 7, 8, 30),
}


def write_streets(root: Path, seed: int, streets: int, frames: int, size=(64, 208)) -> Path:
    """`streets` synthetic streets of `seed` as the validation split of `root` (written once)."""
    return write_splits(root, {"val": (streets, frames, seed)}, *size)


def score(checkpoint: Path, root: Path, oracle: tuple[str, ...] = ()) -> dict[str, float]:
    """`validate` of the checkpoint on every validation snippet of `root`, with its own config and loss options;
    `oracle`: the ground truths fed in place of the networks' ("depth", "pose"; `--oracle`)."""
    torch.manual_seed(0)
    model, cfg = load_trained_model(checkpoint)
    cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, root=str(root)))
    batches = evenly_spaced_batches(build_dataset(cfg, "val", train=False), 0, cfg.train.batch_size)
    return validate(model, batches, residual_enabled=True, oracle=oracle, options=cfg.loss)


def main() -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoints", nargs="+", type=Path)
    parser.add_argument("--sets", nargs="+", choices=sorted(STREET_SETS), default=list(STREET_SETS))
    parser.add_argument("--json", type=Path, help="write the table here")
    parser.add_argument("--oracle", nargs="+", choices=["depth", "pose"], default=[],
                        help="feed the true depth / camera motion instead of the networks'")
    args = parser.parse_args()
    torch.set_num_threads(1)
    table = {}
    for name in args.sets:
        root = write_streets(*STREET_SETS[name])
        for ckpt in args.checkpoints:
            metrics = score(ckpt, root, tuple(args.oracle))
            table.setdefault(str(ckpt), {})[name] = metrics
            print(f"{ckpt} on {name}: " + ", ".join(f"{k} {v:.4f}" for k, v in metrics.items()), flush=True)
    if args.json:
        args.json.write_text(json.dumps(table, indent=1))
    return table


if __name__ == "__main__":
    main()

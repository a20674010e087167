"""A miniature of the paper's Table 3 (ablation of DAM and CSAC) on the synthetic world, with the CPU preset.

A1: no DAM, no CSAC; A2: CSAC; A3: DAM; A4: DAM + CSAC. "No DAM" is `model.dam_position=none`; "no CSAC"
is `lambda_mr = 0` in phase 3 (CSAC's loss L_mr is the only place CSAC enters training). As in the paper,
models without / with DAM share phase 1 (and here phase 2 too, whose losses do not include L_mr); the runs
branch at phase 3. Metrics on every validation snippet: AbsRel on all and on object pixels (and of a
constant depth, the floor) after phase 1 and phase 3, and the motion-segmentation IoU after phase 3
(`dacsac_lite.train.validation`).

The DAM branch's phases 1-2 with `train.epochs=[10,4,4]` are exactly those of the pretrained run
(runs/pretrained, `dacsac-lite train` with phases 1-3: same config, seed and data order, phase 3 only comes
after; its first steps give the same losses to the last bit), so `--reuse last=runs/pretrained` takes its
phase1.pt / phase2.pt instead of training them again; `--reuse none=runs/ablation/dam_none` does the same
for a finished no-DAM branch. A reused run's config must equal the branch's in every field but `train.phases`.

Run (writes benchmarks/results/ablation.json; the runs go to --out):
    dacsac-lite synth --out out/pretrain_data --sequences 10 --frames 30 --height 64 --width 208 --seed 7
    python benchmarks/bench_ablation.py --data out/pretrain_data --out runs/ablation --set "train.epochs=[10,4,4]"
    python benchmarks/bench_ablation.py --data ... --quick     # smoke run: a few steps per phase

Measured (2-core CPU shared with one or two other training jobs, one torch thread each). Phases 1-2 of the two
branches ran side by side as
    dacsac-lite train --config configs/synthetic.yaml --set data.root=out/pretrain_data \
        --set "train.epochs=[10,4,4]" --set train.progress=false --out runs/pretrained   # 1708 s to phase 2's end
    dacsac-lite train --config configs/synthetic.yaml --set data.root=out/pretrain_data \
        --set "train.epochs=[10,4,4]" --set train.progress=false --set model.dam_position=none \
        --set "train.phases=[1, 2]" --out runs/ablation/dam_none                         # 1557 s
then the four phase-3 runs of 200 steps and the evaluations as
    python benchmarks/bench_ablation.py --data out/pretrain_data --out runs/ablation --set "train.epochs=[10,4,4]" \
        --reuse last=runs/pretrained --reuse none=runs/ablation/dam_none                 # 1336 s
AbsRel on the 56 validation snippets (train.seed=0; A4 is bit-identical to runs/pretrained/phase3.pt):

    model  DAM  CSAC  phase-1 all  obj     phase-3 all  obj     motion IoU
    A1     -    -     0.247        0.868   0.258        0.754   0.016
    A2     -    x     0.247        0.868   0.242        0.635   0.016
    A3     x    -     0.245        0.854   0.242        0.722   0.015
    A4     x    x     0.245        0.854   0.233        0.649   0.020      (constant depth: 0.481)

The paper's direction (Table 3: A4 best on all and obj; DAM a marginal gain in phase 1; CSAC helps most on
objects) holds here for phase 1 (0.245 vs 0.247), for A4 on all pixels, and for CSAC on objects (A1 -> A2:
0.754 -> 0.635, A3 -> A4: 0.722 -> 0.649), but not for A4 on objects: A2 (no DAM) is better (0.635 vs 0.649).
Phase 3 alone again with train.seed=1 (same phase-2 weights; runs/ablation/phase3_seed1) gives all / obj
A1 0.242 / 0.719, A2 0.254 / 0.674, A3 0.238 / 0.646, A4 0.241 / 0.671: one model moves by up to 0.017 on all
pixels, as much as the models differ, and the order changes (A3 best, A2 worst). On both seeds DAM lowers
AbsRel-all in both pairs (A3 < A1, A4 < A2) and CSAC lowers AbsRel-obj without DAM (A2 < A1); every other
comparison flips between the seeds. Phases 1-2 were run once per branch. No model segments the moving cars
(IoU <= 0.021), so CSAC's effect here is not that of a working rigid-motion segmentation.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from dacsac_lite.train.checkpoint import load_checkpoint
from dacsac_lite.train.config import Config, config_differences, load_config
from dacsac_lite.train.trainer import Trainer, build_dataset, load_trained_model
from dacsac_lite.train.validation import evenly_spaced_batches, validate

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "synthetic.yaml"
RESULTS = Path(__file__).resolve().parent / "results" / "ablation.json"
MODELS = {"A1": ("none", 0.0), "A2": ("none", 0.2), "A3": ("last", 0.0), "A4": ("last", 0.2)}  # (DAM, lambda_mr)
DEPTH_KEYS = ("abs_rel", "abs_rel_obj", "abs_rel_constant")


def evaluate(checkpoint: Path, cfg: Config, residual: bool) -> dict[str, float]:
    """Validation metrics of the model in `checkpoint` over the whole validation split of `cfg`."""
    model, _ = load_trained_model(checkpoint)
    val_set = build_dataset(cfg, cfg.data.val_split, train=False)
    return validate(model, evenly_spaced_batches(val_set, 0, cfg.train.batch_size), residual)


def check_reusable(run: Path, cfg: Config) -> None:
    """Raise ValueError unless `run`'s phase1.pt and phase2.pt were trained with `cfg` (up to `train.phases`)."""
    for name in ("phase1.pt", "phase2.pt"):
        saved = load_checkpoint(run / name)["config"]
        if saved["train"]["phases"][:2] != [1, 2]:
            raise ValueError(f"{run / name}: the run must start at phase 1 (train.phases {saved['train']['phases']})")
        diff = config_differences({**saved, "train": {**saved["train"], "phases": cfg.train.phases}}, cfg)
        if diff:
            lines = "\n  ".join(diff)
            raise ValueError(f"{run / name} was trained with another config (saved -> ablation):\n  {lines}")


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="prepared synthetic dataset (with val.txt)")
    parser.add_argument("--out", default="runs/ablation", help="folder of the training runs")
    parser.add_argument("--quick", action="store_true", help="a few steps per phase (smoke run)")
    parser.add_argument("--set", action="append", default=[], help="extra config overrides (all runs)")
    parser.add_argument("--reuse", action="append", default=[], metavar="DAM=RUN_DIR",
                        help="phases 1-2 of branch DAM (none, last) from a finished run with its config (repeatable)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    base = [f"data.root={args.data}", "train.progress=false", *(["train.epochs=[1,1,1]", "train.samples_per_epoch=8"]
                                                               if args.quick else []), *args.set]
    reused = dict(item.partition("=")[::2] for item in args.reuse)
    if not set(reused) <= {"none", "last"} or not all(reused.values()):
        parser.error(f"--reuse takes DAM=RUN_DIR with DAM 'none' or 'last', got {args.reuse}")
    result = {"config": str(CONFIG), "overrides": base, "reused": reused, "models": {}}
    start = time.perf_counter()
    branches = {dam: load_config(CONFIG, [*base, f"model.dam_position={dam}", "train.phases=[1, 2]",
                                          f"train.out_dir={out / f'dam_{dam}'}"]) for dam in ("none", "last")}
    for dam, run in reused.items():
        check_reusable(Path(run), branches[dam])
    shared = {}
    for dam, cfg in branches.items():
        run = Path(reused.get(dam, out / f"dam_{dam}"))
        if dam not in reused:
            Trainer(cfg).fit()
        phase1 = evaluate(run / "phase1.pt", cfg, residual=False)
        shared[dam] = {"init": run / "phase2.pt", "phase1": {k: phase1[k] for k in DEPTH_KEYS}}
    for name, (dam, mr) in MODELS.items():
        cfg = load_config(CONFIG, [*base, f"model.dam_position={dam}", "train.phases=[3]",
                                   f"loss.weights.phase3.mr={mr}", f"train.out_dir={out / name}"])
        Trainer(cfg, init=shared[dam]["init"]).fit()
        final = evaluate(out / name / "phase3.pt", cfg, residual=True)
        result["models"][name] = {"dam": dam != "none", "csac": mr > 0, "phase1": shared[dam]["phase1"],
                                  "phase3": {k: final[k] for k in (*DEPTH_KEYS, "motion_iou")}}
    result["wall_time_s"] = round(time.perf_counter() - start, 1)
    print(f"{'model':<6}{'DAM':>5}{'CSAC':>6}{'p1 all':>9}{'p1 obj':>9}{'p3 all':>9}{'p3 obj':>9}{'const':>9}"
          f"{'IoU':>8}")
    for name, m in result["models"].items():
        p1, p3 = m["phase1"], m["phase3"]
        print(f"{name:<6}{'x' if m['dam'] else '-':>5}{'x' if m['csac'] else '-':>6}{p1['abs_rel']:>9.3f}"
              f"{p1['abs_rel_obj']:>9.3f}{p3['abs_rel']:>9.3f}{p3['abs_rel_obj']:>9.3f}{p3['abs_rel_constant']:>9.3f}"
              f"{p3['motion_iou']:>8.3f}")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2))
    print(f"wrote {RESULTS} ({result['wall_time_s']:.0f} s)")
    return result


if __name__ == "__main__":
    main()

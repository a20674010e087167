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

Seeds (`--seeds N`): each seed (`train.seed` 0..N-1) trains its own two branches and A1-A4, and the tables give
mean +- std over the seeds; for each of the paper's claims (`CLAIMS`: Table 3's "A is better than B" and
Table 5's "CSAC's L_mr raises the moving IoU") the paired difference over the seeds is called "holds" when its
mean exceeds its spread (and 1e-3), "reversed" when it is as far the other way. `--report JSON` reprints a run.

Measured with 3 seeds (the six-part-car world; the CPU preset's schedule, 250 + 100 + 50 steps of phases 1-3, batch 4,
the paper's weights; 24 training streets of seed 1, validation on 72 snippets of 4 streets of seed 7; 2-core
CPU shared with up to four other jobs, 4210 s in all):

    python benchmarks/bench_motion_ladder.py --profile   # writes out/ladder_data (as every non-quick ladder call)
    python benchmarks/bench_ablation.py --data out/ladder_data --out runs/ablation3 --seeds 3 \
        --results benchmarks/results/ablation_seeds.json

    model  DAM CSAC   p1 all         p1 obj         p3 all         p3 obj         (constant depth 0.571)
    A1     -   -      0.308+-0.005   0.785+-0.120   0.275+-0.019   0.820+-0.026
    A2     -   x      0.308+-0.005   0.785+-0.120   0.335+-0.045   0.759+-0.140
    A3     x   -      0.300+-0.043   0.669+-0.142   0.272+-0.032   0.771+-0.052
    A4     x   x      0.300+-0.043   0.669+-0.142   0.327+-0.061   0.712+-0.096

    Table 5   moving IoU      EPE ratio      box alone      Otsu fg        CSAC on the true field
    A3 (L_mr off) 0.000+-0.000   1.003+-0.006   0.618+-0.001   0.338+-0.020   0.614+-0.034
    A4 (L_mr on)  0.023+-0.011   0.987+-0.117   0.618+-0.001   0.349+-0.036   0.628+-0.072

Verdicts (gain = paired mean difference in the paper's direction, spread = its std over the seeds): CSAC on
all pixels is *reversed* (A2 vs A1 -0.060, spread 0.029; A4 vs A3 -0.054, spread 0.031: in this short phase 3
L_mr makes the depth worse); CSAC on object pixels +0.062 / +0.060 within spread (0.136 / 0.135); DAM
(A3 vs A1, A4 vs A2) within spread on both; A4 vs A1 on objects holds (+0.108, spread 0.105), on all pixels
within spread (-0.052, 0.057); L_mr raises the moving IoU (+0.022, spread 0.011: holds), but to 0.023
against 0.618 for the box alone, and the EPE ratio stays at 1 (within spread): the field is not learned in
this budget (the oracle ladder, bench_motion_ladder.py), so no claim about CSAC's segmentation is tested here.

With the oracle ladder's rung-3 recipe (chapter 06, `configs/reference.yaml`'s departures: one motion per box,
its motion along the optical axis and its mask from the search), the same data, schedule and seeds, 1856 s on
the 2-core CPU beside one other training job:

    python benchmarks/bench_ablation.py --data out/ladder_data --out runs/ablation_r3 --seeds 3 \
        --results benchmarks/results/ablation_rung3.json --set loss.weights.phase2.mp=0.17 \
        --set loss.weights.phase2.g=30 --set loss.csac_relative_floor=0.3 --set model.residual_in_boxes=true \
        --set model.rigid_boxes=true --set model.motion_mask=true --set model.box_search=true \
        --set model.box_owner=depth --set model.search_mask=true --set model.search_weight=3 \
        --set model.search_margin=0.01

    model  DAM CSAC   p1 all         p1 obj         p3 all         p3 obj         (constant depth 0.571)
    A1     -   -      0.295+-0.020   0.719+-0.075   0.272+-0.006   0.704+-0.070
    A2     -   x      0.295+-0.020   0.719+-0.075   0.270+-0.005   0.707+-0.059
    A3     x   -      0.320+-0.043   0.650+-0.035   0.284+-0.019   0.631+-0.045
    A4     x   x      0.320+-0.043   0.650+-0.035   0.285+-0.022   0.650+-0.041

    Table 5       moving IoU     EPE ratio      cosine         box alone      Otsu fg        CSAC on the true field
    A1            0.527+-0.021   0.685+-0.050   0.63+-0.03
    A2            0.525+-0.012   0.695+-0.043   0.62+-0.03
    A3 (L_mr off) 0.531+-0.017   0.709+-0.022   0.54+-0.05     0.618+-0.001   0.342+-0.021   0.642+-0.021
    A4 (L_mr on)  0.525+-0.020   0.705+-0.018   0.54+-0.03     0.618+-0.001   0.342+-0.021   0.637+-0.027

Verdicts: the field is learned now (EPE ratio 0.69-0.71 in every model, IoU 0.53 against the Otsu foreground's
0.34), and the paper's L_mr claim does *not* hold: with L_mr the moving IoU is 0.006 lower (spread 0.003:
"reversed", by a hair) and the EPE ratio the same (within spread). In this recipe the search makes each box's mask
(0 or 1) and its motion along the optical axis, so the field CSAC's loss could sharpen is already one vector per
box, and Eq. 5 only has v_x and v_y left to move. DAM on the cars' depth holds (A3 vs A1 +0.073, spread 0.057),
A4 vs A2 on the cars is at the spread (+0.057, 0.059); CSAC on all pixels holds without DAM by a hair (A2 vs A1
+0.002, spread 0.002) and on the cars with DAM is reversed (A4 vs A3 -0.019, spread 0.004); every other
comparison is within the spread. The paper's Table 3 ordering (A4 best) is not reproduced: A3 is best on the cars.

Earlier single-seed run (the one-box-per-car world, longer phases) -- run as:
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

import numpy as np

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


MOTION_KEYS = ("motion_iou", "motion_iou_box", "motion_iou_otsu", "motion_iou_true", "motion_epe_ratio", "motion_cosine")
# the paper's claims, as (better, worse, metric): Table 3 (lower AbsRel) and Table 5 (higher IoU after CSAC)
CLAIMS = [("A2", "A1", "abs_rel"), ("A2", "A1", "abs_rel_obj"), ("A4", "A3", "abs_rel"), ("A4", "A3", "abs_rel_obj"),
          ("A3", "A1", "abs_rel"), ("A3", "A1", "abs_rel_obj"), ("A4", "A2", "abs_rel"), ("A4", "A2", "abs_rel_obj"),
          ("A4", "A1", "abs_rel"), ("A4", "A1", "abs_rel_obj"), ("A4", "A3", "motion_iou"), ("A4", "A3", "motion_epe_ratio")]
LOWER_IS_BETTER = {"abs_rel", "abs_rel_obj", "motion_epe_ratio"}
TIE = 1e-3  # a mean difference below this (the tables' last digit) is no difference


def one_seed(base: list[str], out: Path, reused: dict[str, str]) -> dict:
    """Phases 1-2 of the two DAM branches, then phase 3 of A1-A4 from them: {model: {dam, csac, phase1, phase3}}."""
    branches = {dam: load_config(CONFIG, [*base, f"model.dam_position={dam}", "train.phases=[1, 2]",
                                          f"train.out_dir={out / f'dam_{dam}'}"]) for dam in ("none", "last")}
    for dam, run in reused.items():
        check_reusable(Path(run), branches[dam])
    shared, models = {}, {}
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
        models[name] = {"dam": dam != "none", "csac": mr > 0, "phase1": shared[dam]["phase1"],
                        "phase3": {k: final[k] for k in (*DEPTH_KEYS, *MOTION_KEYS) if k in final}}
    return models


def seed_statistics(per_seed: list[dict]) -> dict:
    """{model: {"phase1"|"phase3": {metric: (mean, std)}}} over the seeds (std with ddof 1; 0 for one seed)."""
    stats = {}
    for name in per_seed[0]:
        stats[name] = {}
        for part in ("phase1", "phase3"):
            values = {k: np.array([s[name][part][k] for s in per_seed]) for k in per_seed[0][name][part]}
            stats[name][part] = {k: (float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0) for k, v in values.items()}
    return stats


def judge_claims(per_seed: list[dict]) -> list[dict]:
    """Each claim of CLAIMS: the mean difference over seeds and whether it holds beyond the seed spread.

    "holds" when the paired difference (better - worse, signed so that > 0 is the paper's direction) is
    positive on average by more than its standard deviation over the seeds and than `TIE`; "reversed" when
    negative by as much; "within spread" otherwise.
    """
    verdicts = []
    for better, worse, key in CLAIMS:
        sign = -1.0 if key in LOWER_IS_BETTER else 1.0
        diff = np.array([sign * (s[better]["phase3"][key] - s[worse]["phase3"][key]) for s in per_seed])
        spread = float(diff.std(ddof=1)) if len(diff) > 1 else float("inf")
        mean = float(diff.mean())
        margin = max(spread, TIE)
        verdict = "holds" if mean > margin else "reversed" if mean < -margin else "within spread"
        verdicts.append({"claim": f"{better} better than {worse} on {key}", "gain": mean, "spread": spread,
                         "verdict": verdict})
    return verdicts


def print_tables(stats: dict, verdicts: list[dict], seeds: int) -> None:
    """Table 3 (AbsRel) and Table 5 (moving IoU before / after CSAC) as mean +- std over the seeds."""
    f = lambda ms: f"{ms[0]:.3f}+-{ms[1]:.3f}"  # noqa: E731
    print(f"Table 3 miniature, {seeds} seed(s): AbsRel after phase 1 / phase 3 (constant depth "
          f"{stats['A1']['phase3']['abs_rel_constant'][0]:.3f})")
    print(f"{'model':<6}{'DAM':>4}{'CSAC':>5}{'p1 all':>15}{'p1 obj':>15}{'p3 all':>15}{'p3 obj':>15}")
    for name, m in stats.items():
        dam, csac = MODELS[name][0] != "none", MODELS[name][1] > 0
        p1, p3 = m["phase1"], m["phase3"]
        print(f"{name:<6}{'x' if dam else '-':>4}{'x' if csac else '-':>5}{f(p1['abs_rel']):>15}{f(p1['abs_rel_obj']):>15}"
              f"{f(p3['abs_rel']):>15}{f(p3['abs_rel_obj']):>15}")
    print("Table 5 miniature: moving-car IoU of the CSAC inliers, L_mr off (A3) / on (A4), with the baselines")
    print(f"{'model':<6}{'IoU':>15}{'EPE ratio':>15}{'box alone':>15}{'Otsu fg':>15}{'true field':>15}")
    for name in ("A3", "A4"):
        p3 = stats[name]["phase3"]
        print(f"{name:<6}" + "".join(f"{f(p3[k]):>15}" for k in ("motion_iou", "motion_epe_ratio", "motion_iou_box",
                                                                   "motion_iou_otsu", "motion_iou_true")))
    for v in verdicts:
        print(f"  {v['claim']:<42} gain {v['gain']:+.3f} (spread {v['spread']:.3f}): {v['verdict']}")


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", help="prepared synthetic dataset (with val.txt); needed unless --report")
    parser.add_argument("--out", default="runs/ablation", help="folder of the training runs")
    parser.add_argument("--quick", action="store_true", help="a few steps per phase (smoke run)")
    parser.add_argument("--seeds", type=int, default=1, help="train.seed 0..N-1, each a full set of runs (out/seed<N>)")
    parser.add_argument("--set", action="append", default=[], help="extra config overrides (all runs)")
    parser.add_argument("--reuse", action="append", default=[], metavar="DAM=RUN_DIR",
                        help="phases 1-2 of branch DAM (none, last) of seed 0 from a finished run with its config (repeatable)")
    parser.add_argument("--results", type=Path, default=RESULTS, help="JSON written here")
    parser.add_argument("--report", type=Path, default=None, metavar="JSON",
                        help="no training: the tables and verdicts of a results JSON written before")
    args = parser.parse_args(argv)
    if args.report:
        saved = json.loads(args.report.read_text())
        stats, verdicts = seed_statistics(saved["per_seed"]), judge_claims(saved["per_seed"])
        print_tables(stats, verdicts, saved["seeds"])
        return {**saved, "models": stats, "claims": verdicts}
    if not args.data:
        parser.error("--data is needed (or --report JSON)")
    if args.seeds < 1:
        parser.error(f"--seeds must be at least 1, got {args.seeds}")
    out = Path(args.out)
    base = [f"data.root={args.data}", "train.progress=false", *(["train.epochs=[1,1,1]", "train.samples_per_epoch=8"]
                                                               if args.quick else []), *args.set]
    reused = dict(item.partition("=")[::2] for item in args.reuse)
    if not set(reused) <= {"none", "last"} or not all(reused.values()):
        parser.error(f"--reuse takes DAM=RUN_DIR with DAM 'none' or 'last', got {args.reuse}")
    start = time.perf_counter()
    per_seed = [one_seed([*base, f"train.seed={s}"], out / f"seed{s}" if args.seeds > 1 else out,
                         reused if s == 0 else {}) for s in range(args.seeds)]
    stats, verdicts = seed_statistics(per_seed), judge_claims(per_seed)
    result = {"config": str(CONFIG), "overrides": base, "reused": reused, "seeds": args.seeds,
              "per_seed": per_seed, "models": stats, "claims": verdicts,
              "wall_time_s": round(time.perf_counter() - start, 1)}
    print_tables(stats, verdicts, args.seeds)
    args.results.parent.mkdir(parents=True, exist_ok=True)
    args.results.write_text(json.dumps(result, indent=2))
    print(f"wrote {args.results} ({result['wall_time_s']:.0f} s)")
    return result


if __name__ == "__main__":
    main()

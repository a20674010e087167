"""The oracle ladder of the residual (object) motion field: how much of it is learned, rung by rung.

Each rung gives the networks more to learn, so a failure can be placed:

- rung 0, supervised: the residual branch fitted to the true field (L2 on every pixel of the pairs
  (s+1, s)) with the true depth and camera motion as inputs: can the network and its output scale
  represent the field at all?
- rung 1, ground-truth depth and pose (`train.oracle=[depth,pose]`), self-supervised: does the objective
  reward the true motion when nothing else is wrong?
- rung 2, ground-truth pose, learned depth (`train.oracle=[pose]`): phase 1 trains the depth, then the
  motion phase;
- rung 3, the full pipeline: the demo's three phases, nothing given.

Rungs 1-3 are `Trainer` runs of `configs/synthetic.yaml` (lite networks, 208x64, batch 4, one thread) with
validation every `--every` steps on streets the model never saw (`train.validation`: EPE ratio, cosine,
moving IoU with its baselines, L_p on moving / static pixels); the motion phases are `--phase2-steps` of
phase 2 (no L_mr) then `--steps` of phase 3, as the paper's scheme orders them. Any config field changes with `--set` (e.g. an objective variant:
`--set loss.photometric_ssim=false`), so every variant of the objective is one command.

    python benchmarks/bench_motion_ladder.py --rung 1 --name paper                      # the paper's settings
    python benchmarks/bench_motion_ladder.py --rung 1 --name l1 --set loss.gammas=[1,0]
    python benchmarks/bench_motion_ladder.py --rung 3 --name demo --steps 50            # demo schedule
    python benchmarks/bench_motion_ladder.py --quick                                    # smoke run

Writes benchmarks/results/ladder/<name>.json (config overrides, every validation record, s/step).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from dacsac_lite.data import format as fmt
from dacsac_lite.data.synthetic import write_dataset
from dacsac_lite.objective import objective, objective_profile
from dacsac_lite.pipeline import gt_residual_overrides, oracle_overrides
from dacsac_lite.train.checkpoint import save_checkpoint
from dacsac_lite.train.config import load_config
from dacsac_lite.train.phases import apply_phase, get_phase
from dacsac_lite.train.trainer import Trainer, phase_of
from dacsac_lite.train.validation import to_device, validate

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "synthetic.yaml"
RESULTS = Path(__file__).resolve().parent / "results" / "ladder"
TRAIN_SEED, VAL_SEED = 1, 7  # the demo's training streets (its `write_dataset(..., seed + 1)`), unseen ones
ORACLE = {1: ["depth", "pose"], 2: ["pose"], 3: []}


def write_ladder_data(root: Path, train: int = 6, val: int = 4, frames: int = 20, size=(64, 208)) -> Path:
    """Training streets of the demo (seed 1) and validation streets of another seed, one prepared root."""
    if (root / "val.txt").exists():
        return root
    names = write_dataset(root, train, frames, *size, seed=TRAIN_SEED, progress=False)
    names_val = write_dataset(root, val, frames, *size, seed=VAL_SEED, progress=False)
    fmt.write_split(root, "train", names)
    fmt.write_split(root, "val", names_val)
    return root


def rung_config(rung: int, root: Path, out: Path, motion: dict[int, int], every: int, overrides: list[str]):
    """The Trainer config of rung 1-3: the demo's, with the oracle, the motion phases' lengths, validation cadence.

    motion: {phase: steps} of the motion phases (2 and/or 3); rung 2 adds phase 1 (250 steps, the demo's),
    rung 3 phases 1 and 2 as the demo has them unless `motion` names phase 2.
    """
    steps = {**({1: 250} if rung in (2, 3) else {}), **({2: 100} if rung == 3 else {}), **motion}
    epochs = [max(steps.get(p, 0) // every, 0) for p in (1, 2, 3)]
    phases = sorted(p for p, n in steps.items() if n > 0)
    return load_config(CONFIG, [
        f"data.root={root}", f"train.out_dir={out}", f"train.oracle={json.dumps(ORACLE[rung])}",
        f"train.phases={phases}", f"train.epochs={epochs}", f"train.samples_per_epoch={4 * every}",
        "train.progress=false", "train.val_snippets=24", *overrides,
    ])


def supervised(cfg, steps: int, every: int) -> list[dict]:
    """Rung 0: the residual branch fitted to the true field, true depth and pose as inputs; validation records."""
    trainer = Trainer(cfg)
    model = trainer.model
    params = apply_phase(get_phase(3), model)
    optimizer = torch.optim.Adam(params, lr=cfg.train.lr)
    records, step, start = [], 0, time.perf_counter()
    while step <= steps:
        for batch in trainer._epoch_batches(3):
            if step % every == 0:
                metrics = validate(model, trainer.validation_batches(), oracle=cfg.train.oracle, options=cfg.loss)
                records.append({"global_step": step, "time": round(time.perf_counter() - start, 1), **metrics})
            if step == steps:
                save_checkpoint(Path(cfg.train.out_dir) / "last.pt", cfg, model)
                return records
            batch = to_device(batch, trainer.device)
            truth = gt_residual_overrides(batch["gt_residual"])
            out = model(batch, overrides=oracle_overrides(batch, cfg.train.oracle), pairs=list(truth))
            loss = sum((p.residual - truth[(p.source, p.target)]).square().sum(1).mean() for p in out.pairs)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            step += 1
        trainer.progress["epoch"] += 1
    return records


def run(
    rung: int, name: str, motion: dict[int, int], every: int, overrides: list[str], root: Path, out: Path,
    init: Path | None = None,
) -> dict:
    """Train rung `rung` (from the weights in `init`, if given) and return its validation records and speed."""
    run_dir = out / name
    cfg = rung_config(rung if rung else 1, root, run_dir, motion, every, overrides)
    steps = sum(motion.values())
    start = time.perf_counter()
    if rung == 0:
        records = supervised(cfg, steps, every)
    else:
        Trainer(cfg, init=init).fit()
        log = [json.loads(line) for line in (run_dir / "log.jsonl").read_text().splitlines()]
        records = [r for r in log if r["kind"] == "val"]
    wall = time.perf_counter() - start
    return {"rung": rung, "name": name, "overrides": overrides, "motion_steps": motion, "wall_s": round(wall, 1),
            "s_per_step": round(wall / max(steps, 1), 3), "records": records}


def descent_cosine(trainer: Trainer, weights: dict, options, a: float = 0.0) -> tuple[float, float]:
    """How well the objective's descent direction at `a` x the true field points to the truth on moving cars.

    Returns (mean over moving pixels of the cosine between -gradient and the true vector, mean over moving
    cars of the cosine between -gradient summed over the car and its mean true motion: the direction a
    rigid motion of the car would take).
    """
    pixel, n_pixel, car, n_car = 0.0, 0, 0.0, 0
    for batch in trainer.validation_batches():
        truth = gt_residual_overrides(batch["gt_residual"])
        field = {k: (a * v).requires_grad_() for k, v in truth.items()}
        out = trainer.model(batch, overrides={**oracle_overrides(batch, ["depth", "pose"]), "residual": field},
                            pairs=list(truth))
        loss, _ = objective(out, batch, weights, options)
        grads = torch.autograd.grad(loss, list(field.values()))
        for (s_, t), g in zip(truth, grads):
            moving, ids = batch["gt_moving"][:, t, 0], batch["gt_instance"][:, t, 0]
            cos = torch.nn.functional.cosine_similarity(-g, truth[(s_, t)], dim=1, eps=1e-12)[moving]
            pixel, n_pixel = pixel + float(cos.sum()), n_pixel + int(cos.numel())
            for b in range(len(ids)):
                for k in torch.unique(ids[b][moving[b]]):
                    m = ids[b] == k
                    down, true = -g[b][:, m].sum(1), truth[(s_, t)][b][:, m].mean(1)
                    car += float(torch.nn.functional.cosine_similarity(down, true, dim=0, eps=1e-12))
                    n_car += 1
    return pixel / max(n_pixel, 1), car / max(n_car, 1)


def profile(root: Path, overrides: list[str], phase: int = 3) -> dict:
    """`objective.objective_profile` of phase `phase`'s weights, averaged over the validation snippets."""
    cfg = rung_config(1, root, Path("/tmp/ladder_profile"), {phase: 1}, 1, overrides)
    trainer = Trainer(cfg)
    weights = phase_of(cfg, phase).weights
    batches = list(trainer.validation_batches())
    table: dict[float, dict[str, float]] = {}
    for batch in batches:
        for a, terms in objective_profile(trainer.model, batch, weights, cfg.loss).items():
            row = table.setdefault(a, {})
            for k, v in terms.items():
                row[k] = row.get(k, 0.0) + v / len(batches)
    for a, row in table.items():
        row["total"] = sum(v for k, v in row.items() if k not in ("s", "h"))
        row["cos_pixel"], row["cos_car"] = descent_cosine(trainer, {k: w for k, w in weights.items() if k != "mc"}, cfg.loss, a)
    return table


def print_table(result: dict) -> None:
    """One line per validation: step, EPE ratio, cosine, moving IoU and its baselines, L_p moving / static."""
    print(f"rung {result['rung']} {result['name']}: {' '.join(result['overrides']) or '(paper settings)'}")
    print("  step  epe_ratio  cosine  iou    box    otsu   true   Lp_mov Lp_stat abs_rel")
    for r in result["records"]:
        f = lambda k: r.get(k, float("nan"))  # noqa: E731
        print(f"  {r['global_step']:>4}  {f('motion_epe_ratio'):9.3f}  {f('motion_cosine'):6.3f}  {f('motion_iou'):.3f}  "
              f"{f('motion_iou_box'):.3f}  {f('motion_iou_otsu'):.3f}  {f('motion_iou_true'):.3f}  "
              f"{f('photometric_moving'):.3f}  {f('photometric_static'):.3f}   {f('abs_rel'):.3f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rung", type=int, choices=[0, 1, 2, 3], default=1)
    parser.add_argument("--name", default=None, help="result name (default rung<N>)")
    parser.add_argument("--steps", type=int, default=600, help="steps of phase 3")
    parser.add_argument("--phase2-steps", type=int, default=0, help="steps of phase 2 before phase 3")
    parser.add_argument("--every", type=int, default=50, help="steps between validations")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override (repeatable)")
    parser.add_argument("--init", type=Path, default=None, help="start from this checkpoint's weights (e.g. a phase-2 run)")
    parser.add_argument("--data", type=Path, default=Path("out/ladder_data"))
    parser.add_argument("--streets", type=int, default=24, help="training streets")
    parser.add_argument("--out", type=Path, default=Path("runs/ladder"))
    parser.add_argument("--quick", action="store_true", help="smoke run: rung 1, 4 steps, tiny data")
    parser.add_argument("--profile", action="store_true", help="no training: the objective from no motion to the truth")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.quick:
        args.steps, args.every, args.data, args.name = 4, 2, args.out / "quick_data", args.name or "quick"
        write_ladder_data(args.data, train=1, val=1, frames=4)
    else:
        write_ladder_data(args.data, train=args.streets)
    name = args.name or f"rung{args.rung}"
    if args.profile:
        table = profile(args.data, args.set)
        keys = list(next(iter(table.values())))
        print(f"objective of phase 3 along a * true field ({' '.join(args.set) or 'paper settings'}); total without s, h")
        print("    a  " + "  ".join(f"{k:>7}" for k in keys))
        for a, row in table.items():
            print(f"  {a:4.2f} " + "  ".join(f"{row[k]:7.4f}" for k in keys))
        return
    motion = {p: n for p, n in ((2, args.phase2_steps), (3, args.steps)) if n > 0}
    result = run(args.rung, name, motion, args.every, args.set, args.data, args.out, args.init)
    print_table(result)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{name}.json").write_text(json.dumps(result, indent=1))
    print(f"wrote {RESULTS / f'{name}.json'} ({result['wall_s']:.0f} s, {result['s_per_step']:.2f} s/step)")


if __name__ == "__main__":
    main()

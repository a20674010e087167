#!/usr/bin/env bash
# Train the reference checkpoint in one call (a GPU machine when one is lent; the CPU works too, for a day):
# writes the streets once, trains configs/reference.yaml (resuming OUT/last.pt when it exists), evaluates on
# streets of another seed and exports the fp16 weights.
#   bash scripts/train_reference.sh [OUT] [KEY=VALUE ...]      # e.g. OUT=runs/reference, extra config overrides
#   MAX_STEPS=3000 bash scripts/train_reference.sh              # stop (with a checkpoint) after 3000 steps in all
#   TRAIN_SEED=1 DATA=out/reference_data bash scripts/train_reference.sh ...   # the 48 streets of seed 1 (session 36)
# Outputs: OUT/{config.yaml,log.jsonl,last.pt,phase*.pt}, OUT/metrics.json, OUT/synthetic_lite.pt (weights, fp16).
set -euo pipefail
cd "$(dirname "$0")/.."
[ -x .venv/bin/python ] || bash scripts/setup.sh
OUT="${1:-runs/reference}"
shift || true
TRAIN_SEED="${TRAIN_SEED:-21}"
DATA="${DATA:-out/reference_data_s$TRAIN_SEED}"
SETS=(--set "data.root=$DATA")
for kv in "$@"; do SETS+=(--set "$kv"); done
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
start=$(date +%s)
# 48 training streets of seed TRAIN_SEED, 8 validation streets of seed 7; written once. The default 21 is a seed
# no other set uses: the demo trains and validates on seed s + 1 (1-5 for its seeds 0-4), the held-out and CI
# streets of scripts/eval_reference.py are seed 11, the validation streets seed 7.
.venv/bin/python -c "import sys; from dacsac_lite.data.synthetic import write_splits
print('data:', write_splits(sys.argv[1], {'train': (48, 30, int(sys.argv[2])), 'val': (8, 30, 7)}, 64, 208))" \
    "$DATA" "$TRAIN_SEED"
RESUME=()
[ -f "$OUT/last.pt" ] && RESUME=(--resume "$OUT/last.pt")
STOP=()
[ -n "${MAX_STEPS:-}" ] && STOP=(--max-steps "$MAX_STEPS")
.venv/bin/dacsac-lite train --config configs/reference.yaml --out "$OUT" "${SETS[@]}" "${RESUME[@]}" "${STOP[@]}" --no-progress
.venv/bin/python - "$OUT" <<'PY'
import json, sys
from pathlib import Path
from dacsac_lite.train.config import load_config
from dacsac_lite.train.trainer import build_dataset, load_trained_model
from dacsac_lite.train.validation import evenly_spaced_batches, validate
out = Path(sys.argv[1])
model, cfg = load_trained_model(out / "last.pt")
run = load_config(out / "config.yaml")
batches = evenly_spaced_batches(build_dataset(run, run.data.val_split, train=False), 0, run.train.batch_size)
metrics = validate(model, batches, residual_enabled=True, options=run.loss)
(out / "metrics.json").write_text(json.dumps(metrics, indent=1))
print(json.dumps({k: round(v, 4) for k, v in metrics.items()}, indent=1))
PY
.venv/bin/dacsac-lite export "$OUT/last.pt" "$OUT/synthetic_lite.pt" --half --overwrite
ls -l "$OUT/synthetic_lite.pt"
echo "train_reference: $(( $(date +%s) - start )) s"

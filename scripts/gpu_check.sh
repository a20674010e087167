#!/usr/bin/env bash
# Checks that need a CUDA GPU (issue 20), prepared to run as one script on a GPU machine; never run in CI.
#
#   bash scripts/gpu_check.sh [OUT_DIR]      # default out/gpu_check; about 5-10 minutes on one H100
#
# 1. geometry: inverse and forward warp at 832x256 batch 4 on the GPU (target: forward_warp upscale 2 <= 2x
#    the inverse warp, as on the CPU);
# 2. CSAC: the library on CUDA against the per-box Python loop on the CPU, 416x128 and 832x256 (aim: 50x);
# 3. host synchronisations: torch.cuda.set_sync_debug_mode("warn") around the forward and backward of a few
#    training steps (the trainer's own once-per-step reads of the loss and gradient norm are outside); every
#    synchronising call site is printed with its count. Value checks are off inside the step (dacsac_lite.
#    valuecheck); what remains is CSAC's and the boxes' (their sizes decide the shapes of what follows);
# 4. training speed: steps/s of phases 1-3, CPU preset and paper preset (832x256 batch 4), fp32 and bf16.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT="${1:-out/gpu_check}"
mkdir -p "$OUT"
PY="${PYTHON:-.venv/bin/python}"
"$PY" -c "import torch; assert torch.cuda.is_available(), 'no CUDA device'; print(torch.cuda.get_device_name())"

echo "== 1. geometry (cuda) =="
"$PY" benchmarks/bench_geometry.py --device cuda --out "$OUT/geometry_cuda.json"

echo "== 2. CSAC: CUDA library vs CPU loop =="
"$PY" benchmarks/bench_csac.py --device cuda --speed-only --out "$OUT/csac_cuda.json"

echo "== 3. host synchronisations in the training step (sync debug mode: warn) =="
"$PY" - "$OUT" <<'EOF'
import collections, json, sys, tempfile, warnings
from pathlib import Path

import torch

from dacsac_lite.data.folders import collate_snippets
from dacsac_lite.data.synthetic import write_dataset
from dacsac_lite.train.config import load_config
from dacsac_lite.train.phases import apply_phase
from dacsac_lite.train.trainer import Trainer, TrainingObjective, phase_of
from dacsac_lite.train.validation import to_device
from dacsac_lite.valuecheck import internal

out = Path(sys.argv[1])
report = {}
with tempfile.TemporaryDirectory() as tmp:
    write_dataset(Path(tmp), 1, 3, 64, 208, seed=0, progress=False)
    cfg = load_config(None, [f"data.root={tmp}", "data.height=64", "data.width=208", "data.val_split=none",
                             "model.preset=lite", "train.batch_size=4", "train.device=cuda", "train.progress=false",
                             f"train.out_dir={tmp}/run"])
    tr = Trainer(cfg)
    batch = to_device(collate_snippets([tr.train_set[0]] * 4), tr.device)
    for index in (1, 2, 3):
        phase = phase_of(cfg, index)
        params = apply_phase(phase, tr.model)
        net = TrainingObjective(tr.model, cfg.loss)
        with internal():
            net(batch, phase)[0].backward()  # warm-up (cuDNN autotuning, lazy initialisation)
        torch.cuda.synchronize()
        sites = collections.Counter()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            torch.cuda.set_sync_debug_mode("warn")
            try:
                for _ in range(3):
                    with internal():
                        total, _ = net(batch, phase)
                        total.backward()
            finally:
                torch.cuda.set_sync_debug_mode("default")
        for w in caught:
            if "synchroniz" in str(w.message):
                sites[f"{Path(w.filename).name}:{w.lineno}"] += 1
        tr.model.zero_grad(set_to_none=True)
        report[f"phase{index}"] = {"sync_calls_per_step": sum(sites.values()) / 3, "sites": dict(sites.most_common())}
        print(f"phase {index}: {sum(sites.values()) / 3:.0f} synchronising calls per step")
        for site, n in sites.most_common():
            print(f"   {n / 3:5.1f} x  {site}")
(out / "sync_debug.json").write_text(json.dumps(report, indent=2))
EOF

echo "== 4. training speed (cuda; CPU preset and paper preset, fp32 and bf16) =="
"$PY" benchmarks/bench_train.py --device cuda | tee "$OUT/train_cuda.txt"
cp benchmarks/results/train.json "$OUT/train_cuda.json"
echo "== 5. the KITTI config's first steps at 832x256 batch 4 on generated KITTI-format data, bf16 off and on =="
STEPS="${GPU_CHECK_STEPS:-200}"
"$PY" -c "
import sys
from pathlib import Path
from dacsac_lite.data import fixtures
root = Path(sys.argv[1])
if not root.is_dir():  # two drives of 60 frames at the KITTI raw size, no scene flow / odometry
    fixtures.write_kitti(root, frames=60, height=375, width=1242, sceneflow_pairs=0, odometry_frames=0)
" "$OUT/kitti_fixture"
[ -f "$OUT/kitti_prepared/train.txt" ] || .venv/bin/dacsac-lite prepare kitti --raw "$OUT/kitti_fixture/raw" \
    --out "$OUT/kitti_prepared" --width 832 --height 256 --no-progress --overwrite
for BF16 in false true; do
    RUN="$OUT/kitti_bf16_$BF16"
    rm -rf "$RUN"
    .venv/bin/dacsac-lite train --config configs/kitti.yaml --out "$RUN" --max-steps "$STEPS" --no-progress \
        --set "data.root=$OUT/kitti_prepared" --set train.device=cuda --set "train.bf16=$BF16" \
        --set train.val_every=0 --set train.checkpoint_every=0
    "$PY" scripts/gpu_check_log.py "$RUN" | tee "$RUN/summary.json"
done
echo "(peak GPU memory of the training step: benchmarks/bench_train.py in section 4)"
echo "results in $OUT"

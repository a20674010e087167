"""Summary of a training run's log.jsonl for scripts/gpu_check.sh: steps/s and whether the loss fell.

    python scripts/gpu_check_log.py RUN_DIR     # prints one JSON object (works on a CPU run too)
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np


def summarise(run: Path, window: int = 20) -> dict:
    """Steps, steps/s (from the records' `time`), mean loss of the first and last `window` steps, skipped steps."""
    records = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines() if line.strip()]
    train = [r for r in records if r.get("kind") == "train"]
    if len(train) < 2:
        raise SystemExit(f"{run}: fewer than two training records in log.jsonl")
    loss = np.array([r["loss"] for r in train])
    w = max(1, min(window, len(loss) // 2))
    seconds = train[-1]["time"] - train[0]["time"]
    summary = {
        "run": str(run), "steps": train[-1]["global_step"], "skipped": sum(r.get("kind") == "skip" for r in records),
        "steps_per_s": round((len(train) - 1) / seconds, 3) if seconds > 0 else None,
        "loss_first": round(float(loss[:w].mean()), 4), "loss_last": round(float(loss[-w:].mean()), 4),
    }
    summary["loss_falls"] = summary["loss_last"] < summary["loss_first"]
    return summary


if __name__ == "__main__":
    print(json.dumps(summarise(Path(sys.argv[1]))))

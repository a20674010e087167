#!/usr/bin/env bash
# Every test: the unit suite, every chapter notebook executed headless under nbval (small: DACSAC_FAST=1), and the
# `>>>` examples of geometry, csac, losses and the shape checker as doctests.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. .venv/bin/activate
# One torch thread: the same numbers on every machine, and no thread spinning when cores are shared.
export DACSAC_FAST="${DACSAC_FAST:-1}" MPLBACKEND=Agg OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
python -m pytest tests notebooks --nbval --nbval-current-env -q --durations=15 "$@" \
    --doctest-modules dacsac_lite/geometry.py dacsac_lite/csac.py dacsac_lite/losses.py dacsac_lite/shapes.py \
    dacsac_lite/box_search.py

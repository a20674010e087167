#!/usr/bin/env bash
# Creates .venv (once) and installs dacsac-lite with its test, notebook and waymo (pyarrow) extras.
# The CPU build of PyTorch is installed first so that nothing pulls a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -x .venv/bin/python ]; then python3 -m venv .venv; fi
. .venv/bin/activate
if ! python -c "import dacsac_lite, nbval, kornia, pyarrow" >/dev/null 2>&1; then
  python -m pip install --quiet --upgrade pip
  python -m pip install --quiet torch==2.13.0
  python -m pip install --quiet -e ".[test,notebooks,waymo]"
fi

#!/usr/bin/env bash
# Install tgm into ./.venv. With no GPU it takes the CPU build of torch (torch==2.13.0; set TGM_TORCH_INDEX to a
# CPU wheel index, e.g. https://download.pytorch.org/whl/cpu, on machines whose pip would otherwise fetch CUDA).
# Usage: bash install.sh [--dev]     (--dev adds the test tools and the browser for the UI test)
set -euo pipefail
cd "$(dirname "$0")"
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
. .venv/bin/activate
python -m pip install -q --upgrade pip >/dev/null
if command -v nvidia-smi >/dev/null 2>&1 && nvidia-smi -L >/dev/null 2>&1; then
  python -m pip install -q "torch>=2.3"
else
  python -m pip install -q "torch==2.13.0" ${TGM_TORCH_INDEX:+--index-url "$TGM_TORCH_INDEX"}
fi
extras="dask"
if [ "${1:-}" = "--dev" ]; then
  extras="dev,dask"
  # the UI end-to-end test drives a real headless Chromium (Debian's package; no browser download)
  if ! command -v chromium >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) \
      || echo "warning: could not install chromium; the browser test will be skipped" >&2
  fi
fi
python -m pip install -q -e ".[${extras}]"
echo "tgm installed in $(pwd)/.venv"

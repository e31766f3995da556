#!/usr/bin/env bash
# Create bench/.venv with Picasso 0.11.3 (+ tifffile, numpy) for compare_picasso.py.
# Idempotent: does nothing if the venv already has the pinned Picasso version.
set -euo pipefail

BENCH_DIR="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
VENV="$BENCH_DIR/.venv"
PICASSO_VERSION="0.11.3"
PY="${PYTHON:-python3}"

# Picasso writes ~/.picasso and numba writes its cache: keep both under bench/.work/.
mkdir -p "$BENCH_DIR/.work/home" "$BENCH_DIR/.work/numba_cache"

if [ ! -x "$VENV/bin/python" ]; then
    echo "setup: creating virtual environment $VENV (with $($PY --version 2>&1))"
    "$PY" -m venv "$VENV"
else
    echo "setup: virtual environment $VENV exists"
fi

installed="$("$VENV/bin/python" -m pip show picassosr 2>/dev/null | sed -n 's/^Version: //p' || true)"
if [ "$installed" = "$PICASSO_VERSION" ] \
    && "$VENV/bin/python" -c "import tifffile, numpy" 2>/dev/null; then
    echo "setup: picassosr $installed, tifffile and numpy already installed; nothing to do"
else
    echo "setup: installing picassosr==$PICASSO_VERSION tifffile numpy (about 2 min, ~1.8 GB)"
    "$VENV/bin/python" -m pip install --upgrade pip
    "$VENV/bin/python" -m pip install "picassosr==$PICASSO_VERSION" tifffile numpy
fi

echo "setup: checking that picasso imports (HOME and NUMBA_CACHE_DIR under $BENCH_DIR/.work)"
HOME="$BENCH_DIR/.work/home" NUMBA_CACHE_DIR="$BENCH_DIR/.work/numba_cache" \
    "$VENV/bin/python" -c "import picasso, picasso.localize; print('setup: picasso', picasso.__version__, 'OK')"
echo "setup: done; run the benchmark with $VENV/bin/python $BENCH_DIR/compare_picasso.py --sim DIR"

#!/usr/bin/env bash
# Builds the mypyc-compiled per-step path (setup.py, ECU_RUNTIME_COMPILE=1) in a copy of the
# checkout's tracked files at DEST, so the checkout itself stays pure Python (an in-place build
# would shadow edited sources with stale extensions). Use it with PYTHONPATH=DEST.
set -euo pipefail
DEST="${1:?usage: tools/build-compiled.sh DEST}"
source "$(dirname "${BASH_SOURCE[0]}")/setup-env.sh"
python -m pip install --quiet "mypy>=1.10"
# mypyc builds C: it needs a compiler and the interpreter's headers.
if ! command -v cc >/dev/null || [ ! -f "$(python -c 'import sysconfig; print(sysconfig.get_paths()["include"])')/Python.h" ]; then
    apt-get install -y --no-install-recommends gcc libc6-dev python3-dev
fi
mkdir -p "$DEST"
git ls-files -z | xargs -0 cp --parents -t "$DEST"
cd "$DEST"
ECU_RUNTIME_COMPILE=1 python setup.py --quiet build_ext --inplace

#!/usr/bin/env bash
# The host suite against the mypyc-compiled per-step path, built in a temporary copy of the
# checkout (tools/build-compiled.sh). Extra arguments go to pytest.
set -euo pipefail
TOOLS="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
BUILD="$(mktemp -d)"
trap 'rm -rf "$BUILD"' EXIT
bash "$TOOLS/build-compiled.sh" "$BUILD"
source "$TOOLS/setup-env.sh"
cd "$BUILD"
ECU_RUNTIME_EXPECT_COMPILED=1 PYTHONPATH="$BUILD" python -m pytest -p no:cacheprovider "$@"

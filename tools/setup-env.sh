#!/usr/bin/env bash
# Creates .venv beside the checkout and installs the project with its test extra (which pulls
# every extra), once per version of pyproject.toml and of this script (a stamp file records what
# was installed). Sourced by main.sh and test.sh. setuptools >= 77 reads pyproject.toml's SPDX
# license; the compiled build (tools/build-compiled.sh) runs setup.py with the venv's own.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
PYTHON="${PYTHON:-python3}"
if [ ! -x "$VENV/bin/python" ]; then
    "$PYTHON" -m venv "$VENV"
fi
STAMP="$VENV/.installed-$(cat "$ROOT/pyproject.toml" "${BASH_SOURCE[0]}" | sha256sum | cut -c1-16)"
if [ ! -f "$STAMP" ]; then
    "$VENV/bin/python" -m pip install --quiet --upgrade pip "setuptools>=77"
    "$VENV/bin/python" -m pip install --quiet -e "$ROOT[test]"
    rm -f "$VENV"/.installed-*
    touch "$STAMP"
fi
export PATH="$VENV/bin:$PATH"
cd "$ROOT"

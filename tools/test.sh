#!/usr/bin/env bash
# Lint, format check and the test suite (sets up .venv on first use). Extra arguments go to pytest.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup-env.sh"
ruff check .
ruff format --check .
exec python -m pytest "$@"

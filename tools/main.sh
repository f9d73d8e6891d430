#!/usr/bin/env bash
# The main job on the shipped calibration (sets up .venv on first use).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup-env.sh"
exec ecu-runtime design --calibration calibrations/lean_burn_e85.toml "$@"

#!/usr/bin/env bash
# The main job: the closed loop on the virtual engine, fuel-switch-step scenario, plots and
# metrics.json in out/fuel-switch-step, replacing the outputs of its last run there (--force; sets
# up .venv on first use). Extra arguments go to `ecu-runtime sim`, e.g. --scheme scheduled --json.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup-env.sh"
exec ecu-runtime sim --scenario fuel-switch-step --out out/fuel-switch-step --force "$@"

#!/usr/bin/env bash
# The results tables of docs/sweeps.md: built-in scenarios over seeds 100-199 (not used for tuning),
# with sigma_px = 0 and with the scenario's default sigma_px, printed by `shapeservo sweep --markdown`.
# With --vary, each seed also draws its conditions ([vary]): every arm's desired patch moved by up to
# 20 or 50 mm along each world axis and turned by up to 10 deg, and (PBD worlds) the world's beta drawn
# log-uniformly in [0.3, 1].
# usage: scripts/sweep_table.sh [--vary] [OUT_ROOT (default sweeps)] [SEEDS (default 100-199)] [NAME ... (default: all built-ins)]
# Resumable: run it again with the same OUT_ROOT and only missing runs are computed.
set -euo pipefail
vary=0
if [ "${1:-}" = --vary ]; then
  vary=1
  shift
fi
out=${1:-sweeps}
seeds=${2:-100-199}
shift $(($# < 2 ? $# : 2))
names=("$@")
if [ ${#names[@]} -eq 0 ]; then
  read -r -a names <<< "$(python -c "from shapeservo.scenario import builtin_names; print(' '.join(builtin_names()))")"
fi
for name in "${names[@]}"; do
  read -r sigma engine <<< "$(python -c "
import tomllib
from importlib import resources
d = tomllib.loads((resources.files('shapeservo') / 'scenarios' / '$name.toml').read_text())
print(d['noise']['sigma_px'], d.get('world', {}).get('engine', 'pbd'))")"
  sets=()
  if [ $vary = 1 ]; then
    sets+=(--set "vary.desired_position_m=0.02,0.05" --set "vary.desired_rotation_deg=10")
    if [ "$engine" = pbd ]; then
      sets+=(--set "vary.true_bending=[0.3, 1.0]")
    fi
  fi
  shapeservo sweep "$name" --seeds "$seeds" "${sets[@]}" --set "noise.sigma_px=0,$sigma" --out "$out/$name" --markdown -q
  echo
done

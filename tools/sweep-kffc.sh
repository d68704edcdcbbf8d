#!/usr/bin/env bash
# Sweeps the feedforward's K_ffc over the shipped scenarios and prints total RMSE (mm), to find
# its best-tuned setting per scenario. Usage: tools/sweep-kffc.sh [path/to/r4]
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
r4="${1:-$here/target/release/r4}"
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
printf '%-8s %-24s %s\n' K_ffc scenario rmse_total_mm
for k in 0.625 0.675 0.725 0.775 0.825; do
  mkdir -p "$tmp/$k/controllers"
  sed "s/^k_ffc = .*/k_ffc = $k/" "$here/config/controllers/feedforward.toml" > "$tmp/$k/controllers/feedforward.toml"
  for s in pick-place-alternating paper-20g-200g paper-30g-unloaded; do
    v=$("$r4" sim --config-dir "$tmp/$k" --scenario "$s" --controller feedforward --json |
        python3 -c 'import json,sys; print("%.3f" % (json.load(sys.stdin)["rmse_m"]["total"] * 1e3))')
    printf '%-8s %-24s %s\n' "$k" "$s" "$v"
  done
done

#!/usr/bin/env bash
# The station-keeping checks of issue 12, as the README reports them:
#   1. 30-s flights of the stateful model, stand and kneel x subjects 1-3 x two fresh seeds
#      (flights 100 and 101: seeds no default campaign flies), judged by `flightlog hold`;
#   2. `sitl run --subject kneel` for seeds 1-5;
#   3. the default campaign (60 flights): MAE and the paired comparison (from the CNN
#      enable, and over the whole flight), follow quality, the in-field figure.
#
# usage: scripts/station_keeping.sh OUT_DIR [WORKERS]
set -euo pipefail
out=${1:?output directory}; workers=${2:-2}
mkdir -p "$out/kneel"

sitl campaign --out "$out/hold30" --models stateful --duration 30 --first-flight 100 \
  --flights 2 --workers "$workers"
flightlog hold "$out/hold30" --by model,scenario | tee "$out/hold30.txt"
flightlog hold "$out/hold30" --json > "$out/hold30.json"

for seed in 1 2 3 4 5; do
  rc=0
  sitl run --subject kneel --seed "$seed" --out "$out/kneel/kneel-s$seed.mcap" --force \
    > "$out/kneel/kneel-s$seed.txt" || rc=$?
  echo "kneel seed $seed: exit $rc"
done
flightlog hold "$out/kneel" --by model,scenario | tee "$out/kneel.txt"

sitl campaign --out "$out/campaign" --workers "$workers"
flightlog mae "$out/campaign" | tee "$out/campaign-mae.txt"
flightlog compare "$out/campaign" | tee "$out/campaign-compare.txt"
flightlog compare "$out/campaign" --window whole | tee "$out/campaign-compare-whole.txt"
flightlog hold "$out/campaign" | tee "$out/campaign-hold.txt"
flightlog plot "$out/campaign" --out "$out/infield.png"

#!/usr/bin/env bash
# The runs behind the README's model-comparison tables (issue 5): six seed pairs of
# stateless vs MLP, and the other three fusion variants on seed 1, all on one schedule.
#
# Schedule: EPOCHS (default 24) epochs of EPOCH_SAMPLES (default 4,096) samples (98k
# training images with the defaults), one thread per run, two runs at a time on a 2-core
# machine.
# A fixed epoch count, not a time budget, so that every run sees the same training whatever
# the machine's load: the pairs differ only by the model.
#
# usage: scripts/train_comparison.sh DATA_DIR RUNS_DIR [PARALLEL] [EPOCHS] [EPOCH_SAMPLES]
# (the README says which schedule its tables used.)
set -euo pipefail
data=${1:?dataset directory}; runs=${2:?runs directory}; parallel=${3:-2}; epochs=${4:-24}
epoch_samples=${5:-4096}
mkdir -p "$runs"
jobs=()
for seed in 1 2 3 4 5 6; do
  for model in stateless mlp; do jobs+=("$model $seed"); done
done
for model in single fc double; do jobs+=("$model 1"); done
printf '%s\n' "${jobs[@]}" | xargs -P "$parallel" -L 1 bash -c '
  model=$0 seed=$1
  perception train --model "$model" --data "'"$data"'" --seed "$seed" \
    --out "'"$runs"'/$model-s$seed" --epochs "'"$epochs"'" --epoch-samples "'"$epoch_samples"'" --threads 1 \
    --max-minutes 60 --quiet > "'"$runs"'/$model-s$seed.log" 2>&1 \
    && echo "done $model-s$seed" || echo "FAILED $model-s$seed"'

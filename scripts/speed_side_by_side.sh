#!/usr/bin/env bash
# The speed figures of docs/speed.md, this checkout against an earlier revision, alternating
# so that machine noise hits both alike (run it on a quiet machine):
#   1. `sitl bench --repeats 5` and `sitl bench --closed-loop --repeats 5`, twice each side;
#   2. `perception dataset --n 2048 --workers 1`, five times each side (the rate it prints);
#   3. `python -m bench.render` and the kneel command (`/usr/bin/time`, three runs) each side;
#   4. the default campaign (`sitl campaign`, 2 workers), twice each side.
# The base runs from a detached worktree on this checkout's virtual environment (its
# kernels compile once there first).
#
# usage: scripts/speed_side_by_side.sh BASE_REV OUT_DIR   (in the project's virtual environment)
set -euo pipefail
base_rev=${1:?base revision}; out=${2:?output directory}
command -v sitl > /dev/null || { echo "$0: no sitl here: activate the project's virtual environment" >&2; exit 2; }
here=$(git rev-parse --show-toplevel)
mkdir -p "$out"
base=$(mktemp -d)/base
git -C "$here" worktree add -q --detach "$base" "$base_rev"
trap 'git -C "$here" worktree remove --force "$base"' EXIT

side() {  # side NAME COMMAND...: run COMMAND in that side's tree
    local dir=$here; [ "$1" = base ] && dir=$base
    shift
    (cd "$dir" && PYTHONPATH=$dir "$@")
}
side base python -c "from scene.render import warm_up; warm_up()"

for round in 1 2; do
    for s in base new; do
        side $s sitl bench --repeats 5 --json > "$out/world-$s-$round.json"
        side $s sitl bench --closed-loop --repeats 5 --json > "$out/closed-$s-$round.json"
    done
done
for _ in 1 2 3 4 5; do
    for s in base new; do
        rm -rf "$out/dataset"
        side $s perception dataset --n 2048 --seed 1 --out "$out/dataset" --workers 1 --quiet \
            >> "$out/dataset-$s.txt"
    done
done
rm -rf "$out/dataset"
for s in base new; do
    side $s python -m bench.render > "$out/render-$s.txt"
    for _ in 1 2 3; do
        side $s /usr/bin/time -f "%e" -a -o "$out/kneel-$s.txt" \
            sitl run --subject kneel --out "$out/kneel.mcap" --force > /dev/null
    done
done
for round in 1 2; do
    for s in base new; do
        rm -rf "$out/campaign"
        side $s sitl campaign --out "$out/campaign" --workers 2 | grep "wall" \
            >> "$out/campaign-$s.txt"
    done
done
rm -rf "$out/campaign"
echo "figures in $out: world-*.json, closed-*.json, dataset-*.txt, render-*.txt, kneel-*.txt, campaign-*.txt"

#!/usr/bin/env bash
# Cross-ISA identity (docs/results.md §Identical across machines): the kneel flight
# (`sitl run --subject kneel`, the stateful int8 CNN in its node) flown under environments
# that make each library pick other CPU kernels on this machine; prints one row per case
# with the digests of the whole log and of /perception/prediction (tools.digest), and
# whether the log is the same as the default one. All rows the same: this machine flies
# what any x86-64 CPU with AVX2 flies (the node pins torch to AVX2, perception/node/isa.py;
# the cases stand in for machines with other instruction sets).
#
# usage: scripts/isa_identity.sh [OUT_DIR]     (default: a temporary directory)
set -euo pipefail
out=${1:-$(mktemp -d)}; mkdir -p "$out"
numba_cache=$(mktemp -d)   # NUMBA_CPU_NAME=generic must compile afresh, not load host code
cases=(
  "a default|"
  "b oneDNN AVX512_CORE_AMX|ONEDNN_MAX_CPU_ISA=AVX512_CORE_AMX"
  "c oneDNN AVX2|ONEDNN_MAX_CPU_ISA=AVX2"
  "d numpy no AVX-512|NPY_DISABLE_CPU_FEATURES=X86_V4 AVX512_ICL AVX512_SPR"
  "e numba generic CPU|NUMBA_CPU_NAME=generic NUMBA_CACHE_DIR=$numba_cache"
)
digest() { python -m tools.digest "$1" | python -c '
import json, sys; d = json.load(sys.stdin)["digest"]; print(d["*"], d["/perception/prediction"])'; }
ref=""
printf '| case | environment | log digest (*) | /perception/prediction | same as (a) |\n|---|---|---|---|---|\n'
for c in "${cases[@]}"; do
  name=${c%%|*}; envs=${c#*|}; tag=${name%% *}
  if [ -n "$envs" ] && [ "${envs#NPY_}" != "$envs" ]; then
    NPY_DISABLE_CPU_FEATURES=${envs#NPY_DISABLE_CPU_FEATURES=} \
      sitl run --subject kneel --out "$out/kneel-$tag.mcap" --force > "$out/kneel-$tag.txt" 2>&1
  elif [ -n "$envs" ]; then
    env $envs sitl run --subject kneel --out "$out/kneel-$tag.mcap" --force > "$out/kneel-$tag.txt" 2>&1
  else
    sitl run --subject kneel --out "$out/kneel-$tag.mcap" --force > "$out/kneel-$tag.txt" 2>&1
  fi
  read -r all pred < <(digest "$out/kneel-$tag.mcap")
  [ -z "$ref" ] && ref=$all
  same=$([ "$all" = "$ref" ] && echo yes || echo NO)
  printf '| %s | `%s` | %s | %s | %s |\n' "$name" "${envs:-}" "${all:0:16}" "${pred:0:16}" "$same"
done
rm -rf "$numba_cache"

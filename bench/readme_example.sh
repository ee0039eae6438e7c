#!/bin/bash
# The README's command block, as written, in an empty folder (issue 15: "the README
# examples must work as written"): simulate 2 worlds x 480 s, then extract, register, map,
# label, shard, filter-challenge and validate with no params.yaml there (the shipped
# defaults). Usage: bench/readme_example.sh [WORKDIR] [DURATION_S] [WORLDS]
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
work=${1:-$(mktemp -d)}
mkdir -p "$work" && cd "$work"
export PATH="$root/.venv/bin:$PATH" DRIFT_NO_PROGRESS=1
t0=$(date +%s)
drift-data simulate --out sim --worlds "${3:-2}" --duration-s "${2:-480}" --formats bag,mcap
drift-data extract sim/*.mcap --out extract
drift-data register extract --out register
drift-data map register --extract extract --out map
drift-data label extract --register register --map map --out labels
drift-data shard labels --extract extract --register register --map map --out dataset
drift-data filter-challenge dataset --mode any
drift-data validate dataset
echo "README example in $work: valid, $(( $(date +%s) - t0 )) s"

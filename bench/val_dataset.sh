#!/bin/bash
# A validation dataset from held-out simulated drives, for choosing settings away from
# the test split: other worlds (simulate seed 11 unless given), every sample labelled
# the way test samples are (goals 50-100 m away: split by bag, every bag held out), with
# the project's params otherwise. Score runs on it with
#   python bench/seeds.py dataset --eval-shards WORKDIR/dataset --split test
# Usage: bench/val_dataset.sh [WORKDIR] [SEED] [WORLDS] [DURATION_S]
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
work=${1:-$root/val}
seed=${2:-11}
worlds=${3:-2}
duration=${4:-300}
mkdir -p "$work"
export PATH="$root/.venv/bin:$PATH" DRIFT_NO_PROGRESS=1
cp -r "$root/robots" "$work/"
python - "$root/params.yaml" "$work/params.yaml" "$seed" "$worlds" "$duration" <<'EOF'
import sys

import yaml

src, dst, seed, worlds, duration = sys.argv[1:]
p = yaml.safe_load(open(src))
p["simulate"].update(seed=int(seed), worlds=int(worlds), duration_s=float(duration), out="sim")
p["bags"] = ["sim/*.mcap"]
stems = [f"world_{i:03d}" for i in range(int(worlds))]
p["split"].update(by="bag", test_bags=stems)
open(dst, "w").write(yaml.safe_dump(p, sort_keys=False))
EOF
cd "$work"
t0=$(date +%s)
drift-data simulate --params params.yaml
drift-data extract --out extract --params params.yaml
drift-data register extract --out register --params params.yaml
drift-data map register --extract extract --out map --params params.yaml
drift-data label extract --register register --map map --out labels --params params.yaml
drift-data shard labels --extract extract --register register --map map --out dataset \
  --params params.yaml
echo "validation dataset in $work/dataset (split test), $(( $(date +%s) - t0 )) s"

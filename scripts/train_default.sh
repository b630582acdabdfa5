#!/usr/bin/env bash
# Trains the shipped default and its random-mask ablation; resumable: run it again after a stop.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
RUN=${RUN:-runs/default}
CFG=${CFG:-params/fastmap_default.yaml}
$PY -m fastmap_ros train --config "$CFG" --run-dir "$RUN" --stage tokenizer --threads 2
# the objmask run builds the shared token datasets; the ablation starts once they exist
$PY -m fastmap_ros train --config "$CFG" --run-dir "$RUN" --stage transformer --variant objmask --threads 1 &
main=$!
while [ ! -f "$RUN/tokens_val.npz" ]; do sleep 5; kill -0 $main || exit 1; done
$PY -m fastmap_ros train --config "$CFG" --run-dir "$RUN" --stage transformer --variant random --threads 1
wait $main

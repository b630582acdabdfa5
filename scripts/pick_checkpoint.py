#!/usr/bin/env python3
"""Compare model files (e.g. the per-checkpoint snapshots of a fine-tuning run) on objmask50
tuning cases of the held-out floors: seed 1 by default, not the seed-0 cases the README reports.

    .venv/bin/python scripts/pick_checkpoint.py runs/finetune/fastmap_objmask_step*.safetensors \
        --reference fastmap_ros/models/fastmap_default.safetensors --cases 200

Prints one row per model and names the pick: the highest mIoU_masked among the models whose sSR
and GL@1m are not below the reference's on the same cases (the reference itself if none is).
--min-ssr X replaces the reference's sSR by X in that rule (for the context decoder, which trades
some sSR for masked-cell IoU: X = 46, the model issue's bar).
"""
import argparse
import os
import re
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from fastmap_ros.training.evaluate import (add_tuning_args, evaluate, model_predictor, tuning_cases,  # noqa: E402
                                           TUNING_COLUMNS, tuning_row)
from fastmap_ros.runtime.inference import FastMap  # noqa: E402


def _step(path):
    m = re.search(r'step(\d+)', os.path.basename(path))
    return int(m.group(1)) if m else -1


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('models', nargs='+')
    ap.add_argument('--reference', required=True)
    add_tuning_args(ap)
    ap.add_argument('--min-ssr', type=float, default=None, help="sSR bar instead of the reference's")
    args = ap.parse_args(argv)
    val, cases = tuning_cases(args, args.reference)
    print(f'{len(cases)} tuning cases from {val} (seed {args.seed})')
    rows = {}
    for path in [args.reference] + sorted(args.models, key=_step):
        r = evaluate(model_predictor(FastMap(path, threads=args.threads), True), cases)
        rows[path] = r
        print(tuning_row(os.path.basename(path), r), flush=True)
    ref = rows[args.reference]
    min_ssr = ref['sSR'] if args.min_ssr is None else args.min_ssr
    ok = [p for p in args.models if rows[p]['sSR'] >= min_ssr and rows[p]['GL@1m'] >= ref['GL@1m']]
    pick = max(ok, key=lambda p: rows[p]['mIoU_masked']) if ok else args.reference
    print(f'columns: {", ".join(TUNING_COLUMNS)}\npick: {pick}')
    return 0


if __name__ == '__main__':
    sys.exit(main())

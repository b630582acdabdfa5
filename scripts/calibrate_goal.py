#!/usr/bin/env python3
"""Fit the context decoder's goal offset on objmask50 tuning cases of the held-out floors (seed 1
by default, not the seed-0 cases the README reports) and write a model file that carries it.

    .venv/bin/python scripts/calibrate_goal.py runs/context/fastmap_context_step2000.safetensors \\
        --output fastmap_ros/models/fastmap_default.safetensors --cases 200

The offset is added to the logit of each case's goal layer, so it moves only the goal layer's 0.5
threshold. Trained for IoU, the decoder predicts a goal object only where it is sure: high goal
precision, lower sSR. The rule: among the offsets tried, the one with the highest sSR whose goal
precision within 1 m is not below the patch decoder's (the same model without the context decoder)
on the same cases; the smaller offset on ties. The offset is in the config metadata.
"""
import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from fastmap_ros.checkpoint import load_context_decoder, load_model, save_model  # noqa: E402
from fastmap_ros.evaluate import (add_tuning_args, evaluate, model_predictor, tuning_cases,  # noqa: E402
                                  TUNING_COLUMNS, tuning_row)
from fastmap_ros.inference import FastMap  # noqa: E402

OFFSETS = (0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('model', help='a model file with a context decoder')
    ap.add_argument('--output', required=True)
    add_tuning_args(ap)
    args = ap.parse_args(argv)
    model = FastMap(args.model, threads=args.threads)
    if model.context is None:
        raise SystemExit(f'{args.model} has no context decoder')
    val, cases = tuning_cases(args, args.model)
    print(f'{len(cases)} tuning cases from {val} (seed {args.seed}); columns: {", ".join(TUNING_COLUMNS)}')
    model.use_context = False
    ref = evaluate(model_predictor(model, True), cases)
    print(tuning_row('patch decoder', ref), flush=True)
    model.use_context = True
    rows = {}
    for offset in OFFSETS:
        model.context.goal_bias = offset
        rows[offset] = r = evaluate(model_predictor(model, True), cases)
        print(tuning_row(f'goal offset {offset:+.1f}', r), flush=True)
    ok = [o for o in OFFSETS if rows[o]['goal_precision_1m'] >= ref['goal_precision_1m']] or [0.0]
    pick = max(ok, key=lambda o: (rows[o]['sSR'], -o))
    print(f'pick: goal offset {pick:+.1f}')
    cfg, tokenizer, transformer, info = load_model(args.model)
    cfg['context_decoder'] = {**cfg['context_decoder'], 'goal_bias': pick}
    info = {**info, 'goal_offset_fitted_on': f'{len(cases)} objmask50 cases of {val}, seed {args.seed}'}
    save_model(args.output, cfg, tokenizer, transformer, info, context=load_context_decoder(args.model, cfg))
    print(f'wrote {args.output}')
    return 0


if __name__ == '__main__':
    sys.exit(main())

#!/usr/bin/env python3
"""Fit the context decoder's per-layer logit offsets on objmask50 tuning cases of the validation
split of params/splits.yaml (Gibson Forkland_0 by default, seed 1; never the test floors the
README reports) and write a model file that carries them. For a residual decoder (kind residual)
it also picks, per layer, plain nearest fill outside that layer's goal cases where the decoder is
worse (nearest_layers), and the goal likelihood with the best GL@1m (goal_output).

    .venv/bin/python scripts/calibrate_offsets.py runs/context/fastmap_context_step2800.safetensors \\
        --output fastmap_ros/models/fastmap_default.safetensors --cases 400

Each layer c gets two offsets (ContextDecoder.offsets / goal_offsets): one for cases whose goal is
c, one for all other cases. An offset moves only that layer's 0.5 threshold. The two pull apart:
mIoU_masked pools each layer over all cases, so a guessed goal object that is not there adds to
the union of its layer, while sSR and the robot want that guess. The fit maximises
mIoU_masked + lam * sSR on the tuning cases, layer by layer over a grid of offsets (both terms
are sums over layers once the offsets are fixed), for a sweep of lam. The rule: the highest
mIoU_masked among those with sSR >= --min-ssr and goal precision within 1 m not below the patch
decoder's (the same model without the context decoder) on the same cases. The default --min-ssr
of 55 is the issue's 46 plus a margin for floors the offsets were not fitted on (the README says
how it was chosen). The model is then evaluated with the picked offsets through FastMap, the path
every tool uses.
"""
import argparse
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from fastmap_ros.runtime.nearest import nearest_fill  # noqa: E402
from fastmap_ros.training.baselines import nearest_observed_fill  # noqa: E402
from fastmap_ros.model.checkpoint import load_context_decoder, load_model, save_model  # noqa: E402
from fastmap_ros.training.evaluate import (add_tuning_args, evaluate, model_predictor, tuning_cases,  # noqa: E402
                                           TUNING_COLUMNS, tuning_row)
from fastmap_ros.runtime.inference import FastMap  # noqa: E402
from fastmap_ros.model.layers import NUM_LAYERS  # noqa: E402
from fastmap_ros.training.metrics import near  # noqa: E402

GRID = np.arange(-6.0, 8.01, 0.5)
LAMBDAS = np.linspace(0.0, 1.0, 2001)


class OffsetStats:
    """Masked intersections and unions per (goal case or not, grid offset, layer), and per case
    the goal layer's hit, predicted cells and predicted cells within 1 m per grid offset.
    With `nearest` given to add(), one more entry after the grid on the non-goal side: plain
    nearest fill for that layer (NEAREST, the decoder's `nearest_layers`)."""

    def __init__(self):
        shape = (2, len(GRID) + 1, NUM_LAYERS)
        self.inter, self.union = np.zeros(shape), np.zeros(shape)
        self.goals, self.hits, self.pred, self.close = [], [], [], []
        self.with_nearest = True

    def add(self, logits: np.ndarray, truth: np.ndarray, observed: np.ndarray, goal: int,
            nearest: np.ndarray = None):
        masked = ~observed
        is_goal = np.arange(NUM_LAYERS) == goal
        self.with_nearest &= nearest is not None
        preds = [(logits + offset) >= 0 for offset in GRID]
        preds.append(nearest >= 0.5 if nearest is not None else np.zeros_like(truth))
        for j, p in enumerate(preds):
            inter = (p & truth & masked).sum((1, 2))
            union = ((p | truth) & masked).sum((1, 2))
            for k, rows in ((0, ~is_goal), (1, is_goal)):
                self.inter[k, j, rows] += inter[rows]
                self.union[k, j, rows] += union[rows]
        pred = ((logits[goal][None] + GRID[:, None, None]) >= 0) & masked
        self.goals.append(goal)
        self.hits.append((pred & truth[goal]).any((1, 2)))
        self.pred.append(pred.sum((1, 2)))
        self.close.append((pred & near(truth[goal])).sum((1, 2)))

    def scores(self, other: np.ndarray, goal: np.ndarray):
        """Grid indices per layer (other: len(GRID) for plain nearest fill) -> (mIoU_masked, sSR,
        goal precision within 1 m), in percent."""
        layer = np.arange(NUM_LAYERS)
        inter = self.inter[0, other, layer] + self.inter[1, goal, layer]
        union = self.union[0, other, layer] + self.union[1, goal, layer]
        keep = union > 0
        rows = np.arange(len(self.goals))
        picked = goal[np.array(self.goals)]
        pred = np.array(self.pred)[rows, picked].sum()
        return (100 * (inter[keep] / union[keep]).mean(), 100 * np.array(self.hits)[rows, picked].mean(),
                100 * np.array(self.close)[rows, picked].sum() / pred if pred else 0.0)

    def best(self, lam: float):
        """Per layer, the (other, goal) grid indices that maximise IoU / layers + lam * sSR share."""
        n = len(self.goals)
        goals = np.array(self.goals)
        hits = np.array(self.hits)
        live = max(1, int((self.union.sum((0, 1)) > 0).sum()))
        other, goal = np.zeros(NUM_LAYERS, int), np.zeros(NUM_LAYERS, int)
        G = len(GRID)
        n_other = G + 1 if self.with_nearest else G
        for c in range(NUM_LAYERS):
            inter = self.inter[0, :n_other, c][:, None] + self.inter[1, :G, c][None]
            union = self.union[0, :n_other, c][:, None] + self.union[1, :G, c][None]
            iou = np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)
            score = iou / live + lam * hits[goals == c].sum(0)[None] / n
            if not inter.any():  # a layer the tuning cases never hit: no evidence for the decoder there
                score = score - union / max(1.0, union.max())
                if self.with_nearest:  # so plain nearest fill, the safe fallback
                    score[G] += 1.0
            # ties: the offsets nearest zero (and the model before plain nearest fill)
            score -= 1e-9 * (np.abs(np.append(GRID, 10.0))[:n_other, None] + np.abs(GRID)[None])
            other[c], goal[c] = np.unravel_index(int(np.argmax(score)), score.shape)
        return other, goal


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('model', help='a model file with a context decoder')
    ap.add_argument('--output', required=True)
    ap.add_argument('--min-ssr', type=float, default=55.0)
    ap.add_argument('--min-precision', type=float, default=None,
                    help="goal precision within 1 m to keep (default: the patch decoder's on the same cases)")
    ap.add_argument('--no-nearest', action='store_true',
                    help='never replace a layer by plain nearest fill (nearest_layers)')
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
    model.context.offsets.zero_()
    model.context.goal_offsets.zero_()
    residual = hasattr(model.context, 'nearest_layers')
    if residual:
        model.context.nearest_layers[:] = False
        model.context.goal_output = 'transformer'
    # goal sources to compare (a residual decoder: its own goal layer, or the transformer's likelihood)
    sources = ('decoder', 'likelihood') if residual else ('decoder',)
    if residual:
        model.context.goal_source = 'decoder'
    stats = {src: OffsetStats() for src in sources}
    for c in cases:
        logits, like = model.context_logits(torch.from_numpy(c.layers.astype(np.float32))[None],
                                            torch.from_numpy(c.observed)[None], torch.tensor([c.goal]))
        nearest = (nearest_fill(c.layers[None].astype(np.float32), c.observed[None])[0]
                   if residual and not args.no_nearest else None)
        logits = logits[0].numpy()
        for src in sources:
            x = logits
            if src == 'likelihood':
                p = like[0].numpy().clip(1e-4, 1 - 1e-4)
                x = logits.copy()
                x[c.goal] = np.log(p / (1 - p))
            stats[src].add(x, c.truth.astype(bool), c.observed, c.goal, nearest)
    zero = int(np.argmin(np.abs(GRID)))
    min_prec = ref['goal_precision_1m'] if args.min_precision is None else args.min_precision
    ok = []
    for src in sources:
        print(f'goal source {src}, no offsets: mIoU_masked %.2f, sSR %.2f, goal precision %.2f'
              % stats[src].scores(np.full(NUM_LAYERS, zero), np.full(NUM_LAYERS, zero)))
        fits = []
        for lam in LAMBDAS:
            other, goal = stats[src].best(lam)
            fits.append((lam, other, goal) + stats[src].scores(other, goal) + (src,))
        feasible = [f for f in fits if f[4] >= args.min_ssr and f[5] >= min_prec]
        if feasible:
            best = max(feasible, key=lambda f: (f[3], -f[0]))
            print(f'  best with sSR >= {args.min_ssr}, goal precision >= {min_prec:.1f}: lam {best[0]:.3f}: '
                  f'mIoU_masked {best[3]:.2f}, sSR {best[4]:.2f}, goal precision {best[5]:.2f}')
            ok.append(best)
    if not ok:
        raise SystemExit(f'no offsets reach sSR {args.min_ssr} with goal precision >= {min_prec:.2f}')
    lam, other, goal, miou, ssr, prec, source = max(ok, key=lambda f: (f[3], -f[0]))
    print(f'pick: goal source {source}, lam {lam:.3f}: mIoU_masked {miou:.2f}, sSR {ssr:.2f}, '
          f'goal precision {prec:.2f}')
    plain = other == len(GRID)
    offsets, goal_offsets = np.where(plain, 0.0, GRID[np.minimum(other, len(GRID) - 1)]).tolist(), GRID[goal].tolist()
    print(f'offsets {offsets}\ngoal offsets {goal_offsets}')
    model.context.offsets[:] = torch.tensor(offsets)
    model.context.goal_offsets[:] = torch.tensor(goal_offsets)
    extra = {}
    if residual:
        print(f'plain nearest fill outside goal cases on: {[n for n, p in zip(model.layer_names, plain) if p]}')
        model.context.nearest_layers[:] = torch.from_numpy(plain)
        model.context.goal_source = source
        scored = {}
        for mode in model.context.GOAL_OUTPUTS:  # the goal likelihood with the best GL@1m
            model.context.goal_output = mode
            scored[mode] = evaluate(model_predictor(model, True), cases)
            print(tuning_row(f'decoder, fitted offsets, goal likelihood: {mode}', scored[mode]))
        mode = max(scored, key=lambda m: (scored[m]['GL@1m'], m == 'transformer'))
        model.context.goal_output = mode
        print(f'goal likelihood: {mode}')
        near_row = evaluate(nearest_observed_fill, cases)
        print(tuning_row('nearest-observed fill', near_row))
        print('| masked IoU per layer | ' + ' | '.join(model.layer_names) + ' |')
        for name, r in (('decoder', scored[mode]), ('nearest fill', near_row)):
            cells = ('-' if v is None else f'{v:.1f}' for v in r['masked_iou_per_layer'])
            print(f'| {name} | ' + ' | '.join(cells) + ' |')
        extra = {'nearest_layers': plain.astype(float).tolist(), 'goal_output': mode, 'goal_source': source}
    else:
        print(tuning_row('context decoder, fitted offsets', evaluate(model_predictor(model, True), cases)))
    cfg, tokenizer, transformer, info = load_model(args.model)
    fitted = {k: v for k, v in cfg['context_decoder'].items() if k != 'goal_bias'}
    cfg['context_decoder'] = {**fitted, 'offsets': offsets, 'goal_offsets': goal_offsets, **extra}
    info = {k: v for k, v in info.items() if k != 'goal_offset_fitted_on'}
    info['offsets_fitted_on'] = f'{len(cases)} objmask50 cases of {val}, seed {args.seed}'
    save_model(args.output, cfg, tokenizer, transformer, info, context=load_context_decoder(args.model, cfg))
    print(f'wrote {args.output}')
    return 0


if __name__ == '__main__':
    sys.exit(main())

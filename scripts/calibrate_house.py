#!/usr/bin/env python3
"""Fit the house-scale completion's keep / add thresholds (runtime/house_map.py) on robot states of
the val splits (params/splits.yaml: Gibson Forkland_0, the ProcTHOR val houses; clean and at
`medium` noise; never the test floors) and write a model file that carries them.

    .venv/bin/python scripts/calibrate_house.py runs/house/fastmap_house.safetensors \\
        --output fastmap_ros/model/weights/fastmap_default.safetensors

For every val state, the starting point of the unseen cells (house_map.starting_point with no
goal: nearest fill) and the house network's probabilities give, per layer, 2-D histograms over (the
start draws the layer or not, the house probability) of the unseen cells where it decides
(farther than house_map.HOUSE_NEAR_M from what was seen), split by the truth. A pair (keep, add)
decides a layer: drawn where the start draws it and the house probability is at least
keep, or where it does not and the probability is at least add. Each layer's pair is fitted alone,
on a grid, from the histograms:
- an object layer: the highest IoU on the unseen cells the truth labels floor or an object (the
  protocol's mIoU), mean of the two datasets (one without the layer counts 0 where the layer is
  drawn there), with add no lower than --min-add (an object drawn on a faint probability would win
  cells from every other layer);
- floor: the highest mean of that IoU and the free-space IoU (floor against floor on the unseen cells
  of the home's bounding box), among the pairs that paint at most --outside-share of nearest fill's
  floor on unseen cells outside the home (walls, outside), in each dataset.
The result is then measured through MapCompleter (eval --protocol robot) by the caller.
"""
import argparse
import json
import os
import sys

import numpy as np
from safetensors.torch import load_file

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from msg_adapters import labels_to_layers  # noqa: E402

from fastmap_ros.model.checkpoint import read_metadata, write_model_file  # noqa: E402
from fastmap_ros.model.layers import RESOLUTION_M  # noqa: E402
from fastmap_ros.runtime.inference import FastMap  # noqa: E402
from fastmap_ros.runtime.house_map import far_cells, layer_probabilities, starting_point  # noqa: E402
from fastmap_ros.runtime.tiling import complete_map  # noqa: E402
from fastmap_ros.training.house_train import nearest_labels  # noqa: E402
from fastmap_ros.training.noisy_states import NoisyStates  # noqa: E402
from fastmap_ros.training.prior_train import StateSet  # noqa: E402
from fastmap_ros.training.robot_metrics import bounding_box  # noqa: E402
from fastmap_ros.training.robot_protocol import picked  # noqa: E402

BINS = 100
EDGES = np.linspace(0.0, 1.0, BINS + 1)
LAYERS = 16


class Histograms:
    """Counts of unseen cells by (layer, windows draw it, house probability bin): in the home, split by
    the truth (pos: the truth is that layer); for floor also in the home's box and outside the home;
    and nearest fill's floor on the outside cells (the bound)."""

    def __init__(self):
        self.pos = np.zeros((LAYERS, 2, BINS))
        self.neg = np.zeros((LAYERS, 2, BINS))
        self.box_pos = np.zeros((2, BINS))
        self.box_neg = np.zeros((2, BINS))
        self.outside = np.zeros((2, BINS))
        self.nearest_outside = np.zeros(2)

    @staticmethod
    def _count(drawn, bins):
        return np.stack([np.bincount(bins[~drawn], minlength=BINS), np.bincount(bins[drawn], minlength=BINS)])

    def add(self, window, house, truth, observed, near_labels):
        unseen = far_cells(observed, RESOLUTION_M)  # where the house completion decides
        home = unseen & (truth > 0)
        bins = np.clip((house * BINS).astype(np.int64), 0, BINS - 1)
        drawn = window >= 0.5
        t = truth[home]
        for layer in range(LAYERS):
            d, b, hit = drawn[layer][home], bins[layer][home], t == layer + 1
            self.pos[layer] += self._count(d[hit], b[hit])
            self.neg[layer] += self._count(d[~hit], b[~hit])
        box = unseen & bounding_box(truth)
        for region, into in ((box & (truth == 1), self.box_pos), (box & (truth != 1), self.box_neg),
                             (unseen & (truth == 0), self.outside)):
            into += self._count(drawn[0][region], bins[0][region])
        out = unseen & (truth == 0)
        self.nearest_outside += [(near_labels[out] == 1).sum(), out.sum()]


def _tail(h):
    """(2, BINS) counts -> (BINS, BINS) cells drawn for each (keep index, add index)."""
    tail = np.cumsum(h[:, ::-1], 1)[:, ::-1]  # cells at or above each bin
    return tail[1][:, None] + tail[0][None, :]


def iou_grid(pos, neg):
    total = pos.sum()
    tp, fp = _tail(pos), _tail(neg)
    return np.where(total + fp > 0, tp / np.maximum(total + fp, 1e-9), 0.0)


def fit(hists: list, outside_share: float, min_add: float) -> tuple:
    """-> (keep (16,), add (16,), report dict of the val IoU at them)."""
    keep, add, report = np.zeros(LAYERS), np.full(LAYERS, 0.5), {}
    lowest = int(np.ceil(min_add * BINS))
    for layer in range(1, LAYERS):
        grids = [iou_grid(h.pos[layer], h.neg[layer]) for h in hists if h.pos[layer].sum() > 0]
        if not grids:
            continue
        # a dataset without the layer (ProcTHOR has no oven) counts an IoU of 0 wherever the layer is
        # drawn there at all: the protocol's mean then takes the layer in
        absent = [_tail(h.neg[layer]) > 0 for h in hists if h.pos[layer].sum() == 0]
        score = (np.sum(grids, 0)) / (len(grids) + np.sum(absent, 0))
        score[:, :lowest] = -1.0
        # among equal scores the highest add (adding nothing), then the lowest keep (vetoing nothing)
        flipped = score[:, ::-1]
        i, j = np.unravel_index(int(np.argmax(flipped)), flipped.shape)
        j = BINS - 1 - j
        keep[layer], add[layer] = EDGES[i], EDGES[j]
        report[layer] = round(float(score[i, j]) * 100, 2)
    scores, ok = [], []
    for h in hists:
        scores.append((iou_grid(h.pos[0], h.neg[0]) + iou_grid(h.box_pos, h.box_neg)) / 2)
        share = _tail(h.outside) / max(1.0, h.outside.sum())
        ok.append(share <= outside_share * h.nearest_outside[0] / max(1.0, h.nearest_outside[1]))
    score = np.where(np.all(ok, 0), np.mean(scores, 0), -1.0)
    i, j = np.unravel_index(int(np.argmax(score)), score.shape)
    keep[0], add[0] = EDGES[i], EDGES[j]
    report[0] = round(float(score[i, j]) * 100, 2)
    return keep, add, report


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('model')
    ap.add_argument('--output', required=True)
    ap.add_argument('--states', type=int, default=120, help='val states per dataset and noise level')
    ap.add_argument('--noise', default='clean,medium')
    ap.add_argument('--outside-share', type=float, default=0.25,
                    help="floor painted outside the home, at most this share of nearest fill's")
    ap.add_argument('--min-add', type=float, default=0.2, help='no object add threshold below this')
    ap.add_argument('--threads', type=int, default=1)
    args = ap.parse_args(argv)
    model = FastMap(args.model, threads=args.threads, backend='torch')
    if model.house is None:
        raise SystemExit(f'{args.model} has no house completion')
    hists = []
    for dataset in ('gibson', 'procthor'):
        states = NoisyStates(StateSet(dataset, 'val'))
        h = Histograms()
        for noise in args.noise.split(','):
            for j in picked(states, args.states):
                k, _ = states.s.index[j]
                labels, observed = states.labels(j, noise, 0)
                seen = labels >= 0
                layers, _ = labels_to_layers(labels, LAYERS)
                window, _ = complete_map(model, layers.astype(np.float32), seen, RESOLUTION_M)
                house = layer_probabilities(model.house, labels, RESOLUTION_M)
                start = starting_point(window, labels, seen)  # no goal: nearest fill
                h.add(start, house, states.s.worlds[k].labels, seen, nearest_labels(labels))
        hists.append(h)
        print(f'{dataset}: {len(picked(states, args.states))} states x {args.noise}; nearest fill paints floor on '
              f'{100 * h.nearest_outside[0] / max(1, h.nearest_outside[1]):.1f}% of the unseen outside cells')
    keep, add, report = fit(hists, args.outside_share, args.min_add)
    print('keep', [round(float(t), 3) for t in keep])
    print('add', [round(float(t), 3) for t in add])
    print('val IoU at them (floor: mean of in-home and free-space IoU)', report)
    meta = read_metadata(args.model)
    cfg = json.loads(meta['config'])
    cfg['house_completion'] = {**cfg['house_completion'], 'keep': [round(float(t), 4) for t in keep],
                               'add': [round(float(t), 4) for t in add]}
    info = json.loads(meta.get('info', '{}'))
    info['house_thresholds_fitted_on'] = f'val robot states ({args.noise}), {args.states} per dataset and level'
    write_model_file(args.output, load_file(args.model), meta['format'], cfg, info)
    print(f'wrote {args.output}')


if __name__ == '__main__':
    main()

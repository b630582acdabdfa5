#!/usr/bin/env python3
"""Fit the house-scale completion's per-layer logit offsets on robot states of the val splits
(params/splits.yaml: Gibson Forkland_0, the ProcTHOR val houses; clean and at `medium` noise; never
the test floors) and write a model file that carries them.

    .venv/bin/python scripts/calibrate_house.py runs/house/fastmap_house.safetensors \\
        --output fastmap_ros/model/weights/fastmap_default.safetensors

Trained against each cell's layer shares, the network is calibrated: far from what a robot has
seen, a cell is floor with a probability well below 0.5 (most unseen cells next to seen floor lie
behind walls), so at the 0.5 threshold it draws nothing there. An offset moves one layer's
threshold. Each is fitted alone, on the unseen cells where the house completion decides (beyond
house_map.HOUSE_BLEND_FAR_M of what was seen), from histograms of the network's probabilities:
- an object layer: the threshold with the highest IoU on the unseen cells the truth labels floor or
  an object (the protocol's mIoU), mean of the two datasets, no lower than --min-object-threshold;
- floor: the highest mean of that IoU and the free-space IoU (floor against floor on the unseen cells
  of the home's bounding box), among the thresholds that paint at most --outside-share of nearest
  fill's floor on unseen cells outside the home (walls, outside), in both datasets.
The result is then measured through MapCompleter (eval --protocol robot) by the caller.
"""
import argparse
import json
import os
import sys

import numpy as np
import torch
from scipy import ndimage

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from fastmap_ros.model.checkpoint import load_house_completion, read_metadata  # noqa: E402
from fastmap_ros.runtime.house_map import HOUSE_BLEND_FAR_M  # noqa: E402
from fastmap_ros.training.house_train import house_probabilities, nearest_labels, NoisyStates  # noqa: E402
from fastmap_ros.training.prior_train import StateSet  # noqa: E402
from fastmap_ros.training.robot_metrics import bounding_box  # noqa: E402
from fastmap_ros.training.robot_protocol import picked  # noqa: E402

BINS = 400
EDGES = np.linspace(0.0, 1.0, BINS + 1)
LAYERS = 16


class Histograms:
    """Per layer, counts of cells by network probability bin: positives and negatives in the
    in-home unseen region; for floor also the box region and the outside cells. Plus nearest fill's
    floor on the outside cells (its share, the bound)."""

    def __init__(self):
        self.pos = np.zeros((LAYERS, BINS))  # truth == layer, in-home unseen far cells
        self.neg = np.zeros((LAYERS, BINS))  # truth != layer, in-home unseen far cells
        self.box_pos = np.zeros(BINS)  # floor in the box region
        self.box_neg = np.zeros(BINS)
        self.outside = np.zeros(BINS)  # unseen cells with no layer: their floor probability
        self.nearest_outside = np.zeros(2)  # nearest fill's floor there, cells

    def add(self, probs, truth, observed, near_labels):
        unseen = ~observed
        far = unseen & (ndimage.distance_transform_edt(~observed) * 0.05 > HOUSE_BLEND_FAR_M)
        home = far & (truth > 0)
        bins = np.clip((probs * BINS).astype(np.int64), 0, BINS - 1)
        t = truth[home]
        for layer in range(LAYERS):
            b = bins[layer][home]
            hit = t == layer + 1
            self.pos[layer] += np.bincount(b[hit], minlength=BINS)
            self.neg[layer] += np.bincount(b[~hit], minlength=BINS)
        box = far & bounding_box(truth)
        self.box_pos += np.bincount(bins[0][box & (truth == 1)], minlength=BINS)
        self.box_neg += np.bincount(bins[0][box & (truth != 1)], minlength=BINS)
        out = far & (truth == 0)
        self.outside += np.bincount(bins[0][out], minlength=BINS)
        self.nearest_outside += [(near_labels[out] == 1).sum(), out.sum()]


def iou_curve(pos, neg):
    """IoU for each threshold index k (predicted where bin >= k)."""
    tp = np.cumsum(pos[::-1])[::-1]
    fp = np.cumsum(neg[::-1])[::-1]
    total = pos.sum()
    return np.where(total + fp > 0, tp / np.maximum(total + fp, 1e-9), 0.0)


def fit(hists: list, outside_share: float, min_object: float) -> tuple:
    """-> (thresholds (16,), report dict)."""
    thresholds, report = np.full(LAYERS, 0.5), {}
    lowest = int(np.ceil(min_object * BINS))
    for layer in range(1, LAYERS):
        curves = [iou_curve(h.pos[layer], h.neg[layer]) for h in hists if h.pos[layer].sum() > 0]
        if not curves:
            continue
        k = lowest + int(np.argmax(np.mean(curves, 0)[lowest:]))
        thresholds[layer] = EDGES[k]
        report[layer] = round(float(np.mean(curves, 0)[k]) * 100, 2)
    score, ok = [], []
    for h in hists:
        score.append((iou_curve(h.pos[0], h.neg[0]) + iou_curve(h.box_pos, h.box_neg)) / 2)
        share = np.cumsum(h.outside[::-1])[::-1] / max(1.0, h.outside.sum())
        bound = outside_share * h.nearest_outside[0] / max(1.0, h.nearest_outside[1])
        ok.append(share <= bound)
    score = np.where(np.all(ok, 0), np.mean(score, 0), -1.0)
    k = int(np.argmax(score))
    thresholds[0] = EDGES[k]
    report[0] = round(float(score[k]) * 100, 2)
    return thresholds, report


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('model')
    ap.add_argument('--output', required=True)
    ap.add_argument('--states', type=int, default=120, help='val states per dataset and noise level')
    ap.add_argument('--noise', default='clean,medium')
    ap.add_argument('--outside-share', type=float, default=0.25,
                    help="floor painted outside the home, at most this share of nearest fill's")
    ap.add_argument('--min-object-threshold', type=float, default=0.2,
                    help='no object threshold below this: a layer that low would win cells from every other '
                         '(labels go to the rarer layer where several pass)')
    ap.add_argument('--threads', type=int, default=1)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    meta = read_metadata(args.model)
    cfg = json.loads(meta['config'])
    module = load_house_completion(args.model, cfg)
    module.offsets.zero_()  # fitted from the raw network
    hists = []
    for dataset in ('gibson', 'procthor'):
        states = NoisyStates(StateSet(dataset, 'val'))
        h = Histograms()
        for noise in args.noise.split(','):
            for j in picked(states, args.states):
                k, _ = states.s.index[j]
                labels, observed = states.labels(j, noise, 0)
                h.add(house_probabilities(module, labels), states.s.worlds[k].labels, observed,
                      nearest_labels(labels))
        hists.append(h)
        print(f'{dataset}: {len(picked(states, args.states))} states x {args.noise}; nearest fill paints floor on '
              f'{100 * h.nearest_outside[0] / max(1, h.nearest_outside[1]):.1f}% of the far outside cells')
    thresholds, report = fit(hists, args.outside_share, args.min_object_threshold)
    offsets = [round(-float(np.log(max(t, 1e-4) / max(1 - t, 1e-4))), 4) for t in thresholds]
    print('thresholds', [round(float(t), 4) for t in thresholds])
    print('val IoU at them (floor: mean of in-home and free-space IoU)', report)
    cfg['house_completion'] = {**cfg['house_completion'], 'offsets': offsets}
    from fastmap_ros.model.checkpoint import write_model_file
    from safetensors.torch import load_file
    info = json.loads(meta.get('info', '{}'))
    info['house_offsets_fitted_on'] = f'val robot states ({args.noise}), {args.states} per dataset and level'
    write_model_file(args.output, load_file(args.model), meta['format'], cfg, info)
    print(f'wrote {args.output}')


if __name__ == '__main__':
    main()

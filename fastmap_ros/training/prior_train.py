"""`python -m fastmap_ros train --stage prior`: the house-scale goal prior
(fastmap_ros.model.goal_prior) on exploration states of the train floors and houses.

    python -m fastmap_ros states --dataset gibson --split train --trajectories 16
    python -m fastmap_ros states --dataset procthor --split train --trajectories 1
    python -m fastmap_ros states --dataset gibson --split val --trajectories 8
    python -m fastmap_ros states --dataset procthor --split val --trajectories 1
    python -m fastmap_ros train --stage prior --init MODEL --run-dir runs/prior --threads 1

Each step: a batch of states (half Gibson, half ProcTHOR; states below 60% coverage drawn twice as
often), each turned by a random multiple of 90 degrees and flipped, cropped to crop x crop prior
cells; binary cross-entropy on the prior cells not yet seen, those outside the home (no layer in
the true map) weighted outside_weight: the measure ranks cells inside the home, and a full weight
outside taught the network that far from the seen region means unlikely (val AUC below chance).
Every `val_every` steps the AUC on the val states (the same measure as scripts/likelihood_auc.py)
goes to RUN_DIR/train_log.jsonl and the weights to RUN_DIR/prior_step<N>.safetensors;
RUN_DIR/prior_state.pt resumes the run.
"""
import os
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from fastmap_ros.model.goal_prior import build_goal_prior, GoalPriorConfig, prior_features, prior_targets
from fastmap_ros.runtime.house_prior import category_probabilities
from fastmap_ros.training.explore_states import floor_state_paths, load_floor_states, OUT as STATES
from fastmap_ros.training.goal_auc import near_goal_auc
from fastmap_ros.training.splits import split_floors
from fastmap_ros.worlds.robot import World

LOW_COVERAGE = 0.6
MIN_GOAL_CELLS = 10


@dataclass
class PriorTrainConfig:
    steps: int = 600
    batch: int = 10
    crop: int = 112  # prior cells a side (22.4 m)
    lr: float = 1e-3
    weight_decay: float = 1e-4
    low_coverage_weight: float = 2.0  # states below LOW_COVERAGE drawn this much more often
    outside_weight: float = 0.1  # loss weight of unseen cells outside the home
    val_every: int = 50
    val_states: int = 240  # val states per dataset (evenly spaced), for the curve
    seed: int = 0


class StateSet:
    """The exploration states of one dataset's split, with each floor's true labels and targets."""

    def __init__(self, dataset: str, split: str, states_dir: str = STATES, distances: bool = True):
        self.distances = distances
        floors = split_floors(dataset, split)
        self.worlds, self.targets, self.home, self.observed, self.coverage, self.index = [], [], [], [], [], []
        for name, layers in floors.items():
            files = [load_floor_states(p) for p in floor_state_paths(states_dir, dataset, split, name)]
            if not sum(len(f[0]) for f in files):
                continue
            obs = np.concatenate([f[0] for f in files])
            cov = np.concatenate([f[1] for f in files])
            w = World(name, layers)
            k = len(self.worlds)
            self.worlds.append(w)
            self.targets.append(prior_targets(w.labels))
            self.home.append(prior_features(w.labels)[1:].sum(0) > 0)
            self.observed.append(obs)
            self.coverage.append(cov)
            self.index += [(k, i) for i in range(len(obs))]
        self.cover = np.concatenate(self.coverage) if self.coverage else np.zeros(0)

    def __len__(self):
        return len(self.index)

    def inputs(self, j: int, outside_weight: float = 1.0):
        """(features (C, h, w), targets (15, h, w) bool, loss weights (h, w)) of state j: 1 on the
        unseen prior cells of the home, outside_weight on the unseen ones outside it."""
        k, i = self.index[j]
        w, obs = self.worlds[k], self.observed[k][i]
        labels = np.where(obs, w.labels, -1)
        x = prior_features(labels, distances=self.distances)
        weight = (x[0] < 0.5) * np.where(self.home[k], 1.0, outside_weight)
        return x, self.targets[k], weight.astype(np.float32)


def _augment(arrays, rng, crop):
    """The same random rot90, flip and crop (zero padding) of (C, h, w) arrays."""
    k, flip = int(rng.integers(4)), bool(rng.integers(2))
    out = []
    for a in arrays:
        a = np.rot90(a, k, axes=(-2, -1))
        out.append(a[..., ::-1] if flip else a)
    h, w = out[0].shape[-2:]
    y0 = int(rng.integers(0, max(1, h - crop + 1)))
    x0 = int(rng.integers(0, max(1, w - crop + 1)))
    res = []
    for a in out:
        c = a[..., y0:y0 + crop, x0:x0 + crop]
        pad = [(0, 0)] * (c.ndim - 2) + [(0, crop - c.shape[-2]), (0, crop - c.shape[-1])]
        res.append(np.pad(c, pad))
    return res


def batch(sets, rng, tc: PriorTrainConfig):
    xs, ys, ms = [], [], []
    for b in range(tc.batch):
        s = sets[b % len(sets)]
        p = np.where(s.cover < LOW_COVERAGE, tc.low_coverage_weight, 1.0)
        j = int(rng.choice(len(s), p=p / p.sum()))
        x, y, m = s.inputs(j, tc.outside_weight)
        x, y, m = _augment([x, y, m[None]], rng, tc.crop)
        xs.append(x)
        ys.append(y)
        ms.append(m)
    t = [torch.from_numpy(np.ascontiguousarray(np.stack(a))) for a in (xs, ys, ms)]
    return t[0].float(), t[1].float(), t[2].float()


def loss_fn(logits, target, weight):
    bce = F.binary_cross_entropy_with_logits(logits, target, reduction='none')
    return (bce * weight).sum() / (weight.sum() * logits.shape[1]).clamp(min=1)


def validate(module, s: StateSet, count: int) -> dict:
    """Mean near-goal AUC over (state, present goal category), below LOW_COVERAGE and overall."""
    module.eval()
    picks = np.unique(np.linspace(0, len(s) - 1, min(count, len(s))).round().astype(int)) if len(s) else []
    low, every = [], []
    for j in picks:
        k, i = s.index[j]
        w, obs = s.worlds[k], s.observed[k][i]
        prob = category_probabilities(module, np.where(obs, w.labels, -1), 0.05)
        for c in range(1, 16):
            goal = w.goal_cells(c)
            if goal.sum() < MIN_GOAL_CELLS:
                continue
            a = near_goal_auc(goal, obs, w.navigable, prob[c - 1])
            if a is None:
                continue
            every.append(a)
            if s.cover[j] < LOW_COVERAGE:
                low.append(a)
    module.train()
    return {'auc_low': float(np.mean(low)) if low else None, 'auc_all': float(np.mean(every)) if every else None,
            'pairs_low': len(low), 'pairs_all': len(every)}


def train_prior(run_dir: str, log, steps_iter, save_state, load_state, tc: PriorTrainConfig = PriorTrainConfig(),
                cfg: GoalPriorConfig = GoalPriorConfig(), states_dir: str = STATES):
    """-> (module, path of the last step's weights file). Resumes from RUN_DIR/prior_state.pt."""
    from fastmap_ros.model.checkpoint import write_model_file
    sets = [StateSet(d, 'train', states_dir, cfg.distance_features) for d in ('gibson', 'procthor')]
    train_sets = [s for s in sets if len(s)]
    if not train_sets:
        raise SystemExit(f'no exploration states under {states_dir}: run python -m fastmap_ros states first')
    val_sets = {d: StateSet(d, 'val', states_dir, cfg.distance_features) for d in ('gibson', 'procthor')}
    print('train states: ' + ', '.join(f'{len(s)} on {len(s.worlds)} floors' for s in train_sets)
          + '; val states: ' + ', '.join(f'{d} {len(s)}' for d, s in val_sets.items()))
    torch.manual_seed(tc.seed)
    module = build_goal_prior(cfg.to_dict())
    opt = torch.optim.AdamW(module.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)
    state_path = os.path.join(run_dir, 'prior_state.pt')
    start, _ = load_state(state_path, {'prior': module}, opt)
    rng = np.random.default_rng([tc.seed, start])
    module.train()
    out = None
    for step, bar in steps_iter(opt, start, tc.steps, tc.lr, 'prior'):
        x, y, m = batch(train_sets, rng, tc)
        loss = loss_fn(module(x), y, m)
        opt.zero_grad()
        loss.backward()
        opt.step()
        bar.set_postfix(loss=f'{loss.item():.4f}')
        if step % tc.val_every == 0 or step == tc.steps:
            record = {'stage': 'prior', 'step': step, 'loss': loss.item()}
            for d, s in val_sets.items():
                if len(s):
                    record.update({f'{d}_{k}': v for k, v in validate(module, s, tc.val_states).items()})
            log(run_dir, record)
            print(record)
            out = os.path.join(run_dir, f'prior_step{step}.safetensors')
            write_model_file(out, {f'prior.{k}': v.detach().contiguous() for k, v in module.state_dict().items()},
                             'fastmap-prior/1', {'goal_prior': cfg.to_dict()}, {'step': step})
            save_state(state_path, step, {'prior': module}, opt, {'rng_step': step})
    return module, out

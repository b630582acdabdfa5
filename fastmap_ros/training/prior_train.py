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
With window_share > 0, that share of a batch's items are half-observed windows instead of states:
a WINDOW x WINDOW (11 m) square of a train floor, its 16 x 16 patches hidden object-aware as in
objmask evaluation (every patch of one goal category present, then random patches up to a ratio),
nothing outside the window observed: the input the prior meets in `eval` and in a window a user
sends, where a robot's states never show it a mostly-seen room with one object hidden.
With noise_mix beyond clean, a state's input is seen through a perception-noise level drawn from it
(training/noisy_states.py: misses, confusions, smears, false positives, drift along the state's
trajectory) and the targets stay the clean truth's; val_noise adds val columns at those levels.
The Gibson floors of guidance_val (params/splits.yaml) are never trained on: their states
(generated under train/) are a second Gibson val set.
Every `val_every` steps the AUC on the val states (the same measure as scripts/likelihood_auc.py)
goes to RUN_DIR/train_log.jsonl and the weights to RUN_DIR/prior_step<N>.safetensors;
RUN_DIR/prior_state.pt resumes the run. With ema_decay > 0 the snapshots are a moving average of
the weights: one val floor's AUC moved by up to 0.19 between raw checkpoints 50 steps apart.
"""
import copy
import os
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from fastmap_ros.model.goal_prior import build_goal_prior, GoalPriorConfig, prior_features, prior_targets
from fastmap_ros.runtime.house_prior import category_probabilities
from fastmap_ros.model.layers import PATCH, WINDOW
from fastmap_ros.training.data import patch_mask_to_cells, patch_presence
from fastmap_ros.training.explore_states import floor_state_paths, load_floor_states, OUT as STATES
from fastmap_ros.training.goal_auc import near_goal_auc
from fastmap_ros.training.masking import make_mask, pick_goal
from fastmap_ros.training.noisy_states import NoisyStates
from fastmap_ros.training.splits import split_floors
from fastmap_ros.worlds.perception_noise import NOISE_LEVELS
from fastmap_ros.worlds.robot import World

LOW_COVERAGE = 0.6
MIN_GOAL_CELLS = 10
STATES_SPLIT = {'prior_train': 'train', 'guidance_val': 'train'}  # where those parts' states are generated


def train_loop(module, opt, steps_iter, start: int, tc, name: str, next_batch, loss):
    """The steps of a U-Net's training run from `start` (resumed): yields (step, loss tensor) after
    each optimiser step on loss(module(x), y, m) of next_batch(rng) -> (x, y, m); rng seeded by
    (tc.seed, start), as a resumed run needs."""
    rng = np.random.default_rng([tc.seed, start])
    module.train()
    for step, bar in steps_iter(opt, start, tc.steps, tc.lr, name):
        x, y, m = next_batch(rng)
        value = loss(module(x), y, m)
        opt.zero_grad()
        value.backward()
        opt.step()
        bar.set_postfix(loss=f'{value.item():.4f}')
        yield step, value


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
    window_share: float = 0.0  # share of a batch's items that are half-observed windows, not states
    window_ratio: tuple = (0.3, 0.75)  # a window's hidden share of patches, uniform in this range
    ema_decay: float = 0.0  # > 0: validate and write an exponential moving average of the weights
    noise_mix: tuple = (1.0, 0.0, 0.0, 0.0)  # shares of clean, low, medium, high inputs (NOISE_LEVELS)
    noise_seeds: int = 4  # perception-noise draws per floor
    val_noise: tuple = ('clean',)  # noise levels of the val curve (the snapshot picked on their mean)
    seed: int = 0


class StateSet:
    """The exploration states of one dataset's split, with each floor's true labels and targets."""

    def __init__(self, dataset: str, split: str, states_dir: str = STATES, distances: bool = True,
                 targets=prior_targets):
        """targets: a floor's training targets from its true label grid (the goal prior's by default)."""
        self.distances = distances
        floors = split_floors(dataset, split)
        self.worlds, self.targets, self.home, self.observed, self.coverage, self.index = [], [], [], [], [], []
        for name, layers in floors.items():
            files = [load_floor_states(p) for p in
                     floor_state_paths(states_dir, dataset, STATES_SPLIT.get(split, split), name)]
            if not sum(len(f[0]) for f in files):
                continue
            obs = np.concatenate([f[0] for f in files])
            cov = np.concatenate([f[1] for f in files])
            w = World(name, layers)
            k = len(self.worlds)
            self.worlds.append(w)
            self.targets.append(targets(w.labels))
            self.home.append(prior_features(w.labels)[1:].sum(0) > 0)
            self.observed.append(obs)
            self.coverage.append(cov)
            self.index += [(k, i) for i in range(len(obs))]
        self.cover = np.concatenate(self.coverage) if self.coverage else np.zeros(0)

    def __len__(self):
        return len(self.index)

    def window_inputs(self, rng, ratio: float, outside_weight: float = 1.0):
        """(features, targets, loss weights) as NoisyStates.inputs() of a half-observed window of a random floor:
        a WINDOW square (patch-aligned, at least a quarter of it inside the home) whose patches
        holding one present goal category, then random ones up to `ratio`, are hidden."""
        k = int(rng.integers(len(self.worlds)))
        w = self.worlds[k]
        H, W = w.shape
        labels = np.zeros((max(H, WINDOW), max(W, WINDOW)), w.labels.dtype)  # outside the floor: no layer
        labels[:H, :W] = w.labels
        inside = labels > 0
        for _ in range(20):
            y0 = PATCH * int(rng.integers((labels.shape[0] - WINDOW) // PATCH + 1))
            x0 = PATCH * int(rng.integers((labels.shape[1] - WINDOW) // PATCH + 1))
            if inside[y0:y0 + WINDOW, x0:x0 + WINDOW].mean() >= 0.25:
                break
        win = labels[y0:y0 + WINDOW, x0:x0 + WINDOW]
        layers = np.stack([win == 1 + c for c in range(16)])  # as objmask50_case masks a window
        goal = pick_goal(layers.reshape(len(layers), -1).sum(1), rng)
        hidden = patch_mask_to_cells(make_mask(patch_presence(layers), ratio, goal, rng))
        x = prior_features(np.where(hidden, -1, win), distances=self.distances)
        f = WINDOW // x.shape[-1]
        sl = np.s_[y0 // f:(y0 + WINDOW) // f, x0 // f:(x0 + WINDOW) // f]
        h, wd = x.shape[-2:]
        targets = np.zeros((self.targets[k].shape[0], h, wd), self.targets[k].dtype)
        home = np.zeros((h, wd), bool)
        t = self.targets[k][(slice(None),) + sl]
        targets[:, :t.shape[1], :t.shape[2]] = t
        hm = self.home[k][sl]
        home[:hm.shape[0], :hm.shape[1]] = hm
        weight = (x[0] < 0.5) * np.where(home, 1.0, outside_weight)
        return x, targets, weight.astype(np.float32)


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
    """A batch of (features, targets, weights) tensors from NoisyStates sets (perception noise on
    the inputs as noise_mix draws it, the clean truth as the target)."""
    xs, ys, ms = [], [], []
    mix = np.asarray(tc.noise_mix, np.float64)
    for b in range(tc.batch):
        s = sets[b % len(sets)]
        if tc.window_share > 0 and rng.random() < tc.window_share:
            x, y, m = s.s.window_inputs(rng, float(rng.uniform(*tc.window_ratio)), tc.outside_weight)
        else:
            p = np.where(s.s.cover < LOW_COVERAGE, tc.low_coverage_weight, 1.0)
            j = int(rng.choice(len(s), p=p / p.sum()))
            noise, seed = 'clean', 0
            if mix[1:].sum() > 0:  # no draw for clean-only runs: their batches stay as they were
                noise = NOISE_LEVELS[int(rng.choice(len(mix), p=mix / mix.sum()))]
                seed = int(rng.integers(tc.noise_seeds))
            x, y, m = s.inputs(j, noise, seed, tc.outside_weight)
        x, y, m = _augment([x, y, m[None]], rng, tc.crop)
        xs.append(x)
        ys.append(y)
        ms.append(m)
    t = [torch.from_numpy(np.ascontiguousarray(np.stack(a))) for a in (xs, ys, ms)]
    return t[0].float(), t[1].float(), t[2].float()


def loss_fn(logits, target, weight):
    bce = F.binary_cross_entropy_with_logits(logits, target, reduction='none')
    return (bce * weight).sum() / (weight.sum() * logits.shape[1]).clamp(min=1)


def validate(module, states: NoisyStates, count: int, noise: str = 'clean') -> dict:
    """Mean near-goal AUC over (state, present goal category), below LOW_COVERAGE and overall, with
    the states seen at a noise level (seed 0) and the goal cells of the clean truth."""
    module.eval()
    s = states.s
    picks = np.unique(np.linspace(0, len(s) - 1, min(count, len(s))).round().astype(int)) if len(s) else []
    low, every = [], []
    for j in picks:
        k, _ = s.index[j]
        w = s.worlds[k]
        labels, obs = states.labels(j, noise, 0)
        prob = category_probabilities(module, labels, 0.05)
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
    sets = [NoisyStates(StateSet(d, 'prior_train', states_dir, cfg.distance_features)) for d in ('gibson', 'procthor')]
    train_sets = [s for s in sets if len(s)]
    if not train_sets:
        raise SystemExit(f'no exploration states under {states_dir}: run python -m fastmap_ros states first')
    val_sets = {d: NoisyStates(StateSet(d, 'val', states_dir, cfg.distance_features)) for d in ('gibson', 'procthor')}
    guidance = NoisyStates(StateSet('gibson', 'guidance_val', states_dir, cfg.distance_features))
    if len(guidance):
        val_sets['gibson_guidance'] = guidance
    print('train states: ' + ', '.join(f'{len(s)} on {len(s.s.worlds)} floors' for s in train_sets)
          + '; val states: ' + ', '.join(f'{d} {len(s)}' for d, s in val_sets.items()))
    torch.manual_seed(tc.seed)
    module = build_goal_prior(cfg.to_dict())
    opt = torch.optim.AdamW(module.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)
    state_path = os.path.join(run_dir, 'prior_state.pt')
    modules = {'prior': module}
    if tc.ema_decay > 0:
        modules['prior_ema'] = copy.deepcopy(module)
    start, _ = load_state(state_path, modules, opt)
    kept = modules.get('prior_ema', module)  # the weights validated and written
    out = None
    for step, loss in train_loop(module, opt, steps_iter, start, tc, 'prior',
                                 lambda rng: batch(train_sets, rng, tc), loss_fn):
        if kept is not module:
            with torch.no_grad():
                for a, p in zip(kept.parameters(), module.parameters()):
                    a.lerp_(p, 1.0 - tc.ema_decay)
        if step % tc.val_every == 0 or step == tc.steps:
            record = {'stage': 'prior', 'step': step, 'loss': loss.item()}
            for d, s in val_sets.items():
                for noise in tc.val_noise if len(s) else ():
                    name = d if noise == 'clean' else f'{d}_{noise}'
                    record.update({f'{name}_{k}': v for k, v in validate(kept, s, tc.val_states, noise).items()})
            log(run_dir, record)
            print(record)
            out = os.path.join(run_dir, f'prior_step{step}.safetensors')
            write_model_file(out, {f'prior.{k}': v.detach().contiguous() for k, v in kept.state_dict().items()},
                             'fastmap-prior/1', {'goal_prior': cfg.to_dict()}, {'step': step})
            save_state(state_path, step, modules, opt, {'rng_step': step})
    return kept, out

"""`python -m fastmap_ros train --stage house`: the house-scale completion
(fastmap_ros.model.house_completion) on exploration states of the train floors and houses, with
perception noise on the inputs and the clean truth as the target. The states first (`python -m
fastmap_ros states --dataset D --split S --trajectories N`: Gibson train 3, val 4; ProcTHOR train and
val 1), then `python -m fastmap_ros train --stage house --init MODEL --run-dir runs/house --threads 1`
(docs/MODEL.md section 6 has the commands in order).

Each step: a batch of states (half Gibson, half ProcTHOR; states below 60% coverage drawn twice as
often), each seen through a noise level drawn from noise_mix (worlds/perception_noise.py; one of
noise_seeds seeds per floor, so a floor's noise is the same in all its states of one draw, and drift
follows the state's own trajectory), turned, flipped and cropped as the goal prior's
(prior_train._augment); binary cross-entropy against each 20 cm cell's layer shares of the clean
truth, on the cells not yet seen. A window_share of the items are half-observed windows as the goal
prior's (prior_train.StateSet.window_inputs), so that objmask50's windows are not new to it. Every
`val_every` steps the robot-state metrics (training/robot_metrics.py) of the network alone, at 5 cm
with threshold 0.5, on val states clean and at `medium`, go to RUN_DIR/train_log.jsonl (nearest
fill's once, at step 1) and the weights to RUN_DIR/house_step<N>.safetensors; RUN_DIR/house_state.pt resumes the run.
"""
import json
import os
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from msg_adapters import labels_to_layers, layers_to_labels

from fastmap_ros.model.goal_prior import features_for
from fastmap_ros.model.house_completion import (build_house_completion, house_completion_config,
                                                layer_shares, upsample_probabilities)
from fastmap_ros.runtime.nearest import nearest_fill
from fastmap_ros.training.explore_states import OUT as STATES
from fastmap_ros.training.noisy_states import NoisyStates
from fastmap_ros.training.prior_train import _augment, LOW_COVERAGE, StateSet, train_loop
from fastmap_ros.training.robot_metrics import RobotStateMetrics
from fastmap_ros.worlds.perception_noise import NOISE_LEVELS


@dataclass
class HouseTrainConfig:
    steps: int = 3000
    batch: int = 10
    crop: int = 112  # 20 cm cells a side (22.4 m)
    lr: float = 1e-3
    weight_decay: float = 1e-4
    low_coverage_weight: float = 2.0  # states below LOW_COVERAGE drawn this much more often
    noise_mix: tuple = (0.25, 0.25, 0.35, 0.15)  # shares of clean, low, medium, high inputs
    noise_seeds: int = 4  # noise draws per floor
    window_share: float = 0.2  # share of a batch's items that are half-observed windows (objmask-like, clean)
    window_ratio: tuple = (0.3, 0.75)  # a window's hidden share of patches, uniform in this range
    val_every: int = 250
    val_states: int = 60  # val states per dataset (evenly spaced), for the curve
    val_noise: tuple = ('clean', 'medium')
    seed: int = 0
    # >0: train only a fusion head of this width (model/goal_prior.py) on the --init model's house
    # completion, which stays as it is
    fusion_width: int = 0


def batch(sets, rng, tc: HouseTrainConfig):
    xs, ys, ms = [], [], []
    mix = np.asarray(tc.noise_mix, np.float64)
    for b in range(tc.batch):
        s = sets[b % len(sets)]
        if tc.window_share > 0 and rng.random() < tc.window_share:
            x, y, m = s.s.window_inputs(rng, float(rng.uniform(*tc.window_ratio)))
            x = s.model_input(x)
        else:
            p = np.where(s.s.cover < LOW_COVERAGE, tc.low_coverage_weight, 1.0)
            j = int(rng.choice(len(s), p=p / p.sum()))
            noise = NOISE_LEVELS[int(rng.choice(len(mix), p=mix / mix.sum()))]
            x, y, m = s.inputs(j, noise, int(rng.integers(tc.noise_seeds)))
        x, y, m = _augment([x, y, m[None]], rng, tc.crop)
        xs.append(x)
        ys.append(y)
        ms.append(m)
    t = [torch.from_numpy(np.ascontiguousarray(np.stack(a))).float() for a in (xs, ys, ms)]
    return t[0], t[1], t[2]


def loss_fn(logits, target, weight):
    bce = F.binary_cross_entropy_with_logits(logits, target, reduction='none')
    return (bce * weight).sum() / (weight.sum() * logits.shape[1]).clamp(min=1)


@torch.no_grad()
def house_probabilities(module, labels: np.ndarray) -> np.ndarray:
    """float32 (16, H, W): the network's layer probabilities at 5 cm for a 5 cm label grid."""
    x = torch.from_numpy(features_for(module, labels)[None])
    return upsample_probabilities(module(x), labels.shape)


def nearest_labels(labels: np.ndarray) -> np.ndarray:
    """Nearest fill of a label grid: every unseen cell takes the label of the nearest seen cell."""
    layers, observed = labels_to_layers(labels)
    if not observed.any():
        return np.zeros(labels.shape, np.int8)
    filled = nearest_fill(layers[None].astype(np.float32), observed[None])[0]
    return np.where(observed, labels, layers_to_labels(filled)).astype(np.int8)


def validate(module, s: NoisyStates, count: int, noise: str, baseline: bool = False) -> dict:
    """Robot-state metrics of the network alone (and nearest fill's, with baseline) on `count` evenly
    spaced states of s at a noise level (seed 0)."""
    module.eval()
    picks = np.unique(np.linspace(0, len(s) - 1, min(count, len(s))).round().astype(int)) if len(s) else []
    net, near = RobotStateMetrics(), RobotStateMetrics()
    for j in picks:
        k, _ = s.s.index[j]
        truth = s.s.worlds[k].labels
        labels, obs = s.labels(j, noise, 0)
        seen = labels >= 0
        probs = house_probabilities(module, labels)
        net.add(truth, obs, np.where(seen, labels, layers_to_labels(probs)), float(s.s.cover[j]))
        if baseline:
            near.add(truth, obs, nearest_labels(labels), float(s.s.cover[j]))
    module.train()
    out = {'net': net.summary()}
    if baseline:
        out['nearest'] = near.summary()
    return out


def _brief(summary: dict) -> dict:
    keys = ('mIoU', 'free_IoU', 'floor_outside', 'instance_recall', 'instance_precision')
    out = {k: round(summary[k], 2) if summary[k] is not None else None for k in keys}
    out['mIoU_bins'] = [round(b['mIoU'], 2) if b['mIoU'] is not None else None for b in summary['bins'].values()]
    return out


def train_house(run_dir: str, log, steps_iter, save_state, load_state, tc: HouseTrainConfig = HouseTrainConfig(),
                states_dir: str = STATES, init: str = None):
    """-> the path of the last snapshot. Resumes from RUN_DIR/house_state.pt. With tc.fusion_width,
    the U-Net is the house completion of the model file `init`, frozen, and only the head learns."""
    from fastmap_ros.model.checkpoint import load_house_completion, read_metadata, write_model_file
    fusion = tc.fusion_width > 0
    cfg = house_completion_config(fusion_width=tc.fusion_width)
    sets = [NoisyStates(StateSet(d, 'prior_train', states_dir, cfg.distance_features, layer_shares), cfg)
            for d in ('gibson', 'procthor')]
    train_sets = [s for s in sets if len(s)]
    if not train_sets:
        raise SystemExit(f'no exploration states under {states_dir}: run python -m fastmap_ros states first')
    val_sets = {d: NoisyStates(StateSet(d, 'val', states_dir, cfg.distance_features, layer_shares), cfg)
                for d in ('gibson', 'procthor')}
    print('train states: ' + ', '.join(f'{len(s)} on {len(s.s.worlds)} floors' for s in train_sets)
          + '; val states: ' + ', '.join(f'{d} {len(s)}' for d, s in val_sets.items()))
    torch.manual_seed(tc.seed)
    module = build_house_completion(cfg.to_dict())
    params = list(module.parameters())
    if fusion:
        base = load_house_completion(init, json.loads(read_metadata(init)['config'])) if init else None
        if base is None:
            raise SystemExit('a fusion head needs --init MODEL with a house completion')
        missing, _ = module.load_state_dict(base.state_dict(), strict=False)
        assert all(k.startswith('fusion.') for k in missing), missing
        for name, p in module.named_parameters():
            p.requires_grad_(name.startswith('fusion.'))
        params = list(module.fusion.parameters())
    opt = torch.optim.AdamW(params, lr=tc.lr, weight_decay=tc.weight_decay)
    state_path = os.path.join(run_dir, 'house_state.pt')
    start, _ = load_state(state_path, {'house': module}, opt)
    out = None
    for step, loss in train_loop(module, opt, steps_iter, start, tc, 'house',
                                 lambda rng: batch(train_sets, rng, tc), loss_fn):
        if step % tc.val_every == 0 or step == tc.steps or step == start + 1 == 1:
            record = {'stage': 'house', 'step': step, 'loss': loss.item()}
            for d, s in val_sets.items():
                for noise in tc.val_noise if len(s) else ():
                    r = validate(module, s, tc.val_states, noise, baseline=step == 1)
                    record.update({f'{d}_{noise}_{name}': _brief(v) for name, v in r.items()})
            log(run_dir, record)
            print(record, flush=True)
            out = os.path.join(run_dir, f'house_step{step}.safetensors')
            write_model_file(out, {f'house.{k}': v.detach().contiguous() for k, v in module.state_dict().items()},
                             'fastmap-house/1', {'house_completion': cfg.to_dict()}, {'step': step})
            save_state(state_path, step, {'house': module}, opt, {'rng_step': step})
    return out

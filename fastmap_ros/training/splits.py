"""The one place the data splits live (params/splits.yaml): which Gibson floors and ProcTHOR houses
train the decoder, which tune it (val) and which are only reported (test). Two more parts for the
goal prior: guidance_val (train floors the goal prior never trains on: more floors to choose priors
and the goal pose's score on) and prior_train (train without them)."""
import os

import numpy as np
import yaml

from fastmap_ros.model.config import PARAMS_DIR
from fastmap_ros.training.data import load_floors

SPLITS_FILE = os.path.join(PARAMS_DIR, 'splits.yaml')
PARTS = ('train', 'val', 'test', 'guidance_val', 'prior_train')
DATASETS = ('gibson', 'procthor')


def load_splits(path: str = SPLITS_FILE) -> dict:
    with open(path) as f:
        return yaml.safe_load(f)


def _keys(maps: str) -> list:
    with np.load(maps) as z:
        return sorted(k for k in z.files if k != '__meta__')


def split_keys(dataset: str, part: str, splits: dict = None, maps: str = None) -> list:
    """Sorted floor / house keys of one part of one dataset."""
    if dataset not in DATASETS or part not in PARTS:
        raise ValueError(f'dataset must be one of {DATASETS} and part one of {PARTS}')
    s = (splits or load_splits())[dataset]
    guidance = sorted(s.get('guidance_val') or [])
    if part == 'guidance_val':
        return guidance
    if part == 'prior_train':
        return [k for k in split_keys(dataset, 'train', splits, maps) if k not in guidance]
    keys = _keys(maps or s['maps'])
    if dataset == 'gibson':
        held = set(s['val']) | set(s['test'])
        return sorted(s[part]) if part != 'train' else [k for k in keys if k not in held]
    perm = [keys[i] for i in np.random.default_rng(s['seed']).permutation(len(keys))]
    nv, nt = int(s['val']), int(s['test'])
    part_keys = {'val': perm[:nv], 'test': perm[nv:nv + nt], 'train': perm[nv + nt:]}[part]
    return sorted(part_keys)


def split_floors(dataset: str, part: str, splits: dict = None, maps: str = None) -> dict:
    """{key: bool (16, H, W)} of one part of one dataset."""
    s = (splits or load_splits())[dataset]
    return load_floors(maps or s['maps'], names=split_keys(dataset, part, splits, maps))

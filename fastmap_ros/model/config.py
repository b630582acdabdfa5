"""Model and training configuration, read from the YAML files in params/."""
import copy
import os
import sys

import yaml


def _params_dir() -> str:
    """params/ of the source tree, else the installed share/fastmap_ros/params (setup.py's data_files),
    under this interpreter's prefix or an AMENT_PREFIX_PATH entry."""
    source = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), 'params')
    if os.path.isdir(source):
        return source
    prefixes = [sys.prefix] + [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    for prefix in prefixes:
        installed = os.path.join(prefix, 'share', 'fastmap_ros', 'params')
        if os.path.isdir(installed):
            return installed
    return source


PARAMS_DIR = _params_dir()

DEFAULTS = {
    'name': 'fastmap',
    'tokenizer': {'num_bits': 9, 'enc_width': 128, 'dec_width': 128},
    'transformer': {'dim': 256, 'depth': 4, 'heads': 4, 'mlp_ratio': 4.0},
    'train': {
        'seed': 0,
        'val_floors': ['Forkland_0', 'Merom_0', 'Onaga_0'],
        'tokenizer': {'steps': 3000, 'batch_windows': 8, 'batch_patches': 1024, 'empty_keep': 0.1, 'lr': 2e-3,
                      'entropy_weight': 0.1,
                      'entropy_temperature': 1.0, 'commitment_weight': 0.0},
        'transformer': {'steps': 6000, 'batch': 32, 'lr': 6e-4, 'weight_decay': 0.05,
                        'dataset_windows': 40000, 'p_object_mask': 0.9, 'p_unconditional': 0.1,
                        'p_explore_mask': 0.0},
        'checkpoint_every': 200,
    },
}


def _merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in (over or {}).items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def load_config(path: str) -> dict:
    """A YAML config over DEFAULTS; a top-level `base: other.yaml` (beside it) is read first."""
    with open(path) as f:
        cfg = yaml.safe_load(f) or {}
    base = cfg.pop('base', None)
    under = load_config(os.path.join(os.path.dirname(os.path.abspath(path)), base)) if base else DEFAULTS
    return _merge(under, cfg)


def build_kind(section: dict, kinds: dict, default: str, what: str):
    """The module a config section names by its `kind` (default when it has none), built from the
    rest of the section; kinds: kind -> class."""
    kw = dict(section)
    kind = kw.pop('kind', default)
    if kind not in kinds:
        raise ValueError(f'{what} kind must be {" or ".join(kinds)}, not {kind!r}')
    return kinds[kind](**kw)

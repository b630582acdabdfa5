"""The house-scale completion: every layer of the unseen part of a home, from the whole observed map at
once. FastMap's windows see 11 m each, so a window that is all unseen gets the model's prior; this
network sees the home.

The goal prior's U-Net (fastmap_ros.model.goal_prior: the same 20 cm input features of the observed
label grid, the same widths and global context), with one output per layer (floor, then the 15
categories): the share of a 20 cm cell's 5 cm cells that hold that layer. Trained on robot states with
perception noise on the inputs and the clean truth as the target (training/house_train.py). Its
probabilities are brought to 5 cm cells bilinearly (`upsample_probabilities`); with the windows'
they decide the unseen cells (runtime/house_map.py).
"""
import numpy as np
import torch
import torch.nn.functional as F

from fastmap_ros.model.goal_prior import _label_shares, CELL_FACTOR, GoalPrior, GoalPriorConfig


def house_completion_config(**kw) -> GoalPriorConfig:
    """The network's config: the goal prior's, with one output per layer (16)."""
    return GoalPriorConfig(**{'categories': 16, **kw})


def build_house_completion(d: dict) -> GoalPrior:
    """The network of a config dict; its `keep` and `add` (per-layer thresholds fitted on val states
    after training, scripts/calibrate_house.py; runtime/house_map.py says how they decide) become the
    module's attributes (None without them)."""
    d = dict(d)
    thresholds = {k: d.pop(k, None) for k in ('keep', 'add')}
    module = GoalPrior(GoalPriorConfig.from_dict(d))
    for name, values in thresholds.items():
        if values is not None and len(values) != module.cfg.categories:
            raise ValueError(f'house completion {name} thresholds need {module.cfg.categories} values')
        setattr(module, name, values)
    return module


def layer_shares(true_labels: np.ndarray, layers: int = 16) -> np.ndarray:
    """float32 (layers, h, w): the target, each 20 cm cell's share of 5 cm cells with each layer (label
    1 + i) in a true label grid."""
    return _label_shares(np.asarray(true_labels), layers)[1:].astype(np.float32)


def upsample_probabilities(logits: torch.Tensor, shape) -> np.ndarray:
    """(1, layers, h, w) logits at 20 cm -> float32 (layers, H, W) probabilities at 5 cm: bilinear on
    the logits (cell centres aligned), cropped to the model grid's (H, W)."""
    h, w = logits.shape[-2:]
    up = F.interpolate(logits, size=(h * CELL_FACTOR, w * CELL_FACTOR), mode='bilinear', align_corners=False)
    return torch.sigmoid(up[0, :, :shape[0], :shape[1]]).numpy()

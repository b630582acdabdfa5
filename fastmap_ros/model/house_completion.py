"""The house-scale completion: every layer of the unseen part of a home, from the whole observed map at
once. FastMap's windows see 11 m each, so a window that is all unseen gets the model's prior; this
network sees the home.

The goal prior's U-Net (fastmap_ros.model.goal_prior: the same 20 cm input features of the observed
label grid, the same widths and global context), with one output per layer (floor, then the 15
categories): the share of a 20 cm cell's 5 cm cells that hold that layer. Trained on robot states with
perception noise on the inputs and the clean truth as the target (training/house_train.py). Its
probabilities are brought to 5 cm cells bilinearly (`upsample_probabilities`); the completion blends
them with the windows' in unseen cells (runtime/house_map.py).
"""
import numpy as np
import torch
import torch.nn.functional as F

from fastmap_ros.model.goal_prior import _label_shares, CELL_FACTOR, GoalPrior, GoalPriorConfig


def house_completion_config(**kw) -> GoalPriorConfig:
    """The network's config: the goal prior's, with one output per layer (16)."""
    return GoalPriorConfig(**{'categories': 16, **kw})


def build_house_completion(d: dict) -> GoalPrior:
    """The network of a config dict; its `offsets` (per-layer logit offsets fitted on val states after
    training, scripts/calibrate_house.py; zeros without them) become the module's `offsets`."""
    d = dict(d)
    offsets = d.pop('offsets', None)
    module = GoalPrior(GoalPriorConfig.from_dict(d))
    module.offsets = torch.zeros(module.cfg.categories) if offsets is None else \
        torch.tensor(offsets, dtype=torch.float32)
    if module.offsets.shape != (module.cfg.categories,):
        raise ValueError(f'house completion offsets need {module.cfg.categories} values')
    return module


def house_logits(module, x: torch.Tensor) -> torch.Tensor:
    """The network's logits with its offsets (each moves one layer's 0.5 threshold)."""
    return module(x) + module.offsets.view(1, -1, 1, 1)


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

"""The house-scale completion (fastmap_ros.model.house_completion) on a map of any size and
resolution: resampled to the model's 5 cm cells, the whole map in one network call, the layer
probabilities returned in the input geometry; and their blend with the windows' completion.

Near what was seen, the windows (5 cm detail, the observed edges) are right more often; far from it,
only the whole house says what is there. So an unseen cell takes the windows' probabilities within
HOUSE_BLEND_NEAR_M of the nearest observed cell, the house's beyond HOUSE_BLEND_FAR_M, and a linear
mix in between. HouseMap keeps the last map's result, so a map sent again costs no network call."""
import hashlib

import numpy as np
import torch
from scipy import ndimage

from fastmap_ros.model.goal_prior import features_for
from fastmap_ros.model.house_completion import house_logits, upsample_probabilities
from fastmap_ros.model.layers import RESOLUTION_M
from fastmap_ros.runtime.house_prior import _resample
from fastmap_ros.runtime.tiling import model_grid_shape

# chosen on the val splits (docs/EVALUATION.md, "House-scale completion")
HOUSE_BLEND_NEAR_M = 0.0
HOUSE_BLEND_FAR_M = 0.5


@torch.no_grad()
def layer_probabilities(module, labels: np.ndarray, resolution: float) -> np.ndarray:
    """float32 (16, H, W): the house completion's probability of each layer in each cell of a label
    grid (int, -1 unknown) of `resolution` metres a cell."""
    labels = np.asarray(labels)
    shape5 = model_grid_shape(labels.shape, resolution)
    labels5 = _resample(labels, shape5, RESOLUTION_M, resolution)
    x = torch.from_numpy(features_for(module, labels5)[None])
    p5 = upsample_probabilities(house_logits(module, x), shape5)
    return np.ascontiguousarray(_resample(p5, labels.shape, resolution, RESOLUTION_M), np.float32)


def blend_weight(observed: np.ndarray, resolution: float, near_m: float = None, far_m: float = None) -> np.ndarray:
    """float32 (H, W) in 0..1: the house completion's share in each cell (0 on observed cells);
    near_m, far_m: None for HOUSE_BLEND_NEAR_M, HOUSE_BLEND_FAR_M."""
    near_m = HOUSE_BLEND_NEAR_M if near_m is None else near_m
    far_m = HOUSE_BLEND_FAR_M if far_m is None else far_m
    observed = np.asarray(observed, bool)
    if not observed.any():
        return np.ones(observed.shape, np.float32)
    d = ndimage.distance_transform_edt(~observed) * resolution
    if far_m <= near_m:
        w = d > near_m
    else:
        w = np.clip((d - near_m) / (far_m - near_m), 0.0, 1.0)
    return np.where(observed, 0.0, w).astype(np.float32)


def blend(window_probs: np.ndarray, house_probs: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """(16, H, W) layer probabilities: the windows' and the house's, mixed by weight per cell."""
    return (window_probs + weight[None] * (house_probs - window_probs)).astype(np.float32)


class HouseMap:
    """The house completion of a model with its last result kept (keyed by the label grid's bytes,
    shape and resolution)."""

    def __init__(self, module):
        self.module = module
        self._key, self._probs = None, None

    def layer_probabilities(self, labels: np.ndarray, resolution: float) -> np.ndarray:
        labels = np.ascontiguousarray(labels, np.int8)
        key = (labels.shape, float(resolution), hashlib.blake2b(labels.data, digest_size=16).digest())
        if key != self._key:
            self._probs = layer_probabilities(self.module, labels, resolution)
            self._key = key
        return self._probs


def house_map_of(model):
    """A FastMap's HouseMap; None for a model without a house completion."""
    return HouseMap(model.house) if getattr(model, 'house', None) is not None else None

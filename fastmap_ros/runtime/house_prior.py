"""The goal prior (fastmap_ros.model.goal_prior) on a map of any size and resolution: resampled to
the model's 5 cm cells, the whole map in one network call, and the probabilities returned in the
input geometry. Several goals merge by the highest probability per cell. HousePrior keeps the last
map's probabilities (all categories), so a map sent again or a new goal on the same map costs no
network call. The network runs on torch, or on whatever `logits` is given (FastMap.prior_logits: ONNX
Runtime with the ORT backends)."""
import hashlib

import numpy as np
import torch

from fastmap_ros.model.goal_prior import features_for, upsample
from fastmap_ros.model.layers import RESOLUTION_M
from fastmap_ros.runtime.tiling import model_grid_shape, resample_index


def _resample(stack: np.ndarray, shape: tuple, res_out: float, res_in: float) -> np.ndarray:
    """(..., H, W) nearest-neighbour onto shape (h, w) cells of res_out metres."""
    (h, w), (H, W) = shape, stack.shape[-2:]
    if (h, w) == (H, W):
        return stack
    ry, rx = resample_index(h, res_out, res_in, H), resample_index(w, res_out, res_in, W)
    return stack[..., ry, :][..., rx]


@torch.no_grad()
def category_probabilities(module, labels: np.ndarray, resolution: float, logits=None) -> np.ndarray:
    """float32 (categories, H, W) in 0..1: the probability that each cell lies within 0.5 m of goal
    category c (at index c - 1) for a label grid (int, -1 unknown) of `resolution` metres a cell.
    logits: the network as a function of its numpy input (None: module on torch)."""
    labels = np.asarray(labels)
    shape5 = model_grid_shape(labels.shape, resolution)
    labels5 = _resample(labels, shape5, RESOLUTION_M, resolution)
    x = features_for(module, labels5)[None]
    z = torch.from_numpy(logits(x)) if logits is not None else module(torch.from_numpy(x))
    p5 = upsample(torch.sigmoid(z)[0].numpy(), shape5)
    return np.ascontiguousarray(_resample(p5, labels.shape, resolution, RESOLUTION_M), np.float32)


def prior_probabilities(module, labels: np.ndarray, goals, resolution: float) -> np.ndarray:
    """float32 (H, W): category_probabilities of the most likely of `goals` (layer indices 1..15)."""
    p = category_probabilities(module, labels, resolution)
    return p[[int(g) - 1 for g in goals]].max(0)


class HousePrior:
    """The goal prior of a model with its last result kept: keyed by the label grid's bytes, shape
    and resolution, the categories all computed at once (a goal change reuses them). logits: as in
    category_probabilities."""

    def __init__(self, module, logits=None):
        self.module, self.logits = module, logits
        self._key, self._probs = None, None

    def category_probabilities(self, labels: np.ndarray, resolution: float) -> np.ndarray:
        labels = np.ascontiguousarray(labels, np.int8)
        key = (labels.shape, float(resolution), hashlib.blake2b(labels.data, digest_size=16).digest())
        if key != self._key:
            self._probs = category_probabilities(self.module, labels, resolution, self.logits)
            self._key = key
        return self._probs

    def probabilities(self, labels: np.ndarray, goals, resolution: float) -> np.ndarray:
        """As prior_probabilities, from the kept result where the map is the last one."""
        return self.category_probabilities(labels, resolution)[[int(g) - 1 for g in goals]].max(0)


def house_prior_of(model):
    """A FastMap's HousePrior, its network on the model's prior backend (FastMap.prior_logits);
    None for a model without a prior."""
    return HousePrior(model.prior, model.prior_logits) if model.prior is not None else None

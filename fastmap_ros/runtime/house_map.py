"""The house-scale completion (fastmap_ros.model.house_completion) on a map of any size and resolution:
resampled to the model's 5 cm cells, the whole map in one network call, the layer probabilities
returned in the input geometry; and how they decide the unseen cells together with the windows'
completion.

Copying the nearest observed label is right where what was seen goes on (a room's floor past its
frontier, the rest of a half-seen bed) and wrong where it does not (floor painted behind every wall,
out of the home); far from what was seen it beats FastMap's windows on a robot's maps
(docs/EVALUATION.md), near it the windows are as good and draw the goal (objmask50's half-seen
windows are mostly near). The house completion knows the home's extent and what lies in rooms nobody
has seen, but only as a calibrated, mostly low probability. So an unseen cell within HOUSE_NEAR_M of
a seen one keeps the windows' values; one farther starts from nearest fill (the goal layers from the
windows), and each layer has two thresholds on the house probability, fitted on val robot states
(scripts/calibrate_house.py): the cell keeps the layer it starts with where the house probability is
at least `keep` (the house vetoes what it is sure is not there), and gets a layer it does not start
with where the house probability is at least `add`. `fuse` gives that decision as probabilities, so
the 0.5 threshold of every later step (labels, occupancy, the goal draw) applies it: fused =
min(start, house through keep) where the start draws the layer, house through add elsewhere (a
probability "through t" is 0.5 at t). HouseMap keeps the last map's result, so a map sent again
costs no network call."""
import hashlib

import numpy as np
import torch
from scipy import ndimage

from msg_adapters import labels_to_layers

from fastmap_ros.model.goal_prior import features_for
from fastmap_ros.model.house_completion import upsample_probabilities
from fastmap_ros.model.layers import RESOLUTION_M
from fastmap_ros.runtime.house_prior import _resample
from fastmap_ros.runtime.nearest import nearest_fill
from fastmap_ros.runtime.tiling import model_grid_shape

EPS = 1e-6
HOUSE_NEAR_M = 1.0  # unseen cells this near a seen one keep the windows' values (chosen on val)
NEVER = 0.99  # an add threshold this high adds nothing (scripts/calibrate_house.py's "never")


@torch.no_grad()
def layer_probabilities(module, labels: np.ndarray, resolution: float, channels=None, logits=None) -> np.ndarray:
    """float32 (16, H, W): the house completion's probability of each layer in each cell of a label
    grid (int, -1 unknown) of `resolution` metres a cell (the network's own, before any threshold);
    channels: only these layers (indices), in that order; logits: the network as a function of its
    numpy input (None: module on torch; FastMap.house_logits: ONNX Runtime with the ORT backends)."""
    labels = np.asarray(labels)
    shape5 = model_grid_shape(labels.shape, resolution)
    labels5 = _resample(labels, shape5, RESOLUTION_M, resolution)
    x = features_for(module, labels5)[None]
    logits = torch.from_numpy(logits(x)) if logits is not None else module(torch.from_numpy(x))
    if channels is not None:
        logits = logits[:, list(channels)]
    p5 = upsample_probabilities(logits, shape5)
    return np.ascontiguousarray(_resample(p5, labels.shape, resolution, RESOLUTION_M), np.float32)


def through(p: np.ndarray, threshold) -> np.ndarray:
    """p mapped so that the threshold lands on 0.5 (a logit offset of -logit(threshold)); threshold
    per layer (16,) against p (16, H, W)."""
    t = np.clip(np.asarray(threshold, np.float32), EPS, 1 - EPS).reshape(-1, 1, 1)
    p = np.clip(p, EPS, 1 - EPS)
    odds = (p / (1 - p)) * ((1 - t) / t)
    return (odds / (1 + odds)).astype(np.float32)


def fuse(start: np.ndarray, house_probs: np.ndarray, observed: np.ndarray, keep, add) -> np.ndarray:
    """(16, H, W) layer probabilities to start from (observed cells keep theirs), decided together with
    the house's in unseen cells (see the module's docstring)."""
    drawn = start >= 0.5
    fused = np.where(drawn, np.minimum(start, through(house_probs, keep)), through(house_probs, add))
    return np.where(observed[None], start, fused).astype(np.float32)


def far_cells(observed: np.ndarray, resolution: float) -> np.ndarray:
    """bool (H, W): the unseen cells farther than HOUSE_NEAR_M from every seen one (all of them when
    nothing is seen)."""
    observed = np.asarray(observed, bool)
    if not observed.any():
        return np.ones(observed.shape, bool)
    # 1e-6: a resolution that travelled as float32 (0.05000000074505806) keeps the cells at HOUSE_NEAR_M
    return ndimage.distance_transform_edt(~observed) * resolution > HOUSE_NEAR_M + 1e-6


def starting_point(window_probs: np.ndarray, labels: np.ndarray, observed: np.ndarray, goals=()) -> np.ndarray:
    """(16, H, W): nearest fill of the observed labels, the goal layers (indices) from the windows."""
    layers, _ = labels_to_layers(np.where(observed, labels, -1), len(window_probs))
    start = nearest_fill(layers[None].astype(np.float32), observed[None])[0]
    for g in goals:
        start[g] = window_probs[g]
    return start


class HouseMap:
    """The house completion of a model with its last result kept (keyed by the label grid's bytes,
    shape and resolution), and its keep / add thresholds (the model config's, 0.5 without them)."""

    def __init__(self, module, logits=None):
        self.module, self.logits = module, logits
        layers = module.cfg.categories
        self.keep = np.asarray(getattr(module, 'keep', None) or [0.0] * layers, np.float32)
        self.add = np.asarray(getattr(module, 'add', None) or [0.5] * layers, np.float32)
        # the layers the house decides on; the others (keep 0, add at NEVER or above) keep the start's
        self.active = np.flatnonzero((self.keep > 0) | (self.add < NEVER))
        self._key, self._probs = None, None

    def layer_probabilities(self, labels: np.ndarray, resolution: float) -> np.ndarray:
        """(len(active), H, W): the network's probabilities of the active layers."""
        labels = np.ascontiguousarray(labels, np.int8)
        key = (labels.shape, float(resolution), hashlib.blake2b(labels.data, digest_size=16).digest())
        if key != self._key:
            self._probs = layer_probabilities(self.module, labels, resolution, self.active, self.logits)
            self._key = key
        return self._probs

    def complete(self, window_probs, labels, observed, resolution: float, goals=()) -> np.ndarray:
        """The layer probabilities of a map: the windows' on observed cells and within HOUSE_NEAR_M of
        one, the house's decision from starting_point in the other unseen ones."""
        far = far_cells(observed, resolution)
        if not far.any():
            return window_probs
        labels = np.where(observed, labels, -1)
        house = self.layer_probabilities(labels, resolution)
        start = starting_point(window_probs, labels, observed, goals)
        k = self.active
        start[k] = fuse(start[k], house, observed, self.keep[k], self.add[k])
        return np.where(far[None], start, window_probs)


def house_map_of(model):
    """A FastMap's HouseMap, its network on the model's house backend (FastMap.house_logits); None
    for a model without a house completion."""
    return HouseMap(model.house, model.house_logits) if getattr(model, 'house', None) is not None else None

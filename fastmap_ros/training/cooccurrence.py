"""Two goal likelihoods that need no network, the rows a learned goal prior is measured against:

- near-seen: unseen cells nearer the seen region first (what frontier exploration assumes);
- co-occurrence: how often goal category c lies within 0.5 m of a cell at each distance from each
  category k (floor included), counted on the true maps of the train floors; for a robot's map the
  distances are those to the observed cells of k, and the evidence of the categories is added
  naive-Bayes style: score = sum over k of log(p(c | d_k) / p(c)).
"""
import numpy as np
from scipy import ndimage

from fastmap_ros.model.goal_prior import CELL_FACTOR, prior_features, prior_targets, upsample

BINS_M = (0.5, 1.0, 2.0, 3.0, 5.0, 8.0)  # distance bin edges; beyond the last, and 'absent', have bins too
NUM_BINS = len(BINS_M) + 2
CELL_M = 0.05 * CELL_FACTOR


def near_seen_score(observed: np.ndarray) -> np.ndarray:
    """-(distance to the nearest observed cell), in cells: higher is nearer."""
    if not observed.any():
        return np.zeros(observed.shape, np.float32)
    return -ndimage.distance_transform_edt(~observed).astype(np.float32)


def _distance_bins(present: np.ndarray) -> np.ndarray:
    """(K, h, w) bool layer masks at prior cells -> (K, h, w) distance bin indices (last bin: absent)."""
    out = np.full(present.shape, NUM_BINS - 1, np.int64)
    for k, m in enumerate(present):
        if m.any():
            d = ndimage.distance_transform_edt(~m) * CELL_M
            out[k] = np.digitize(d, BINS_M)
    return out


class CooccurrencePrior:
    """Counts n[c, k, bin] (cells near c) and t[k, bin] (all home cells) over true maps."""

    def __init__(self, categories: int = 15, layers: int = 16):
        self.near = np.zeros((categories, layers, NUM_BINS))
        self.total = np.zeros((layers, NUM_BINS))
        self.base_near = np.zeros(categories)
        self.base_total = 0.0

    def count(self, true_labels: np.ndarray):
        """Add one true floor (label grid at model resolution)."""
        x = prior_features(true_labels)
        home = x[1:].sum(0) > 0  # cells of the home: any layer
        targets = prior_targets(true_labels)[:, home]
        bins = _distance_bins(x[1:] > 0)[:, home]  # (K, n)
        for k in range(bins.shape[0]):
            self.total[k] += np.bincount(bins[k], minlength=NUM_BINS)
            for c in range(targets.shape[0]):
                self.near[c, k] += np.bincount(bins[k], weights=targets[c], minlength=NUM_BINS)
        self.base_near += targets.sum(1)
        self.base_total += home.sum()

    def log_ratio(self) -> np.ndarray:
        """(C, K, bins) log(p(c | d_k in bin) / p(c)), smoothed."""
        p = (self.near + 1.0) / (self.total[None] + 2.0)
        base = (self.base_near + 1.0) / (self.base_total + 2.0)
        return np.log(p / base[:, None, None])

    def score(self, labels: np.ndarray, goal: int) -> np.ndarray:
        """(H, W) score of goal category `goal` (1..15) for a partial label grid (-1 unknown)."""
        x = prior_features(labels)
        bins = _distance_bins(x[1:] > 0)
        lr = self.log_ratio()[goal - 1]  # (K, bins)
        s = np.take_along_axis(lr, bins.reshape(len(lr), -1), axis=1).sum(0).reshape(bins.shape[1:])
        return upsample(s, labels.shape).astype(np.float32)

    def save(self, path: str):
        np.savez(path, near=self.near, total=self.total, base_near=self.base_near, base_total=self.base_total)

    @classmethod
    def load(cls, path: str) -> 'CooccurrencePrior':
        with np.load(path) as z:
            p = cls(*z['near'].shape[:2])
            p.near, p.total, p.base_near = z['near'], z['total'], z['base_near']
            p.base_total = float(z['base_total'])
        return p

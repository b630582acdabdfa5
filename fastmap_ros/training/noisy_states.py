"""Exploration states seen through perception noise (worlds/perception_noise.py): the inputs of the
goal prior's and the house completion's training, and of the robot-state evaluation, with the clean
truth kept as the target."""
import numpy as np

from fastmap_ros.model.goal_prior import GoalPriorConfig, prior_features, with_fusion_input
from fastmap_ros.worlds.perception_noise import PerceivedFloor, trajectory_starts


class NoisyStates:
    """A StateSet (training/prior_train.py) whose states are seen through perception noise: each
    floor's PerceivedFloor per (level, seed) made once, and each state's trajectory so far (for
    drift)."""

    def __init__(self, states, cfg: GoalPriorConfig = None):
        self.s = states
        self.cfg = cfg  # the network the inputs are for (None: the U-Net's features alone)
        self.starts = [trajectory_starts(obs) for obs in states.observed]
        self._perceived = {}

    def __len__(self):
        return len(self.s)

    def labels(self, j: int, noise: str, seed: int) -> tuple:
        """(noisy label grid, observed mask) of state j."""
        k, i = self.s.index[j]
        w, obs = self.s.worlds[k], self.s.observed[k]
        if noise == 'clean':
            return np.where(obs[i], w.labels, -1).astype(np.int8), obs[i]
        key = (k, noise, seed)
        if key not in self._perceived:
            self._perceived[key] = PerceivedFloor(w.labels, noise, seed=[seed, k])
        return self._perceived[key].noisy_labels(obs[self.starts[k][i]:i + 1]), obs[i]

    def inputs(self, j: int, noise: str, seed: int, outside_weight: float = 1.0):
        """(features (C, h, w), targets, loss weights (h, w)) of state j: weight 1 on the unseen cells
        of the home, outside_weight on the unseen ones outside it (StateSet.inputs' weights)."""
        k, _ = self.s.index[j]
        labels, _ = self.labels(j, noise, seed)
        x = self.model_input(prior_features(labels, distances=self.s.distances))
        weight = (x[0] < 0.5) * np.where(self.s.home[k], 1.0, outside_weight)
        return x, self.s.targets[k], weight.astype(np.float32)

    def model_input(self, x: np.ndarray) -> np.ndarray:
        """prior_features' x as the network of cfg takes it (with_fusion_input)."""
        return with_fusion_input(x, self.cfg) if self.cfg is not None else x

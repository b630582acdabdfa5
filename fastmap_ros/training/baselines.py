"""Reference predictors for the evaluation table: observed-only and nearest-observed fill."""
import numpy as np

from fastmap_ros.runtime.nearest import nearest_fill


def observed_only(layers: np.ndarray, observed: np.ndarray, goal: int):
    """Unobserved cells hold nothing; the goal likelihood is flat (no information)."""
    probs = (layers * observed).astype(np.float32)
    return probs, np.zeros(observed.shape, np.float32)


def nearest_observed_fill(layers: np.ndarray, observed: np.ndarray, goal: int):
    """Every unobserved cell copies the nearest observed cell; padding counts as observed."""
    if observed.all() or not observed.any():
        return observed_only(layers, observed, goal)
    probs = nearest_fill(layers[None], observed[None])[0]
    return probs, probs[goal] if goal >= 1 else np.zeros(observed.shape, np.float32)

"""Reference predictors for the evaluation table (observed-only, nearest-observed fill) and the batched
nearest fill that the context decoder also reads."""
import numpy as np
from scipy.ndimage import distance_transform_edt


def observed_only(layers: np.ndarray, observed: np.ndarray, goal: int):
    """Unobserved cells hold nothing; the goal likelihood is flat (no information)."""
    probs = (layers * observed).astype(np.float32)
    return probs, np.zeros(observed.shape, np.float32)


def nearest_fill(layers: np.ndarray, observed: np.ndarray, return_distance: bool = False):
    """(B, C, H, W), (B, H, W) bool -> (B, C, H, W) float32: every unobserved cell copies its
    nearest observed cell; a window with nothing (or everything) observed is its observed cells.
    return_distance: also (B, H, W) float32, cells to the nearest observed cell (0 on observed
    cells; 0 everywhere in a window with nothing observed)."""
    out = np.zeros(layers.shape, np.float32)
    dist = np.zeros(observed.shape, np.float32)
    for b in range(len(layers)):
        if observed[b].all() or not observed[b].any():
            out[b] = layers[b] * observed[b]
            continue
        d, (iy, ix) = distance_transform_edt(~observed[b], return_distances=True, return_indices=True)
        out[b] = layers[b][:, iy, ix]
        dist[b] = d
    return (out, dist) if return_distance else out


def nearest_observed_fill(layers: np.ndarray, observed: np.ndarray, goal: int):
    """Every unobserved cell copies the nearest observed cell; padding counts as observed."""
    if observed.all() or not observed.any():
        return observed_only(layers, observed, goal)
    probs = nearest_fill(layers[None], observed[None])[0]
    return probs, probs[goal] if goal >= 1 else np.zeros(observed.shape, np.float32)

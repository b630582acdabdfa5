"""Nearest-observed fill, batched: the context decoder's input and the evaluation's baseline."""
import numpy as np
from scipy.ndimage import distance_transform_edt


def nearest_fill(layers: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """(B, C, H, W), (B, H, W) bool -> (B, C, H, W) float32: every unobserved cell copies its
    nearest observed cell; a window with nothing (or everything) observed is its observed cells."""
    out = np.zeros(layers.shape, np.float32)
    for b in range(len(layers)):
        if observed[b].all() or not observed[b].any():
            out[b] = layers[b] * observed[b]
            continue
        _, (iy, ix) = distance_transform_edt(~observed[b], return_indices=True)
        out[b] = layers[b][:, iy, ix]
    return out

"""Nearest-observed fill, batched: the decoder's input and the evaluation's baseline."""
import numpy as np
from scipy.ndimage import distance_transform_edt


def nearest_fill(layers: np.ndarray, observed: np.ndarray, return_distance: bool = False,
                 out: np.ndarray = None, dist_out: np.ndarray = None):
    """(B, C, H, W), (B, H, W) bool -> (B, C, H, W) float32: every unobserved cell copies its
    nearest observed cell; a window with nothing (or everything) observed is its observed cells.
    return_distance: also (B, H, W) float32, cells to the nearest observed cell (0 on observed
    cells; 0 everywhere in a window with nothing observed). out, dist_out: float32 arrays to write
    into (each window's (C, H, W) contiguous), e.g. parts of a bigger buffer."""
    B, C, H, W = layers.shape
    if out is None:
        out = np.empty(layers.shape, np.float32)
    elif not all(out[b].flags.c_contiguous for b in range(B)):
        raise ValueError('nearest_fill: each window of out must be C-contiguous')
    if return_distance and dist_out is None:
        dist_out = np.empty(observed.shape, np.float32)
    for b in range(B):
        if observed[b].all() or not observed[b].any():
            np.multiply(layers[b], observed[b], out=out[b], casting='unsafe')
            if return_distance:
                dist_out[b] = 0.0
            continue
        found = distance_transform_edt(~observed[b], return_distances=return_distance, return_indices=True)
        d, (iy, ix) = found if return_distance else (None, found)
        # one gather of flat indices (a take along the cells) is 3x faster than [:, iy, ix]
        src = np.asarray(layers[b], np.float32).reshape(C, H * W)
        np.take(src, (iy * W + ix).ravel(), axis=1, out=out[b].reshape(C, H * W))
        if return_distance:
            dist_out[b] = d
    return (out, dist_out) if return_distance else out

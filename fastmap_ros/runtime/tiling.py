"""Maps of any size and resolution: resample to the model's 5 cm cells, cover with overlapping
224 x 224 windows (several goals and all windows in one batch), blend, and return the result in
the input's exact geometry with its observed cells unchanged."""
import numpy as np

from fastmap_ros.runtime.inference import FastMap, merge_goals
from fastmap_ros.model.layers import RESOLUTION_M, WINDOW


def window_starts(length: int, overlap: float) -> list:
    """Start offsets of windows covering [0, length) with at least `overlap` share between neighbours."""
    if length <= WINDOW:
        return [0]
    stride = max(16, int(WINDOW * (1 - overlap)))
    count = int(np.ceil((length - WINDOW) / stride)) + 1
    return [int(round(s)) for s in np.linspace(0, length - WINDOW, count)]


def blend_weight() -> np.ndarray:
    """(224, 224) weights falling towards window edges, so overlapping windows blend smoothly."""
    ramp = np.minimum(np.arange(WINDOW) + 1, WINDOW - np.arange(WINDOW)).astype(np.float32)
    return np.minimum.outer(ramp, ramp)


def resample_index(n_out: int, res_out: float, res_in: float, n_in: int) -> np.ndarray:
    """Nearest-neighbour source index along one axis, sampling at output cell centres."""
    idx = np.floor((np.arange(n_out) + 0.5) * res_out / res_in).astype(np.int64)
    return np.clip(idx, 0, n_in - 1)


def model_grid_shape(shape: tuple, resolution: float) -> tuple:
    """(h, w) of a map of `shape` cells at `resolution` m once resampled to the model's 5 cm cells."""
    scale = resolution / RESOLUTION_M
    return tuple(max(1, int(round(n * scale))) for n in shape)


def resample_pair(stack: np.ndarray, plane: np.ndarray, shape: tuple, res_out: float, res_in: float):
    """A (C, H, W) and an (H, W) array of one grid, nearest-neighbour onto `shape` (h, w) cells of
    res_out metres; the arrays themselves when the shape does not change."""
    (h, w), (H, W) = shape, plane.shape
    if (h, w) == (H, W):
        return stack, plane
    ry = resample_index(h, res_out, res_in, H)
    rx = resample_index(w, res_out, res_in, W)
    return stack[:, ry][:, :, rx], plane[ry][:, rx]


def complete_map(model: FastMap, layers: np.ndarray, observed: np.ndarray, resolution: float,
                 goals=(), conditional: bool = True, overlap: float = 0.25, max_batch: int = 32):
    """layers (16, H, W) in [0, 1], observed (H, W) bool, resolution in metres per cell, goals: layer
    indices (empty: unconditional). Returns (probs (16, H, W) float32, goal_likelihood (H, W) float32)."""
    C, H, W = layers.shape
    layers = np.asarray(layers, np.float32)
    h5, w5 = model_grid_shape((H, W), resolution)
    native = (h5, w5) == (H, W)  # a 5 cm map (or one that rounds to its own size): no resampling
    lay5, obs5 = resample_pair(layers, observed, (h5, w5), RESOLUTION_M, resolution)
    Hp, Wp = max(h5, WINDOW), max(w5, WINDOW)
    if (Hp, Wp) == (h5, w5):
        lay_p, obs_p = lay5, obs5
    else:
        lay_p = np.zeros((C, Hp, Wp), np.float32)
        obs_p = np.ones((Hp, Wp), bool)  # padding beyond the map is observed empty space
        lay_p[:, :h5, :w5] = lay5
        obs_p[:h5, :w5] = obs5
    boxes = [(y, x) for y in window_starts(Hp, overlap) for x in window_starts(Wp, overlap)]
    goal_list = list(goals) if len(goals) else [-1]
    jobs = [(b, g) for b in boxes for g in goal_list]
    results = {}
    for s in range(0, len(jobs), max_batch):
        chunk = jobs[s:s + max_batch]
        if len(chunk) == 1 and lay_p.shape[1:] == (WINDOW, WINDOW):  # the map is one window
            win_l, win_o = lay_p[None], obs_p[None]
        else:
            win_l = np.stack([lay_p[:, y:y + WINDOW, x:x + WINDOW] for (y, x), _ in chunk])
            win_o = np.stack([obs_p[y:y + WINDOW, x:x + WINDOW] for (y, x), _ in chunk])
        probs, gl = model.complete_windows(win_l, win_o, [g for _, g in chunk],
                                           conditional=conditional and goal_list != [-1])
        for k, (box, g) in enumerate(chunk):
            results.setdefault(box, []).append((probs[k], gl[k]))
    merged = {}
    for box, runs in results.items():
        merged[box] = merge_goals(np.stack([r[0] for r in runs]), np.stack([r[1] for r in runs])) \
            if len(runs) > 1 else runs[0]
    if len(boxes) == 1:  # one window: nothing to blend
        probs5, gl5 = (a[..., :h5, :w5] for a in merged[boxes[0]])
    else:
        acc = np.zeros((C, Hp, Wp), np.float32)
        acc_gl = np.zeros((Hp, Wp), np.float32)
        acc_w = np.zeros((Hp, Wp), np.float32)
        weight = blend_weight()
        for (y, x), (p, gl) in merged.items():
            acc[:, y:y + WINDOW, x:x + WINDOW] += p * weight
            acc_gl[y:y + WINDOW, x:x + WINDOW] += gl * weight
            acc_w[y:y + WINDOW, x:x + WINDOW] += weight
        probs5 = (acc / acc_w)[:, :h5, :w5]
        gl5 = (acc_gl / acc_w)[:h5, :w5]
    if native and len(boxes) == 1:
        # complete_windows pasted the observed cells back already, on this very grid
        return np.ascontiguousarray(probs5), np.ascontiguousarray(gl5)
    # back to the input geometry, then the input's own observed cells exactly as given
    probs, gl = resample_pair(probs5, gl5, (H, W), resolution, RESOLUTION_M)
    probs = np.where(observed[None], layers, probs).astype(np.float32)
    if goal_list != [-1]:
        gl = np.where(observed, layers[goal_list].max(0), gl)
    return probs, gl.astype(np.float32)

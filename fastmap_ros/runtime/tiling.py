"""Maps of any size and resolution: resample to the model's 5 cm cells, cover with overlapping
224 x 224 windows (several goals and all windows in one batch), blend, and return the result in
the input's exact geometry with its observed cells unchanged. With a WindowCache, a map that
differs from the previous one only in some windows recomputes only those."""
import threading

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


class WindowCache:
    """The windows of the previous map of one stream (a robot's map grows a little at a time): its
    model-grid input and each window's result. complete_map() reuses a window whose input cells are
    all unchanged, for the same model settings, goals and map shape; windows then run one per model
    call, so a window's result is the same whether it is computed now or reused (exactly equal to a
    full recompute). Thread-safe: each call reads and replaces one consistent snapshot."""

    def __init__(self):
        self._lock = threading.Lock()
        self._snapshot = None  # (key, layers, observed, {(box, goal): (probs, likelihood)})
        self.reused = self.computed = 0  # windows of the last call

    def lookup(self, key, layers, observed, boxes) -> dict:
        """-> {(box, goal): result} reusable for this input (the arrays are kept, not copied)."""
        with self._lock:
            snap = self._snapshot
        if snap is None or snap[0] != key:
            return {}
        changed = (observed != snap[2]) | (layers != snap[1]).any(0)
        clean = {box for box in boxes if not changed[box[0]:box[0] + WINDOW, box[1]:box[1] + WINDOW].any()}
        return {job: r for job, r in snap[3].items() if job[0] in clean}

    def store(self, key, layers, observed, results: dict, reused: int):
        with self._lock:
            self._snapshot = (key, layers, observed, results)
            self.reused, self.computed = reused, len(results) - reused


def complete_map(model: FastMap, layers: np.ndarray, observed: np.ndarray, resolution: float,
                 goals=(), conditional: bool = True, overlap: float = 0.25, max_batch: int = 32,
                 cache: WindowCache = None):
    """layers (16, H, W) in [0, 1], observed (H, W) bool, resolution in metres per cell, goals: layer
    indices (empty: unconditional). Returns (probs (16, H, W) float32, goal_likelihood (H, W) float32).
    cache: reuse the unchanged windows of the previous call (one window per model call then); the
    arrays given are kept until the next call, so the caller must not change them in place."""
    return complete_maps(model, [(layers, observed, resolution, goals)], conditional, overlap, max_batch,
                         caches=[cache])[0]


class _Tiles:
    """One map on the model's grid: resampled, padded to whole windows, and its window boxes."""

    def __init__(self, layers, observed, resolution, goals, overlap):
        C, H, W = layers.shape
        self.layers, self.observed, self.resolution = np.asarray(layers, np.float32), observed, resolution
        self.h5, self.w5 = h5, w5 = model_grid_shape((H, W), resolution)
        self.native = (h5, w5) == (H, W)  # a 5 cm map (or one that rounds to its own size): no resampling
        lay5, obs5 = resample_pair(self.layers, observed, (h5, w5), RESOLUTION_M, resolution)
        Hp, Wp = max(h5, WINDOW), max(w5, WINDOW)
        if (Hp, Wp) == (h5, w5):
            self.lay_p, self.obs_p = lay5, obs5
        else:
            self.lay_p = np.zeros((C, Hp, Wp), np.float32)
            self.obs_p = np.ones((Hp, Wp), bool)  # padding beyond the map is observed empty space
            self.lay_p[:, :h5, :w5] = lay5
            self.obs_p[:h5, :w5] = obs5
        self.boxes = [(y, x) for y in window_starts(Hp, overlap) for x in window_starts(Wp, overlap)]
        self.goal_list = list(goals) if len(goals) else [-1]
        self.done = {}  # (box, goal) -> (probs, likelihood) reused from a WindowCache
        self.fresh = {}  # ... computed now

    def window(self, box):
        y, x = box
        return self.lay_p[:, y:y + WINDOW, x:x + WINDOW], self.obs_p[y:y + WINDOW, x:x + WINDOW]

    def finish(self):
        """-> (probs (16, H, W), goal likelihood (H, W)) in the input geometry."""
        C = self.layers.shape[0]
        h5, w5 = self.h5, self.w5
        merged = {}
        for box in self.boxes:
            runs = [self.done.get((box, g)) or self.fresh[box, g] for g in self.goal_list]
            merged[box] = merge_goals(np.stack([r[0] for r in runs]), np.stack([r[1] for r in runs])) \
                if len(runs) > 1 else runs[0]
        if len(self.boxes) == 1:  # one window: nothing to blend
            probs5, gl5 = (a[..., :h5, :w5] for a in merged[self.boxes[0]])
        else:
            Hp, Wp = self.obs_p.shape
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
        if self.native and len(self.boxes) == 1:
            # complete_windows pasted the observed cells back already, on this very grid
            return np.ascontiguousarray(probs5), np.ascontiguousarray(gl5)
        # back to the input geometry, then the input's own observed cells exactly as given
        layers, observed = self.layers, self.observed
        probs, gl = resample_pair(probs5, gl5, observed.shape, self.resolution, RESOLUTION_M)
        probs = np.where(observed[None], layers, probs).astype(np.float32)
        if self.goal_list != [-1]:
            gl = np.where(observed, layers[self.goal_list].max(0), gl)
        return probs, gl.astype(np.float32)


def complete_maps(model: FastMap, maps, conditional: bool = True, overlap: float = 0.25,
                  max_batch: int = 32, caches=None) -> list:
    """Several maps in shared batches of windows: maps is a list of (layers, observed, resolution,
    goals) as complete_map's arguments; -> a list of complete_map's results, in order. Every map
    gives the same result as completed alone. caches: a WindowCache (or None) per map."""
    tiles = [_Tiles(*m, overlap) for m in maps]
    caches = caches or [None] * len(tiles)
    keys = {}
    for t, cache in zip(tiles, caches):
        if cache is not None:
            cond = conditional and t.goal_list != [-1]
            keys[id(t)] = (model.settings_key, t.lay_p.shape, tuple(t.goal_list), cond, tuple(t.boxes))
            t.done = cache.lookup(keys[id(t)], t.lay_p, t.obs_p, t.boxes)
            max_batch = 1  # see WindowCache
    groups = [[(t, b, g) for t in tiles if (t.goal_list != [-1]) == cond for b in t.boxes for g in t.goal_list
               if (b, g) not in t.done]
              for cond in (True, False)]  # a batch is all conditional or all unconditional
    chunks = [jobs[s:s + max_batch] for jobs in groups for s in range(0, len(jobs), max_batch)]
    for chunk in chunks:
        if len(chunk) == 1 and chunk[0][0].lay_p.shape[1:] == (WINDOW, WINDOW):  # the map is one window
            win_l, win_o = chunk[0][0].lay_p[None], chunk[0][0].obs_p[None]
        else:
            wins = [t.window(b) for t, b, _ in chunk]
            win_l, win_o = np.stack([w[0] for w in wins]), np.stack([w[1] for w in wins])
        probs, gl = model.complete_windows(win_l, win_o, [g for _, _, g in chunk],
                                           conditional=conditional and chunk[0][0].goal_list != [-1])
        for k, (t, box, g) in enumerate(chunk):
            t.fresh[box, g] = (probs[k], gl[k])
    for t, cache in zip(tiles, caches):
        if cache is not None:
            cache.store(keys[id(t)], t.lay_p, t.obs_p, {**t.done, **t.fresh}, len(t.done))
    return [t.finish() for t in tiles]

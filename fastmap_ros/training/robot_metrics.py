"""Metrics of the robot-state completion protocol: a completed label grid of a whole floor against its
true label grid, on the cells the robot has not seen. Everything accumulates over states; `summary()`
reports, overall and by observed share of the floor.

- mIoU: per layer, intersection over union of completed and true label on the unseen cells the truth
  labels floor or an object, pooled over states, averaged over the layers with a union;
- free-space IoU: completed floor against true floor on all unseen cells within the home's bounding
  box (as occupancy-anticipation work scores it);
- floor outside: the share of unseen cells the truth leaves without a layer (walls, outside the home)
  that the completion makes floor;
- instances: true object instances with no cell seen, found (recall) when the completion draws their
  category within INSTANCE_M of them; completed instances (connected unseen cells of one category)
  right (precision) when a true instance of their category lies within INSTANCE_M.
"""
import numpy as np
from scipy import ndimage

LAYERS = 16
FLOOR = 1  # the floor's label
INSTANCE_M = 0.5
BINS = (0.0, 0.2, 0.4, 0.6, 0.8, 1.01)  # observed share of the floor's navigable cells
EIGHT = np.ones((3, 3), bool)


def bin_name(lo: float, hi: float) -> str:
    return f'{int(round(lo * 100))}-{min(100, int(round(hi * 100)))}%'


class _Acc:
    def __init__(self):
        self.inter = np.zeros(LAYERS)
        self.union = np.zeros(LAYERS)
        self.free = np.zeros(2)  # intersection, union
        self.outside = np.zeros(2)  # made floor, cells
        self.found = np.zeros(2)  # hidden instances found, hidden instances
        self.right = np.zeros(2)  # completed instances right, completed instances
        self.states = 0

    def summary(self) -> dict:
        keep = self.union > 0
        ratio = (lambda a: 100.0 * float(a[0] / a[1]) if a[1] else None)
        return {'states': self.states,
                'mIoU': 100.0 * float((self.inter[keep] / self.union[keep]).mean()) if keep.any() else None,
                'free_IoU': ratio(self.free), 'floor_outside': ratio(self.outside),
                'instance_recall': ratio(self.found), 'instance_precision': ratio(self.right),
                'iou_per_layer': [100.0 * float(i / u) if u else None for i, u in zip(self.inter, self.union)]}


def bounding_box(truth: np.ndarray) -> np.ndarray:
    """bool (H, W): the bounding box of the cells with a layer."""
    box = np.zeros(truth.shape, bool)
    ys, xs = np.nonzero(truth > 0)
    if len(ys):
        box[ys.min():ys.max() + 1, xs.min():xs.max() + 1] = True
    return box


class RobotStateMetrics:
    def __init__(self, resolution: float = 0.05):
        self.all = _Acc()
        self.bins = [_Acc() for _ in BINS[:-1]]
        self.near = max(1, int(round(INSTANCE_M / resolution)))
        self._truth_key, self._truth_cache = None, None

    def _instances(self, truth):
        key = (truth.shape, truth.tobytes().__hash__())
        if key != self._truth_key:
            parts = {layer: ndimage.label(truth == layer, EIGHT) for layer in range(2, LAYERS + 1)}
            self._truth_key, self._truth_cache = key, (parts, bounding_box(truth))
        return self._truth_cache

    def add(self, truth: np.ndarray, observed: np.ndarray, completed: np.ndarray, coverage: float):
        """truth, completed: int label grids (H, W) (0 no layer, 1 floor, 2.. objects); observed:
        bool (H, W), the robot's seen cells; coverage: its observed share of the floor."""
        truth, completed = np.asarray(truth), np.asarray(completed)
        unseen = ~np.asarray(observed, bool)
        parts, box = self._instances(truth)
        accs = [self.all] + [b for b, lo, hi in zip(self.bins, BINS[:-1], BINS[1:]) if lo <= coverage < hi]
        in_home = unseen & (truth > 0)
        t, c = truth[in_home], completed[in_home]
        inter = np.bincount(t[t == c] - 1, minlength=LAYERS)[:LAYERS]
        union = np.bincount(t - 1, minlength=LAYERS)[:LAYERS] + \
            np.bincount(np.clip(c[c > 0] - 1, 0, LAYERS - 1), minlength=LAYERS)[:LAYERS] - inter
        region = unseen & box
        tf, cf = truth[region] == FLOOR, completed[region] == FLOOR
        free = [(tf & cf).sum(), (tf | cf).sum()]
        outside = unseen & (truth == 0)
        out = [(completed[outside] == FLOOR).sum(), outside.sum()]
        found, right = np.zeros(2), np.zeros(2)
        for layer, (lab, n) in parts.items():
            drawn = unseen & (completed == layer)
            if n:
                seen_parts = np.unique(lab[~unseen & (lab > 0)])
                hidden = np.setdiff1d(np.arange(1, n + 1), seen_parts)
                if len(hidden):
                    near_drawn = ndimage.binary_dilation(drawn, EIGHT, self.near) if drawn.any() else drawn
                    hit = np.unique(lab[near_drawn & (lab > 0)])
                    found += [np.isin(hidden, hit).sum(), len(hidden)]
            if drawn.any():
                dlab, dn = ndimage.label(drawn, EIGHT)
                near_true = ndimage.binary_dilation(lab > 0, EIGHT, self.near) if n else np.zeros_like(drawn)
                ok = np.unique(dlab[near_true & (dlab > 0)])
                right += [len(ok), dn]
        for a in accs:
            a.inter += inter
            a.union += union
            a.free += free
            a.outside += out
            a.found += found
            a.right += right
            a.states += 1

    def summary(self) -> dict:
        out = self.all.summary()
        out['bins'] = {bin_name(lo, hi): b.summary() for b, lo, hi in zip(self.bins, BINS[:-1], BINS[1:])}
        return out

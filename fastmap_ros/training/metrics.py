"""Metrics of EVAL_PROTOCOL.md (objmask50). Everything accumulates over cases; `summary()` reports.

A predicted layer is present where its probability >= 0.5."""
import numpy as np
from scipy.ndimage import distance_transform_edt

NEAR_CELLS = 20  # 1 m at 5 cm per cell


def near(mask: np.ndarray, cells: float = NEAR_CELLS) -> np.ndarray:
    """Cells within `cells` (Euclidean) of any True cell of mask; all False if mask is empty."""
    if not mask.any():
        return np.zeros_like(mask, dtype=bool)
    return distance_transform_edt(~mask) <= cells


def _prf(tp, npred, npresent):
    p = tp / npred if npred else 0.0
    r = tp / npresent if npresent else 0.0
    f = 2 * p * r / (p + r) if p + r else 0.0
    return p, r, f


class ObjMaskMetrics:
    def __init__(self, num_layers: int = 16):
        self.C = num_layers
        self.inter = np.zeros(num_layers)
        self.union = np.zeros(num_layers)
        self.inter_m = np.zeros(num_layers)
        self.union_m = np.zeros(num_layers)
        self.cat = np.zeros(3)    # tp, predicted, present over whole windows
        self.cat_m = np.zeros(3)  # same over masked cells
        self.cases = 0
        self.ssr = 0
        self.goal_near = 0
        self.goal_pred = 0
        self.gl_hits = 0
        self.gl_chance = 0.0

    def add(self, truth: np.ndarray, observed: np.ndarray, goal: int, probs: np.ndarray,
            likelihood: np.ndarray):
        """truth bool (C,H,W), observed bool (H,W), goal layer, probs (C,H,W), likelihood (H,W)."""
        pred = probs >= 0.5
        truth = truth.astype(bool)
        masked = ~observed
        self.inter += (pred & truth).sum((1, 2))
        self.union += (pred | truth).sum((1, 2))
        self.inter_m += (pred & truth & masked).sum((1, 2))
        self.union_m += ((pred | truth) & masked).sum((1, 2))
        for acc, region in ((self.cat, None), (self.cat_m, masked)):
            p, t = (pred[1:], truth[1:]) if region is None else (pred[1:] & region, truth[1:] & region)
            has_p, has_t = p.any((1, 2)), t.any((1, 2))
            acc += [(has_p & has_t).sum(), has_p.sum(), has_t.sum()]
        self.cases += 1
        pred_c = pred[goal] & masked
        truth_c = truth[goal]
        self.ssr += bool((pred_c & truth_c).any())
        close = near(truth_c)
        self.goal_pred += int(pred_c.sum())
        self.goal_near += int((pred_c & close).sum())
        if masked.any():
            score = np.where(masked, likelihood, -np.inf)
            best = np.unravel_index(int(np.argmax(score)), score.shape)
            self.gl_hits += bool(close[best])
            self.gl_chance += float(close[masked].mean())

    def summary(self) -> dict:
        def miou(i, u):
            keep = u > 0
            return float((i[keep] / u[keep]).mean()) if keep.any() else 0.0
        p, r, f = _prf(*self.cat)
        pm, rm, fm = _prf(*self.cat_m)
        n = max(1, self.cases)
        return {
            'cases': self.cases,
            'mIoU': 100 * miou(self.inter, self.union),
            'mIoU_masked': 100 * miou(self.inter_m, self.union_m),
            'precision': 100 * p, 'recall': 100 * r, 'F1': 100 * f,
            'masked_precision': 100 * pm, 'masked_recall': 100 * rm, 'masked_F1': 100 * fm,
            'sSR': 100 * self.ssr / n,
            'goal_precision_1m': 100 * self.goal_near / self.goal_pred if self.goal_pred else 0.0,
            'GL@1m': 100 * self.gl_hits / n,
            'GL@1m_chance': 100 * self.gl_chance / n,
            'masked_iou_per_layer': [100 * float(i / u) if u else None
                                     for i, u in zip(self.inter_m, self.union_m)],
        }

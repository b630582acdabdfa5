"""scripts/calibrate_offsets.py: its grid statistics score offsets exactly as the metrics do."""
import importlib.util
import os

import numpy as np

from fastmap_ros.training.metrics import ObjMaskMetrics

_path = os.path.join(os.path.dirname(__file__), '..', 'scripts', 'calibrate_offsets.py')
_spec = importlib.util.spec_from_file_location('calibrate_offsets', _path)
calibrate = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(calibrate)


def _cases(n=4, seed=0):
    rng = np.random.default_rng(seed)
    for k in range(n):
        truth = rng.random((16, 40, 40)) > 0.85
        observed = np.zeros((40, 40), bool)
        observed[:, : 10 + 5 * k] = True
        logits = rng.normal(0, 3, (16, 40, 40)).astype(np.float32)
        yield truth, observed, [3, 5, 3, 9][k], logits


def test_grid_scores_equal_the_metrics_of_the_offset_logits():
    stats = calibrate.OffsetStats()
    cases = list(_cases())
    for truth, observed, goal, logits in cases:
        stats.add(logits, truth, observed, goal)
    rng = np.random.default_rng(1)
    other = rng.integers(0, len(calibrate.GRID), 16)
    goal_idx = rng.integers(0, len(calibrate.GRID), 16)
    miou, ssr, precision = stats.scores(other, goal_idx)
    metrics = ObjMaskMetrics()
    for truth, observed, goal, logits in cases:
        offsets = calibrate.GRID[other].copy()
        offsets[goal] = calibrate.GRID[goal_idx[goal]]
        probs = 1 / (1 + np.exp(-(logits + offsets[:, None, None])))
        metrics.add(truth, observed, goal, probs, probs[goal])
    ref = metrics.summary()
    assert np.isclose(miou, ref['mIoU_masked']) and np.isclose(ssr, ref['sSR'])
    assert np.isclose(precision, ref['goal_precision_1m'])


def test_best_with_no_weight_on_ssr_maximises_mIoU_masked():
    stats = calibrate.OffsetStats()
    for truth, observed, goal, logits in _cases(seed=2):
        stats.add(logits, truth, observed, goal)
    other, goal = stats.best(0.0)
    best = stats.scores(other, goal)[0]
    rng = np.random.default_rng(3)
    for _ in range(50):  # no random choice of offsets does better
        o, g = (rng.integers(0, len(calibrate.GRID), 16) for _ in range(2))
        assert stats.scores(o, g)[0] <= best + 1e-9
    # more weight on sSR never lowers the sSR of the pick
    ssr = [stats.scores(*stats.best(lam))[1] for lam in (0.0, 0.1, 1.0)]
    assert ssr == sorted(ssr)

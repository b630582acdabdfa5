import numpy as np
import pytest

from fastmap_ros.training.baselines import nearest_observed_fill, observed_only
from fastmap_ros.training.metrics import ObjMaskMetrics, near


def _case():
    truth = np.zeros((16, 8, 8), bool)
    truth[0, :, :4] = True      # floor on the left half
    truth[2, 6:, 6:] = True     # a couch, 4 cells, bottom right
    observed = np.ones((8, 8), bool)
    observed[4:, 4:] = False    # bottom-right quarter masked (16 cells)
    return truth, observed


def test_perfect_prediction():
    truth, observed = _case()
    m = ObjMaskMetrics()
    likelihood = truth[2].astype(float)
    m.add(truth, observed, 2, truth.astype(float), likelihood)
    s = m.summary()
    assert s['mIoU'] == pytest.approx(100)
    assert s['mIoU_masked'] == pytest.approx(100)  # only the couch has a masked union
    assert s['F1'] == pytest.approx(100) and s['sSR'] == 100 and s['GL@1m'] == 100
    assert s['goal_precision_1m'] == pytest.approx(100)


def test_known_partial_answers():
    truth, observed = _case()
    pred = truth.astype(float)
    pred[2] = 0
    pred[2, 4, 4] = 1.0     # one couch cell predicted at a wrong masked cell (2 cells from the couch)
    pred[5, 0, 0] = 0.7     # a toilet predicted where there is none (observed cell)
    likelihood = np.zeros((8, 8))
    m = ObjMaskMetrics()
    m.add(truth, observed, 2, pred, likelihood)
    s = m.summary()
    # layers with a union: floor (IoU 1), couch (0/5), toilet (0/1)
    assert s['mIoU'] == pytest.approx(100 / 3)
    # masked: couch union 5 cells, intersection 0 -> only layer 2 counts
    assert s['mIoU_masked'] == pytest.approx(0)
    # categories: truth {couch}; predicted {couch, toilet}: tp 1, pred 2, present 1
    assert s['precision'] == pytest.approx(50) and s['recall'] == pytest.approx(100)
    assert s['F1'] == pytest.approx(2 * 0.5 * 1 / 1.5 * 100)
    assert s['sSR'] == 0
    assert s['goal_precision_1m'] == pytest.approx(100)  # within 20 cells of the couch
    # likelihood all zero -> argmax picks the first masked cell (4, 4), within 1 m of the couch
    assert s['GL@1m'] == 100 and s['GL@1m_chance'] == pytest.approx(100)


def test_near_distance():
    m = np.zeros((50, 50), bool)
    m[0, 0] = True
    n = near(m, 20)
    assert n[0, 20] and n[12, 16] and not n[0, 21] and not n[15, 15]
    assert not near(np.zeros((5, 5), bool)).any()


def test_baselines():
    truth, observed = _case()
    layers = (truth & observed).astype(np.uint8)
    p, g = observed_only(layers, observed, 2)
    assert not p[:, ~observed].any() and not g.any()
    p, g = nearest_observed_fill(layers, observed, 2)
    assert np.array_equal(p[:, observed], layers[:, observed])
    assert p[0, 7, 4] == 1  # nearest observed cell is (7, 3), floor
    assert p[0, 5, 6] == 0  # nearest observed cell is (3, 6), not floor

"""The shipped model is any good: rooms built here by hand, half observed, are completed closer to
the truth than observed-only (which knows nothing of the masked half), by margins a broken model
(model_fixtures' randomly initialised one) does not reach; and on objmask50 cases of generated homes
it gives what only a model can, which nearest-observed fill (computed here) and the shipped file with
its transformer re-initialised at random do not: a goal likelihood that points at the hidden goal
(GL@1m against chance) and predicted goal cells on it (sSR, goal precision), with either decoder."""
import numpy as np
import pytest
import torch

from fastmap_ros.model.layers import LAYER_NAMES
from fastmap_ros.runtime.inference import FastMap
from fastmap_ros.training.baselines import nearest_observed_fill
from fastmap_ros.training.data import objmask50_cases
from fastmap_ros.training.evaluate import evaluate, model_predictor
from fastmap_ros.worlds.homes import synthetic_home
from model_fixtures import make_tiny_model

L = {name: i for i, name in enumerate(LAYER_NAMES)}
# masked-cell IoU the completion must reach (observed-only: 0); measured 2026-12-16 with the shipped
# residual-decoder model: floor 0.45 / 0.47, couch 0.15, bed 0.14 (the earlier context-decoder model:
# floor 0.77 / 0.77, couch 0.47, bed 0.55); a random model: 0.00 everywhere
MIN_FLOOR_IOU, MIN_OBJECT_IOU = 0.35, 0.1


def room(obj: str):
    """-> (layers (16, 224, 224) truth, observed (224, 224)) of one room at 5 cm: floor with one
    object standing on it, the object cut in two by the edge of what was observed."""
    layers = np.zeros((16, 224, 224), np.float32)
    observed = np.zeros((224, 224), bool)
    if obj == 'couch':  # 2.0 x 0.9 m couch, the left half of the window observed
        layers[L['floor'], 30:190, 20:200] = 1
        layers[L['couch'], 100:118, 90:130] = 1
        observed[:, :112] = True
    else:  # a 2.0 x 1.5 m bed, the top rows observed
        layers[L['floor'], 20:200, 30:190] = 1
        layers[L['bed'], 60:100, 80:110] = 1
        observed[:80] = True
    return layers, observed


def masked_iou(model, obj):
    """-> (floor IoU, object IoU) on the masked cells of one unconditional completion."""
    layers, observed = room(obj)
    probs, _ = model.complete_windows((layers * observed)[None], observed[None], [-1])
    hidden = ~observed

    def iou(k):
        pred, true = probs[0, k][hidden] > 0.5, layers[k][hidden] > 0.5
        return (pred & true).sum() / (pred | true).sum()
    return iou(L['floor']), iou(L[obj])


@pytest.mark.parametrize('obj', ['couch', 'bed'])
def test_shipped_model_completes_a_half_observed_room(model, obj):
    floor, thing = masked_iou(model, obj)
    print(f'{obj}: masked floor IoU {floor:.2f}, {obj} IoU {thing:.2f}')
    assert floor >= MIN_FLOOR_IOU and thing >= MIN_OBJECT_IOU


def test_a_random_model_fails_the_margins(tmp_path):
    broken = FastMap(make_tiny_model(tmp_path / 'random.safetensors'), threads=1)
    for obj in ('couch', 'bed'):
        floor, thing = masked_iou(broken, obj)
        assert floor < MIN_FLOOR_IOU and thing < MIN_OBJECT_IOU, (obj, floor, thing)


# objmask50 on 32 cases of 6 generated homes (seed 0), measured when written with the shipped model
# (the goal likelihood: its per-window marginal; 2026-12-18 the default path, goal blobs of at most
# 8 m^2 where the prior allows, gave sSR 40.6, goal precision 84.3 with the context decoder, and the
# prior's GL@1m 15.6, below chance):
# context decoder GL@1m 62 (chance 21), sSR 44, goal precision 1 m 88, mIoU_masked 27; patch decoder
# the same GL@1m and sSR, precision 75, mIoU_masked 9; nearest fill GL@1m 6, sSR 0, mIoU_masked 29;
# the shipped file with a random transformer GL@1m 16 (below chance), sSR 16 / 38, precision 62 / 43
MIN_GL_LIFT = 2.0  # GL@1m over its chance
MIN_SSR, MIN_GOAL_PRECISION = 30.0, 50.0
NEAREST_IOU_SLACK = 5.0  # the model's masked IoU stays near nearest fill's (it is below it on Gibson too)


def model_only_checks(r: dict) -> dict:
    """What only a model of the goal provides, each with its margin."""
    return {'goal likelihood lift': r['GL@1m'] >= MIN_GL_LIFT * r['GL@1m_chance'],
            'sSR': r['sSR'] >= MIN_SSR, 'goal precision 1 m': r['goal_precision_1m'] >= MIN_GOAL_PRECISION}


@pytest.fixture(scope='module')
def cases():
    floors = {f'home{s}': synthetic_home(s, 448, 448)[0] for s in range(6)}
    return objmask50_cases(floors, 32, seed=0)


def _row(name, r):
    print(f'{name}: GL@1m {r["GL@1m"]:.1f} (chance {r["GL@1m_chance"]:.1f}), sSR {r["sSR"]:.1f}, '
          f'goal precision {r["goal_precision_1m"]:.1f}, mIoU_masked {r["mIoU_masked"]:.1f}')
    return r


@pytest.fixture(scope='module')
def nearest(cases):
    return _row('nearest fill', evaluate(nearest_observed_fill, cases))


@pytest.mark.parametrize('use_context', [True, False], ids=['context-decoder', 'patch-decoder'])
def test_shipped_model_gives_what_only_a_model_can(model, cases, nearest, use_context):
    before = model.use_context
    model.use_context = use_context
    try:
        r = _row(f'shipped, use_context={use_context}', evaluate(model_predictor(model, True), cases))
        # the lift is the transformer's own likelihood's: the default path puts the house-scale prior
        # in unseen cells, which is measured on a robot's maps (docs/EVALUATION.md), not in a window
        marginal = _row('  its per-window marginal', evaluate(model_predictor(model, True, 'marginal'), cases))
    finally:
        model.use_context = before
    r = dict(r, **{k: marginal[k] for k in ('GL@1m', 'GL@1m_chance')})
    assert model_only_checks(r) == dict.fromkeys(model_only_checks(r), True), r
    assert not any(model_only_checks(nearest).values()), nearest  # none of it from copying labels
    if use_context:  # the context decoder starts from nearest fill: it must not lose much of it
        assert r['mIoU_masked'] >= nearest['mIoU_masked'] - NEAREST_IOU_SLACK


@pytest.mark.parametrize('use_context', [True, False], ids=['context-decoder', 'patch-decoder'])
def test_the_shipped_file_with_a_random_transformer_fails(cases, use_context):
    """The control: the same tokenizer and decoders, the transformer re-initialised; what passes
    above must come from the trained transformer."""
    broken = FastMap(threads=1, use_context=use_context)
    torch.manual_seed(0)
    for m in broken.transformer.modules():
        if m is not broken.transformer and hasattr(m, 'reset_parameters'):
            m.reset_parameters()
    r = _row(f'random transformer, use_context={use_context}',
             evaluate(model_predictor(broken, True, 'marginal'), cases))
    assert not model_only_checks(r)['goal likelihood lift'], r  # and so it fails the checks above
    # on the default path (the house-scale prior's likelihood) too: the goal cells it draws fail sSR
    # (context decoder: 15.6 when written) or goal precision (patch decoder: 42.7), which the shipped
    # transformer passes there (40.6 and 84.3 / 66.3)
    d = _row(f'random transformer, use_context={use_context}, default path',
             evaluate(model_predictor(broken, True), cases))
    checks = model_only_checks(d)
    assert not (checks['sSR'] and checks['goal precision 1 m']), d

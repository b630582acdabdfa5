"""The shipped model is any good: rooms built here by hand, half observed, are completed closer to
the truth than observed-only (which knows nothing of the masked half), by margins a broken model
(model_fixtures' randomly initialised one) does not reach."""
import numpy as np
import pytest

from fastmap_ros.model.layers import LAYER_NAMES
from fastmap_ros.runtime.inference import FastMap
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

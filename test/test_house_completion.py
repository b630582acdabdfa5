"""The house-scale completion on the default path: a generated home larger than one window, explored
by a robot, completed through MapCompleter with the shipped model and scored against the truth on
the cells the robot has not seen (training/robot_metrics.py), with nearest fill as the control and
the same path with the house network replaced by a constant as the broken one."""
import numpy as np
import pytest

from fastmap_ros.completion.completer import MapCompleter
from fastmap_ros.model.layers import RESOLUTION_M
from fastmap_ros.runtime.house_map import fuse, starting_point, through
from fastmap_ros.training.house_train import nearest_labels
from fastmap_ros.training.robot_metrics import RobotStateMetrics
from fastmap_ros.worlds.homes import explore_home, synthetic_home
from fastmap_ros.worlds.robot import World
from msg_adapters import GridInfo


def states(count=3):
    """(truth labels, partial labels, observed, coverage) of robots half way through exploring
    generated homes of 448 x 448 cells (four windows and more)."""
    out = []
    for seed in range(count):
        layers, rooms = synthetic_home(40 + seed, 448, 448)
        world = World(f'home{seed}', layers)
        masks, _ = explore_home(layers, rooms, seed=seed, steps=2, coverage=0.5)
        observed = masks[-1]
        out.append((world.labels, np.where(observed, world.labels, -1).astype(np.int8), observed,
                    float(observed[world.navigable].mean())))
    return out


def scores(complete, cases) -> dict:
    m = RobotStateMetrics()
    for truth, partial, observed, cover in cases:
        m.add(truth, observed, complete(partial), cover)
    return m.summary()


@pytest.fixture(scope='module')
def cases():
    return states()


def completer_run(completer):
    def run(labels):
        info = GridInfo(labels.shape[1], labels.shape[0], RESOLUTION_M, (0, 0, 0, 0, 0, 0, 1), 'map', (0, 0))
        return completer.complete_labels(labels, info).labels
    return run


def test_the_shipped_model_has_a_calibrated_house_completion(model):
    assert model.house is not None, 'the shipped model has no house completion'
    completer = MapCompleter(model, reuse_windows=False)
    assert completer.house_in_use
    assert len(completer.house_map.keep) == 16 and len(completer.house_map.add) == 16
    assert completer.house_map.keep[0] > 0.0, 'floor is never vetoed: the thresholds were not fitted'


def test_the_default_path_completes_unseen_rooms_where_nearest_fill_cannot(model, cases):
    """On the unseen cells of generated homes the default completion finds far more of the unseen
    floor (free-space IoU) than nearest fill, and keeps the unseen mIoU near it; with the house
    network replaced by a constant, or by a spatially shuffled copy of its own output, it does not."""
    default = scores(completer_run(MapCompleter(model, reuse_windows=False)), cases)
    nearest = scores(nearest_labels, cases)
    assert default['free_IoU'] >= nearest['free_IoU'] + 8.0, (default, nearest)
    assert default['mIoU'] >= 0.9 * nearest['mIoU']
    rng = np.random.default_rng(0)
    controls = {'constant': lambda p: np.full_like(p, 0.5),
                'shuffled': lambda p: p[:, rng.permutation(p.shape[1])][:, :, rng.permutation(p.shape[2])]}
    for name, broken_output in controls.items():
        broken = MapCompleter(model, reuse_windows=False)
        own = broken.house_map.layer_probabilities
        broken.house_map.layer_probabilities = lambda labels, res, own=own, f=broken_output: f(own(labels, res))
        control = scores(completer_run(broken), cases)
        print(name, {k: (default[k], control[k], nearest[k]) for k in ('mIoU', 'free_IoU', 'floor_outside')})
        assert control['free_IoU'] < default['free_IoU'] - 5.0 or control['mIoU'] < 0.9 * nearest['mIoU'], name


def test_fuse_keeps_vetoes_and_adds_by_the_house_probability():
    start = np.zeros((2, 1, 4), np.float32)
    start[0] = 1.0  # the start draws layer 0 everywhere, layer 1 nowhere
    house = np.array([[[0.1, 0.3, 0.6, 0.9]], [[0.1, 0.3, 0.6, 0.9]]], np.float32)
    observed = np.array([[True, False, False, False]])
    out = fuse(start, house, observed, keep=[0.2, 0.0], add=[0.5, 0.5])
    assert (out[0] >= 0.5).tolist() == [[True, True, True, True]]  # cell 0 is observed; 0.3 >= keep 0.2
    assert (out[1] >= 0.5).tolist() == [[False, False, True, True]]  # added where the house says 0.5+
    vetoed = fuse(start, house, observed, keep=[0.7, 0.0], add=[0.5, 0.5])
    assert (vetoed[0] >= 0.5).tolist() == [[True, False, False, True]]
    assert np.allclose(through(np.array([[[0.3]]]), [0.3]), 0.5)


def test_the_start_is_nearest_fill_with_the_goal_layers_from_the_windows():
    labels = np.full((1, 6), -1, np.int8)
    labels[0, 0] = 3  # layer 2 seen at the left end
    observed = labels >= 0
    window = np.zeros((16, 1, 6), np.float32)
    window[5] = 0.9  # the windows draw layer 5 (a goal) everywhere
    start = starting_point(window, labels, observed, goals=(5,))
    assert (start[2] == 1.0).all() and (start[5] == 0.9).all() and start[4].max() == 0.0


def test_nearest_shares_copy_the_nearest_observed_cell():
    """The fusion head's nearest fill at 20 cm: each cell takes the layer shares of the nearest cell
    with anything observed, as shares of what was observed there."""
    from fastmap_ros.model.goal_prior import nearest_shares, prior_features
    labels = np.full((4, 16), -1, np.int8)  # 1 x 4 prior cells
    labels[:2, :4] = 3  # half of prior cell 0 seen, all of it layer 2
    labels[:, 12:] = 1  # prior cell 3 all floor
    x = prior_features(labels)
    near = nearest_shares(x)
    assert near.shape == (16, 1, 4)
    assert near[2, 0].tolist() == [1.0, 1.0, 0.0, 0.0] and near[0, 0].tolist() == [0.0, 0.0, 1.0, 1.0]
    assert not nearest_shares(np.zeros_like(x)).any()


def test_a_new_fusion_head_leaves_the_house_logits_as_they_are(model):
    """A fusion head (model/goal_prior.py) on the shipped house completion starts at zero: the same
    logits from the longer input (features_for adds nearest fill's shares); then it moves them."""
    import torch
    from fastmap_ros.model.goal_prior import features_for
    from fastmap_ros.model.house_completion import build_house_completion, house_completion_config
    fused = build_house_completion(house_completion_config(fusion_width=8).to_dict())
    missing, unexpected = fused.load_state_dict(model.house.state_dict(), strict=False)
    assert not unexpected and all(k.startswith('fusion.') for k in missing) and missing
    fused.eval()
    labels = cases_labels()
    x = features_for(fused, labels)
    assert x.shape[0] == fused.input_channels == features_for(model.house, labels).shape[0] + 16
    with torch.no_grad():
        a = model.house(torch.from_numpy(features_for(model.house, labels)[None]))
        b = fused(torch.from_numpy(x[None]))
        assert torch.equal(a, b)
        fused.fusion[-1].bias.fill_(1.0)
        assert torch.allclose(fused(torch.from_numpy(x[None])), a + 1.0)


def cases_labels():
    layers, rooms = synthetic_home(7, 160, 200)
    masks, _ = explore_home(layers, rooms, seed=7, steps=2, coverage=0.5)
    return np.where(masks[0], World('h', layers).labels, -1).astype(np.int8)

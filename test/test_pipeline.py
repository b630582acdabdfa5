"""MapCompleter (ROS-free): geometry, observed cells, value ranges, goals, messages in and out."""
import math

import numpy as np
import pytest

from fastmap_ros.completion.goals import GoalError
from fastmap_ros.completion.completer import MapCompleter, smooth
from fastmap_ros.completion.topics import layer_topic_name, layer_topics, layers_description
from fastmap_ros.worlds.synthetic_maps import (exploration, explore_sequence, partial_labels,
                                               partial_layer_percent, synthetic_house)
from msg_adapters import (DataLengthError, GeometryError, grid_info, grid_values, GridInfo,
                          LabelRangeError, layers_to_labels, LayerMismatchError, percent_to_probs)

ROTATED = (1.5, -2.0, 0.0, 0.0, 0.0, math.sin(0.2), math.cos(0.2))


@pytest.fixture(scope='module')
def completer(model):
    return MapCompleter(model)


def partial_map(seed, height, width, resolution=0.05, step=2):
    layers, labels, masks = explore_sequence(seed, height, width, resolution, steps=4)
    observed = masks[step]
    return layers, labels, observed, partial_labels(labels, observed)


def check_result(result, info, labels_in):
    assert result.info is info
    assert result.labels.shape == info.shape and result.labels.dtype == np.int8
    assert result.goal_percent.shape == info.shape and result.goal_percent.dtype == np.int8
    assert 0 <= result.goal_percent.min() and result.goal_percent.max() <= 100
    observed = labels_in != -1
    np.testing.assert_array_equal(result.labels[observed], labels_in[observed])
    assert result.labels.min() >= 0 and result.labels.max() <= 16  # completed: nothing unknown


@pytest.mark.parametrize('height, width, resolution', [
    (224, 224, 0.05),   # one window
    (317, 451, 0.07),   # odd size, coarser than the model: resampled up
    (37, 53, 0.05),     # smaller than one window
    (200, 150, 0.1),    # coarse
    (301, 233, 0.03),   # finer than the model: resampled down
])
def test_geometry_and_observed_cells_round_trip(completer, height, width, resolution):
    _, _, observed, labels_in = partial_map(1, height, width, resolution)
    info = GridInfo(width, height, resolution, ROTATED, 'map', (12, 345))
    result = completer.complete_labels(labels_in, info, goals=[1])
    check_result(result, info, labels_in)
    assert result.layer_percent is None
    assert set(result.timings) >= {'adapters_ms', 'model_ms', 'total_ms'}


def test_large_map(completer):
    _, _, observed, labels_in = partial_map(2, 520, 700)
    info = GridInfo(700, 520, 0.05)
    result = completer.complete_labels(labels_in, info, goals=[4, 5])
    check_result(result, info, labels_in)
    assert (~observed).any()


def test_goal_change_changes_likelihood(completer):
    _, _, observed, labels_in = partial_map(0, 224, 224)
    info = GridInfo(224, 224, 0.05)
    chair = completer.complete_labels(labels_in, info, goals=[1])
    bed = completer.complete_labels(labels_in, info, goals=[4])
    # the model's part: observed cells carry what was seen for either goal, so compare the others
    assert (~observed).any() and not np.array_equal(chair.goal_percent[~observed], bed.goal_percent[~observed])
    # observed cells: the likelihood is what was seen (100 on a seen chair, 0 elsewhere)
    np.testing.assert_array_equal(chair.goal_percent[observed],
                                  np.where(labels_in[observed] == 2, 100, 0))
    np.testing.assert_array_equal(bed.goal_percent[observed],
                                  np.where(labels_in[observed] == 5, 100, 0))


def test_no_goal_gives_zero_likelihood(completer):
    _, _, _, labels_in = partial_map(0, 224, 224)
    result = completer.complete_labels(labels_in, GridInfo(224, 224, 0.05), goals=[])
    assert result.goals == ()
    assert not result.goal_percent.any()


def test_same_input_same_output(model):
    """The node and the bag tool must agree: completion is deterministic. Two completers without
    window reuse, so that the second result is computed again, not the first one's windows reused;
    then one with reuse, whose second call is a cache hit giving the same."""
    _, _, _, labels_in = partial_map(3, 260, 230)
    info = GridInfo(230, 260, 0.05)
    a = MapCompleter(model, reuse_windows=False).complete_labels(labels_in, info, goals=[2])
    b = MapCompleter(model, reuse_windows=False).complete_labels(labels_in.copy(), info, goals=[2])
    np.testing.assert_array_equal(a.labels, b.labels)
    np.testing.assert_array_equal(a.goal_percent, b.goal_percent)
    reusing = MapCompleter(model, reuse_windows=True)
    c = reusing.complete_labels(labels_in, info, goals=[2])
    assert reusing.window_cache.computed > 0 and reusing.window_cache.reused == 0
    d = reusing.complete_labels(labels_in.copy(), info, goals=[2])
    assert reusing.window_cache.computed == 0 and reusing.window_cache.reused > 0
    np.testing.assert_array_equal(c.labels, d.labels)
    np.testing.assert_array_equal(c.goal_percent, d.goal_percent)


def test_layer_input_keeps_observed_percent(model):
    completer = MapCompleter(model, publish_layers=True)
    layers, _, observed, _ = partial_map(4, 240, 250)
    percent = partial_layer_percent(layers, observed)
    percent[2, observed & (layers[0] == 1)] = 37  # a soft observation
    probs, known = percent_to_probs(percent)
    info = GridInfo(250, 240, 0.05)
    result = completer.complete_layer_probs(probs, known.all(0), info, goals=[3])
    assert result.layer_percent.shape == (16, 240, 250) and result.layer_percent.dtype == np.int8
    assert result.layer_percent.min() >= 0 and result.layer_percent.max() <= 100
    np.testing.assert_array_equal(result.layer_percent[:, observed], percent[:, observed])
    expected = layers_to_labels(probs)  # observed cells: the labels of what was seen
    np.testing.assert_array_equal(result.labels[observed], expected[observed])
    assert 0 <= result.goal_percent.min() and result.goal_percent.max() <= 100
    grids = result.grids(model.layer_names)
    assert set(grids) == {'completed_map', 'goal_likelihood',
                          *(f'completed_map/{layer_topic_name(n)}' for n in model.layer_names)}


def test_smoothing_only_touches_unobserved_likelihood(model):
    _, _, observed, labels_in = partial_map(0, 224, 224)
    info = GridInfo(224, 224, 0.05)
    sharp = MapCompleter(model).complete_labels(labels_in, info, goals=[1])
    soft = MapCompleter(model, smoothing=4.0).complete_labels(labels_in, info, goals=[1])
    np.testing.assert_array_equal(soft.goal_percent[observed], sharp.goal_percent[observed])
    assert not np.array_equal(soft.goal_percent[~observed], sharp.goal_percent[~observed])
    np.testing.assert_array_equal(soft.labels, sharp.labels)


def test_smooth():
    rng = np.random.default_rng(0)
    x = rng.random((40, 30)).astype(np.float32)
    np.testing.assert_array_equal(smooth(x, 0), x)
    np.testing.assert_allclose(smooth(np.full((9, 7), 0.3, np.float32), 2.5), 0.3, rtol=1e-5)
    spike = np.zeros((41, 41), np.float32)
    spike[20, 20] = 1
    s = smooth(spike, 3.0)
    assert abs(s.sum() - 1) < 1e-4 and s[20, 20] == s.max() and s[20, 20] < 0.1
    np.testing.assert_allclose(s, s.T, atol=1e-7)
    assert smooth(x, 20.0).std() < x.std()  # sigma wider than the array still works


def test_messages_in_and_out(completer, bag_path, read_bag, make_bags):
    """A recorded (rosbags) message gives what its arrays give, and outputs carry its geometry."""
    ts = make_bags.TS
    raw = [r for r in read_bag(bag_path('large_odd.mcap')) if r[0] == '/fastmap/semantic_map'][0]
    msg = ts.deserialize_cdr(raw[3], raw[1])
    info = grid_info(msg)
    labels_in = grid_values(msg, info).copy()
    from_msg = completer.complete_label_msg(msg, goals=[1])
    from_arrays = completer.complete_labels(labels_in, info, goals=[1])
    np.testing.assert_array_equal(from_msg.labels, from_arrays.labels)
    np.testing.assert_array_equal(from_msg.goal_percent, from_arrays.goal_percent)
    check_result(from_msg, from_msg.info, labels_in)
    out = from_msg.messages(make_bags.empty_grid, completer.layer_names)
    assert set(out) == {'completed_map', 'goal_likelihood'}
    for topic, grid in out.items():
        assert grid_info(grid) == info  # geometry, frame and stamp of the input
        ts.serialize_cdr(grid, 'nav_msgs/msg/OccupancyGrid')
    np.testing.assert_array_equal(grid_values(out['completed_map']), from_msg.labels)


def test_layer_messages(model, bag_path, read_bag, make_bags):
    completer = MapCompleter(model, publish_layers=True)
    rows = read_bag(bag_path('explore_layers.mcap'))
    stamp = max(r[2] for r in rows)
    by_topic = {r[0]: make_bags.TS.deserialize_cdr(r[3], r[1]) for r in rows if r[2] == stamp}
    msgs = [by_topic[t] for t in layer_topics('/fastmap/semantic_map', model.layer_names)]
    result = completer.complete_layer_msgs(msgs, goals=[3])
    assert result.info == grid_info(msgs[0])
    for layer, msg in enumerate(msgs):
        seen = grid_values(msg)
        known = seen >= 0
        np.testing.assert_array_equal(result.layer_percent[layer][known], seen[known])
    with pytest.raises(LayerMismatchError):
        completer.complete_layer_msgs(msgs[:-1])


def test_bad_inputs_raise_map_format_errors(completer):
    info = GridInfo(20, 10, 0.05)
    with pytest.raises(DataLengthError):
        completer.complete_labels(np.zeros((10, 21), np.int8), info)
    with pytest.raises(LabelRangeError):
        completer.complete_labels(np.full((10, 20), 17, np.int8), info)
    with pytest.raises(LabelRangeError):
        completer.complete_labels(np.full((10, 20), -2, np.int8), info)
    with pytest.raises(LayerMismatchError):
        completer.complete_layer_probs(np.zeros((15, 10, 20), np.float32),
                                       np.ones((10, 20), bool), info)
    with pytest.raises(LayerMismatchError):
        completer.complete_layer_probs(np.full((16, 10, 20), np.nan, np.float32),
                                       np.ones((10, 20), bool), info)
    small = MapCompleter(completer.model, max_cells=199)
    with pytest.raises(GeometryError, match='max_cells'):
        small.complete_labels(np.zeros((10, 20), np.int8), info)
    for goals in ([0], [16], [-1]):
        with pytest.raises(GoalError):
            completer.complete_labels(np.zeros((10, 20), np.int8), info, goals)


@pytest.mark.parametrize('kwargs', [{'overlap': 0.8}, {'overlap': -0.1}, {'smoothing': 21},
                                    {'smoothing': -1}, {'max_cells': 0},
                                    {'threshold': 1.5}])
def test_settings_are_validated(model, kwargs):
    with pytest.raises(ValueError):
        MapCompleter(model, **kwargs)


def test_overlap_setting_is_used(model):
    _, _, _, labels_in = partial_map(1, 300, 400)
    info = GridInfo(400, 300, 0.05)
    # the per-window marginal is what the windows make (the goal prior sees the whole map at once)
    a = MapCompleter(model, overlap=0.0, likelihood='marginal').complete_labels(labels_in, info, goals=[1])
    b = MapCompleter(model, overlap=0.75, likelihood='marginal').complete_labels(labels_in, info, goals=[1])
    check_result(a, info, labels_in)
    check_result(b, info, labels_in)
    assert not np.array_equal(a.goal_percent, b.goal_percent)


def test_topic_names_and_description():
    assert layer_topic_name('potted plant') == 'potted_plant'
    assert layer_topic_name('dining-table') == 'dining_table'
    assert layer_topics('/fastmap/semantic_map/', ['floor', 'tv']) == [
        '/fastmap/semantic_map/floor', '/fastmap/semantic_map/tv']
    d = layers_description(['floor', 'chair'])
    assert d == {'layers': ['floor', 'chair'], 'labels': {'floor': 1, 'chair': 2},
                 'unknown': -1, 'empty': 0}


def test_synthetic_maps_are_deterministic_and_grow():
    a_layers, a_rooms = synthetic_house(7, 224, 224)
    b_layers, _ = synthetic_house(7, 224, 224)
    c_layers, _ = synthetic_house(8, 224, 224)
    np.testing.assert_array_equal(a_layers, b_layers)
    assert not np.array_equal(a_layers, c_layers)
    assert a_layers.shape == (16, 224, 224) and set(np.unique(a_layers)) <= {0, 1}
    assert a_layers[0].mean() > 0.3 and a_layers[1:].any()  # floor and some objects
    assert len(a_rooms) >= 2
    masks = exploration(a_rooms, 224, 224, steps=5, seed=7)
    assert len(masks) == 5
    for before, after in zip(masks[:-1], masks[1:]):
        assert (after >= before).all() and after.sum() > before.sum()
    for h, w, r in [(1, 1, 0.05), (9, 300, 0.05), (451, 317, 0.07)]:
        layers, labels, masks = explore_sequence(3, h, w, r, steps=3)
        assert layers.shape == (16, h, w) and labels.shape == (h, w) and masks[0].shape == (h, w)


def test_layer_sets_complete_by_stamp_and_give_up_stale_ones():
    from types import SimpleNamespace
    from fastmap_ros.completion.layer_sets import LayerSets

    def grid(sec, index):
        return SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=0)),
                               index=index)
    sets = LayerSets(3, max_partial=2)
    assert sets.add(0, grid(1, 0)) is None and sets.add(1, grid(1, 1)) is None
    assert sets.add(0, grid(2, 0)) is None and sets.dropped == []
    done = sets.add(2, grid(2, 2)) or sets.add(1, grid(2, 1))
    assert [m.index for m in done] == [0, 1, 2] and done[0].header.stamp.sec == 2
    assert sets.dropped == [((1, 0), 2)] and sets.incomplete == 1  # stamp 1 can never be used now
    for sec in (3, 4, 5):  # more than max_partial waiting: the oldest goes
        sets.add(0, grid(sec, 0))
    assert sets.dropped == [((3, 0), 1)] and sorted(sets.partial) == [(4, 0), (5, 0)]
    sets.finish()
    assert sets.incomplete == 4 and not sets.partial

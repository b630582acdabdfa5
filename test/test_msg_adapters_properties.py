"""Property tests: valid maps round-trip exactly, invalid ones raise only MapFormatError."""

import array
import math

import numpy as np
import pytest
from hypothesis import event, given, HealthCheck, settings, strategies as st
from hypothesis.extra.numpy import arrays
from nav_msgs.msg import OccupancyGrid
from test_msg_adapters import rosbags_grid

from msg_adapters import (
    fill_grid, grid_info, grid_values, GridInfo, labels_to_layers, layers_to_labels,
    MapFormatError, percent_to_probs, probs_to_percent, stack_layer_grids)

MODEST = settings(max_examples=100, deadline=None,
                  suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
FLAVOURS = st.sampled_from([OccupancyGrid, rosbags_grid])
SIDES = st.integers(1, 64)
FINITE = st.floats(-1e6, 1e6, allow_nan=False)
GRID_INFOS = st.builds(
    GridInfo, width=SIDES, height=SIDES, resolution=st.floats(1e-3, 10.0),
    origin=st.tuples(*[FINITE] * 7), frame_id=st.sampled_from(['', 'map', 'odom']),
    stamp=st.tuples(st.integers(0, 2**31 - 1), st.integers(0, 999_999_999)))


@st.composite
def label_grids(draw):
    info = draw(GRID_INFOS)
    return info, draw(arrays(np.int8, info.shape, elements=st.integers(-1, 16)))


@MODEST
@given(label_grids(), FLAVOURS)
def test_labels_round_trip_through_message(grid, new_grid):
    info, labels = grid
    msg = fill_grid(new_grid(), info, labels)
    assert grid_info(msg) == info
    np.testing.assert_array_equal(grid_values(msg), labels)


@MODEST
@given(label_grids())
def test_labels_round_trip_through_layers(grid):
    _, labels = grid
    layers, observed = labels_to_layers(labels)
    assert layers.shape == (16,) + labels.shape
    assert layers.sum(axis=0).max() <= 1  # one-hot or empty
    np.testing.assert_array_equal(layers_to_labels(layers, observed=observed), labels)


@st.composite
def layer_percents(draw):
    """A percent stack as a publisher writes it: unknown cells are unknown in every layer."""
    info = draw(GRID_INFOS.filter(lambda info: info.num_cells <= 1024))
    num_layers = draw(st.integers(1, 16))
    percent = draw(arrays(np.int8, (num_layers,) + info.shape, elements=st.integers(0, 100)))
    observed = draw(arrays(bool, info.shape))
    percent[:, ~observed] = -1
    return info, percent, observed


@MODEST
@given(layer_percents(), FLAVOURS)
def test_percent_round_trips_through_layer_messages(grid, new_grid):
    info, percent, observed = grid
    msgs = [fill_grid(new_grid(), info, layer) for layer in percent]
    probs, stacked_observed, stacked_info = stack_layer_grids(msgs, num_layers=len(percent))
    assert stacked_info == info
    np.testing.assert_array_equal(stacked_observed, observed)
    assert probs.min() >= 0.0 and probs.max() <= 1.0
    np.testing.assert_array_equal(probs_to_percent(probs, known=stacked_observed), percent)


@MODEST
@given(arrays(np.int8, st.tuples(SIDES, SIDES), elements=st.integers(-1, 100)))
def test_percent_round_trips_through_probs(percent):
    probs, known = percent_to_probs(percent)
    np.testing.assert_array_equal(probs_to_percent(probs, known=known), percent)


# --- invalid messages --------------------------------------------------------------------------

RESOLUTIONS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, -1.0, 1e-50, 1e39]))
FIELDS = ('size', 'length', 'resolution', 'origin', 'values')


def _is_valid_resolution(value):
    with np.errstate(over='ignore'):
        return math.isfinite(np.float32(value)) and np.float32(value) > 0


@st.composite
def raw_messages(draw, valid_values=(-1, 16)):
    """A message of either flavour with none, one or all of FIELDS drawn from any value.

    Returns the message, whether its geometry and data length are valid, and its values.
    """
    rclpy_flavour = draw(st.booleans())
    corrupt = draw(st.sampled_from(('none', 'all') + FIELDS))

    def corrupted(field):
        return corrupt in (field, 'all')

    def pick(field, good, anything):
        return draw(anything if corrupted(field) else good)

    low = 0 if rclpy_flavour else -3  # rclpy refuses negative unsigned fields
    width = pick('size', st.integers(1, 40), st.integers(low, 40))
    height = pick('size', st.integers(1, 40), st.integers(low, 40))
    cells = max(width, 0) * max(height, 0)
    length = pick('length', st.just(cells), st.integers(0, cells + 3))
    wide = (-128, 127) if rclpy_flavour else (-300, 300)
    elements = st.integers(*wide) if corrupted('values') else st.integers(*valid_values)
    values = draw(arrays(np.int16, length, elements=elements))
    msg = OccupancyGrid() if rclpy_flavour else rosbags_grid()
    msg.info.width, msg.info.height = width, height
    msg.info.resolution = pick('resolution', st.floats(1e-3, 10.0), RESOLUTIONS)
    msg.info.origin.position.x = pick('origin', FINITE, st.floats())
    msg.info.origin.orientation.w = pick('origin', FINITE, st.floats())
    if rclpy_flavour:
        msg.data = array.array('b', values.astype(np.int8).tobytes())
    else:
        msg.data = values
    valid = (width > 0 and height > 0 and length == cells
             and _is_valid_resolution(msg.info.resolution)
             and math.isfinite(msg.info.origin.position.x)
             and math.isfinite(msg.info.origin.orientation.w))
    return msg, valid, values


MAX_CELLS = 1000


@MODEST
@pytest.mark.parametrize('convert, low, high', [(labels_to_layers, -1, 16),
                                                (percent_to_probs, -1, 100)])
@given(data=st.data())
def test_invalid_message_raises_only_map_format_error(convert, low, high, data):
    msg, valid, values = data.draw(raw_messages(valid_values=(low, high)))

    def read(msg):
        convert(grid_values(msg, grid_info(msg, max_cells=MAX_CELLS)))

    valid = (valid and values.size <= MAX_CELLS
             and (values.size == 0 or low <= values.min() and values.max() <= high))
    event('valid' if valid else 'invalid')
    if valid:
        read(msg)
    else:
        with pytest.raises(MapFormatError):
            read(msg)


@MODEST
@given(st.lists(raw_messages(valid_values=(-1, 100)), min_size=1, max_size=4))
def test_invalid_layer_stack_raises_only_map_format_error(raws):
    """Accepted exactly when every grid is valid and all share geometry and stamp."""
    msgs = [msg for msg, _, _ in raws]
    valid = all(ok and (values.size == 0 or -1 <= values.min() and values.max() <= 100)
                for _, ok, values in raws)
    if valid:
        infos = [grid_info(msg) for msg in msgs]
        valid = all(info.same_geometry(infos[0]) and info.stamp == infos[0].stamp for info in infos)
    event('valid' if valid else 'invalid')
    if valid:
        stack_layer_grids(msgs, num_layers=len(msgs))
    else:
        with pytest.raises(MapFormatError):
            stack_layer_grids(msgs, num_layers=len(msgs))

"""Examples with known answers for msg_adapters, on rclpy and rosbags messages."""

import array
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from nav_msgs.msg import OccupancyGrid
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import get_typestore, Stores

from msg_adapters import (
    DataLengthError, EMPTY, fill_grid, GeometryError, grid_info, grid_values, GridInfo,
    LabelRangeError, labels_to_layers, LayerMismatchError, layers_to_labels, MapFormatError,
    percent_to_probs, probs_to_percent, stack_layer_grids, UNKNOWN)

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
GRID_TYPE = 'nav_msgs/msg/OccupancyGrid'
INFO = GridInfo(width=3, height=2, resolution=0.05, origin=(1.0, -2.0, 0.0, 0.0, 0.0, 0.0, 1.0),
                frame_id='map', stamp=(12, 345))
LABELS = np.array([[-1, 0, 1], [2, 15, 16]], dtype=np.int8)


def rosbags_grid():
    """An empty rosbags OccupancyGrid (typestore dataclasses have no defaults)."""
    types = TYPESTORE.types
    time = types['builtin_interfaces/msg/Time']
    pose = types['geometry_msgs/msg/Pose'](
        position=types['geometry_msgs/msg/Point'](x=0.0, y=0.0, z=0.0),
        orientation=types['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0))
    return types[GRID_TYPE](
        header=types['std_msgs/msg/Header'](stamp=time(sec=0, nanosec=0), frame_id=''),
        info=types['nav_msgs/msg/MapMetaData'](
            map_load_time=time(sec=0, nanosec=0), resolution=0.0, width=0, height=0, origin=pose),
        data=np.zeros(0, dtype=np.int8))


MESSAGE_FACTORIES = {'rclpy': OccupancyGrid, 'rosbags': rosbags_grid}


@pytest.fixture(params=sorted(MESSAGE_FACTORIES))
def new_grid(request):
    return MESSAGE_FACTORIES[request.param]


def label_grid(new_grid, info=INFO, labels=LABELS):
    return fill_grid(new_grid(), info, labels)


# --- round trips -------------------------------------------------------------------------------

def test_fill_grid_writes_every_field(new_grid):
    msg = label_grid(new_grid)
    assert msg.header.frame_id == 'map'
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (12, 345)
    assert (msg.info.map_load_time.sec, msg.info.map_load_time.nanosec) == (12, 345)
    assert (msg.info.width, msg.info.height) == (3, 2)
    assert msg.info.resolution == pytest.approx(0.05)
    assert (msg.info.origin.position.x, msg.info.origin.position.y) == (1.0, -2.0)
    assert msg.info.origin.orientation.w == 1.0
    assert list(msg.data) == [-1, 0, 1, 2, 15, 16]  # row-major, row = y


def test_rclpy_data_is_int8_array_array():
    data = label_grid(OccupancyGrid).data
    assert isinstance(data, array.array) and data.typecode == 'b'


def test_rosbags_data_is_int8_array():
    data = label_grid(rosbags_grid).data
    assert isinstance(data, np.ndarray) and data.dtype == np.int8


def test_labels_round_trip_through_message(new_grid):
    msg = label_grid(new_grid)
    assert grid_info(msg) == INFO
    values = grid_values(msg)
    assert values.dtype == np.int8 and values.shape == (2, 3)
    np.testing.assert_array_equal(values, LABELS)


def test_grid_values_is_a_view_of_the_message(new_grid):
    msg = label_grid(new_grid)
    values = grid_values(msg)
    msg.data[0] = 7
    assert values[0, 0] == 7


def test_fill_grid_copies_the_values(new_grid):
    labels = LABELS.copy()
    msg = label_grid(new_grid, labels=labels)
    labels[0, 0] = 9
    assert grid_values(msg)[0, 0] == -1


def test_rclpy_message_read_by_rosbags_after_transport():
    cdr = serialize_message(label_grid(OccupancyGrid))
    msg = TYPESTORE.deserialize_cdr(cdr, GRID_TYPE)
    assert grid_info(msg) == INFO  # resolution survives float32 transport
    np.testing.assert_array_equal(grid_values(msg), LABELS)


def test_rosbags_message_read_by_rclpy_after_transport():
    cdr = TYPESTORE.serialize_cdr(label_grid(rosbags_grid), GRID_TYPE)
    msg = deserialize_message(bytes(cdr), OccupancyGrid)
    assert grid_info(msg) == INFO
    np.testing.assert_array_equal(grid_values(msg), LABELS)


def test_labels_round_trip_through_layers():
    layers, observed = labels_to_layers(LABELS)
    assert layers.dtype == np.uint8 and layers.shape == (16, 2, 3)
    np.testing.assert_array_equal(observed, [[False, True, True], [True, True, True]])
    np.testing.assert_array_equal(layers[:, 1, 2], np.eye(16, dtype=np.uint8)[15])  # bottle
    np.testing.assert_array_equal(layers[:, 0, 1], np.zeros(16))  # observed, no layer
    np.testing.assert_array_equal(layers_to_labels(layers, observed=observed), LABELS)


def test_labels_to_layers_takes_num_layers():
    layers, _ = labels_to_layers(np.array([[3, 0]]), num_layers=3)
    assert layers.shape == (3, 1, 2)
    np.testing.assert_array_equal(layers[:, 0, 0], [0, 0, 1])


def test_layer_grids_round_trip(new_grid):
    probs = np.linspace(0.0, 1.0, 16 * 6, dtype=np.float32).reshape(16, 2, 3)
    observed = np.array([[True, True, False], [True, True, True]])
    percent = probs_to_percent(probs, known=observed)
    msgs = [fill_grid(new_grid(), INFO, layer) for layer in percent]
    stacked, stacked_observed, info = stack_layer_grids(msgs)
    assert info == INFO
    assert stacked.dtype == np.float32 and stacked.shape == (16, 2, 3)
    np.testing.assert_array_equal(stacked_observed, observed)
    np.testing.assert_allclose(stacked[:, observed], probs[:, observed], atol=0.005)
    np.testing.assert_array_equal(stacked[:, ~observed], 0.0)
    np.testing.assert_array_equal(probs_to_percent(stacked, known=stacked_observed), percent)


def test_observed_needs_every_layer_known():
    percent = np.full((2, 1, 2), 50, dtype=np.int8)
    percent[1, 0, 0] = -1
    msgs = [fill_grid(OccupancyGrid(), GridInfo(2, 1, 0.1), layer) for layer in percent]
    _, observed, _ = stack_layer_grids(msgs, num_layers=2)
    np.testing.assert_array_equal(observed, [[False, True]])


def test_probs_to_percent_rounds_and_clips():
    probs = np.array([0.0, 0.004, 0.126, 0.5, 0.999, 1.0, 1.2, -0.1, np.nan])
    np.testing.assert_array_equal(
        probs_to_percent(probs), [0, 0, 13, 50, 100, 100, 100, 0, -1])
    assert probs_to_percent(probs).dtype == np.int8


def test_probs_to_percent_broadcasts_known_over_layers():
    percent = probs_to_percent(np.full((2, 1, 2), 0.3), known=np.array([[True, False]]))
    np.testing.assert_array_equal(percent, [[[30, -1]], [[30, -1]]])


def test_percent_to_probs():
    probs, known = percent_to_probs(np.array([-1, 0, 37, 100], dtype=np.int8))
    assert probs.dtype == np.float32
    np.testing.assert_allclose(probs, [0.0, 0.0, 0.37, 1.0])
    np.testing.assert_array_equal(known, [False, True, True, True])


# --- which label wins a shared cell ------------------------------------------------------------

def layer_stack(**cells):
    """(16, 1, 5) layers with the named layer present at the given columns."""
    names = ['floor', 'chair', 'couch', 'potted_plant']
    layers = np.zeros((16, 1, 5), dtype=np.uint8)
    for name, columns in cells.items():
        layers[names.index(name), 0, columns] = 1
    return layers


def test_object_beats_floor():
    layers = layer_stack(floor=[0, 1, 2, 3, 4], chair=[2])
    np.testing.assert_array_equal(layers_to_labels(layers), [[1, 1, 2, 1, 1]])


def test_object_beats_floor_even_when_floor_is_smaller():
    layers = layer_stack(floor=[1], chair=[0, 1, 2, 3])
    np.testing.assert_array_equal(layers_to_labels(layers), [[2, 2, 2, 2, 0]])


def test_smaller_object_beats_larger():
    layers = layer_stack(chair=[0, 1, 2], couch=[2])
    np.testing.assert_array_equal(layers_to_labels(layers), [[2, 2, 3, 0, 0]])
    layers = layer_stack(chair=[2], couch=[0, 1, 2])
    np.testing.assert_array_equal(layers_to_labels(layers), [[3, 3, 2, 0, 0]])


def test_equal_objects_lower_index_wins():
    layers = layer_stack(couch=[1, 2], potted_plant=[2, 3], floor=[0, 1, 2, 3, 4])
    np.testing.assert_array_equal(layers_to_labels(layers), [[1, 3, 3, 4, 1]])


def test_threshold_decides_presence():
    probs = np.zeros((16, 1, 3), dtype=np.float32)
    probs[0] = 0.9
    probs[1, 0] = [0.49, 0.5, 0.8]
    np.testing.assert_array_equal(layers_to_labels(probs), [[1, 2, 2]])
    np.testing.assert_array_equal(layers_to_labels(probs, threshold=0.8), [[1, 1, 2]])


def test_cell_sizes_are_counted_above_threshold():
    probs = np.zeros((16, 1, 3), dtype=np.float32)
    probs[1, 0] = [0.9, 0.9, 0.4]  # chair: 2 cells present, 3 nonzero
    probs[2, 0] = [0.1, 0.9, 0.9]  # couch: 2 cells present
    np.testing.assert_array_equal(layers_to_labels(probs), [[2, 2, 3]])


def test_unobserved_cells_without_layer_are_unknown():
    layers = layer_stack(chair=[0, 1])
    observed = np.array([[False, True, False, True, True]])
    np.testing.assert_array_equal(
        layers_to_labels(layers, observed=observed), [[2, 2, UNKNOWN, EMPTY, EMPTY]])


def test_bool_layers():
    layers = layer_stack(floor=[0], chair=[1]).astype(bool)
    np.testing.assert_array_equal(layers_to_labels(layers), [[1, 2, 0, 0, 0]])


# --- errors ------------------------------------------------------------------------------------

def grid_with(new_grid, **meta):
    msg = label_grid(new_grid)
    for name, value in meta.items():
        setattr(msg.info, name, value)
    return msg


def test_error_hierarchy():
    for error in (GeometryError, DataLengthError, LabelRangeError, LayerMismatchError):
        assert issubclass(error, MapFormatError)
    assert issubclass(MapFormatError, ValueError)


@pytest.mark.parametrize('size', [5, 7, 0])
def test_data_length(new_grid, size):
    msg = label_grid(new_grid)
    msg.data = msg.data[:size] if size < 6 else np.zeros(size, dtype=np.int8)
    with pytest.raises(DataLengthError, match='width'):
        grid_values(msg)


@pytest.mark.parametrize('field', ['width', 'height'])
def test_zero_size(new_grid, field):
    with pytest.raises(GeometryError, match=field):
        grid_info(grid_with(new_grid, **{field: 0}))


def test_negative_size():
    with pytest.raises(GeometryError, match='width'):
        grid_info(grid_with(rosbags_grid, width=-3))


@pytest.mark.parametrize('resolution', [0.0, -1.0, math.nan, math.inf, -math.inf, 1e39])
def test_bad_resolution(new_grid, resolution):
    with pytest.raises(GeometryError, match='resolution'):
        grid_info(grid_with(new_grid, resolution=resolution))


@pytest.mark.parametrize('value', [math.nan, math.inf])
def test_non_finite_origin(new_grid, value):
    msg = label_grid(new_grid)
    msg.info.origin.orientation.z = value
    with pytest.raises(GeometryError, match='origin'):
        grid_info(msg)


def test_max_cells(new_grid):
    msg = label_grid(new_grid)
    assert grid_info(msg, max_cells=6) == INFO
    with pytest.raises(GeometryError, match='max_cells=5'):
        grid_info(msg, max_cells=5)


@pytest.mark.parametrize('label', [17, -2, 127, -128])
def test_label_out_of_range(new_grid, label):
    labels = LABELS.copy()
    labels[1, 1] = label
    values = grid_values(label_grid(new_grid, labels=labels))
    with pytest.raises(LabelRangeError, match='-1..16'):
        labels_to_layers(values)


def test_label_out_of_range_for_fewer_layers():
    with pytest.raises(LabelRangeError):
        labels_to_layers(np.array([[4]]), num_layers=3)


def test_data_that_does_not_fit_int8():
    msg = label_grid(rosbags_grid)
    msg.data = np.array([0, 0, 0, 0, 0, 200], dtype=np.int16)
    with pytest.raises(LabelRangeError, match='int8'):
        grid_values(msg)


@pytest.mark.parametrize('percent', [101, -2])
def test_percent_out_of_range(new_grid, percent):
    with pytest.raises(LabelRangeError, match='-1..100'):
        percent_to_probs(np.array([0, percent, 100]))
    msgs = [label_grid(new_grid, labels=np.full((2, 3), 50)) for _ in range(16)]
    msgs[4] = label_grid(new_grid, labels=np.full((2, 3), percent))
    with pytest.raises(LabelRangeError):
        stack_layer_grids(msgs)


def layer_grids(new_grid, count=16):
    return [label_grid(new_grid, labels=np.full((2, 3), 50)) for _ in range(count)]


@pytest.mark.parametrize('field, value', [
    ('width', 2), ('height', 3), ('resolution', 0.1), ('frame_id', 'odom'),
    ('origin', (1.0, -2.0, 0.0, 0.0, 0.0, 1.0, 0.0)), ('stamp', (12, 346)),
])
def test_layer_grids_that_differ(new_grid, field, value):
    msgs = layer_grids(new_grid)
    other = GridInfo(**{**INFO.__dict__, field: value})
    msgs[7] = fill_grid(new_grid(), other, np.zeros(other.shape, dtype=np.int8))
    with pytest.raises(LayerMismatchError, match='layer grid 7'):
        stack_layer_grids(msgs)


@pytest.mark.parametrize('count', [15, 17, 0])
def test_wrong_number_of_layer_grids(new_grid, count):
    with pytest.raises(LayerMismatchError, match='expected 16'):
        stack_layer_grids(layer_grids(new_grid, count))


def test_stack_layer_grids_max_cells(new_grid):
    with pytest.raises(GeometryError, match='max_cells'):
        stack_layer_grids(layer_grids(new_grid), max_cells=5)


def test_stack_layer_grids_data_length(new_grid):
    msgs = layer_grids(new_grid)
    msgs[3].data = msgs[3].data[:5]
    with pytest.raises(DataLengthError):
        stack_layer_grids(msgs)


@pytest.mark.parametrize('meta', [
    {'width': 0}, {'height': -1}, {'width': 2.5}, {'resolution': math.nan},
    {'origin': (0.0,) * 6}, {'origin': (0.0, 0.0, math.inf, 0.0, 0.0, 0.0, 1.0)},
])
def test_grid_info_rejects_bad_geometry(meta):
    with pytest.raises(GeometryError):
        GridInfo(**{'width': 1, 'height': 1, 'resolution': 0.05, **meta})


def test_fill_grid_checks_shape(new_grid):
    with pytest.raises(DataLengthError, match='shape'):
        fill_grid(new_grid(), INFO, LABELS.T)


def test_fill_grid_rejects_values_that_are_not_int8(new_grid):
    with pytest.raises(LabelRangeError, match='integers'):
        fill_grid(new_grid(), INFO, LABELS.astype(np.float32))
    with pytest.raises(LabelRangeError, match='int8'):
        fill_grid(new_grid(), INFO, LABELS.astype(np.int32) * 10)


def test_same_geometry_ignores_stamp():
    assert INFO.same_geometry(GridInfo(**{**INFO.__dict__, 'stamp': (0, 0)}))
    assert not INFO.same_geometry(GridInfo(**{**INFO.__dict__, 'frame_id': 'odom'}))


def test_import_needs_neither_rclpy_nor_torch():
    script = ("import msg_adapters, sys; "
              "loaded = [m for m in ('rclpy', 'torch', 'nav_msgs', 'fastmap_ros') if m in sys.modules]; "
              "assert not loaded, loaded")
    subprocess.run([sys.executable, '-c', script], check=True,
                   cwd=Path(__file__).resolve().parents[1])


# --- occupancy input (msg_adapters.occupancy_input) ---------------------------------------------
def test_occupancy_values_read_with_map_servers_thresholds():
    from msg_adapters.occupancy_input import occupancy_labels
    values = np.array([[-1, 0, 24, 25, 50, 65, 66, 100]], np.int8)
    np.testing.assert_array_equal(occupancy_labels(values, 0.25, 0.65), [[-1, 1, 1, -1, -1, -1, 0, 0]])
    with pytest.raises(LabelRangeError, match='occupancy values must be in -1..100'):
        occupancy_labels(np.array([[101]]))


def test_resample_takes_the_cell_under_each_centre_with_origins_and_yaw():
    from msg_adapters.occupancy_input import resample
    coarse = GridInfo(3, 2, 0.1, (-0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0), 'map')
    values = np.array([[1, 2, 3], [4, 5, 6]], np.int8)
    fine = GridInfo(4, 4, 0.05, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0), 'map')
    np.testing.assert_array_equal(resample(values, coarse, fine),
                                  [[2, 2, 3, 3], [2, 2, 3, 3], [5, 5, 6, 6], [5, 5, 6, 6]])
    # a grid turned by 90 degrees, origin (0.2, 0): its columns run along +y, its rows along -x
    turned = GridInfo(2, 2, 0.1, (0.2, 0.0, 0.0, 0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)), 'map')
    np.testing.assert_array_equal(resample(np.array([[1, 2], [3, 4]], np.int8), turned, fine),
                                  [[3, 3, 1, 1], [3, 3, 1, 1], [4, 4, 2, 2], [4, 4, 2, 2]])
    far = GridInfo(2, 2, 0.05, (5.0, 5.0, 0.0, 0.0, 0.0, 0.0, 1.0), 'map')
    assert (resample(np.ones((2, 2), np.int8), far, fine) == -1).all()


def test_a_slam_grid_is_told_apart_from_a_label_grid():
    from msg_adapters.occupancy_input import looks_like_occupancy
    assert looks_like_occupancy(np.array([-1, 0, 100]))
    assert not looks_like_occupancy(np.array([-1, 0, 1, 2]))
    assert not looks_like_occupancy(np.array([-1, 0, 50, 100]))

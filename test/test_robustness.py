"""Robustness of the completer node (issue 6): bad input is reported (throttled log line,
diagnostics WARN naming the problem) and survived, the next good map is completed as usual;
repeated worker errors log their traceback once; model file problems stop start-up with one clear
line and no traceback; nothing is unpickled.

The in-process nodes are test_completer_node's Harness (one shared model) in a ROS domain of this
module's own and the run's namespace (topic names relative to it); the start-up checks run the
installed `lib/fastmap_ros/completer` as child processes.
"""
import array
import itertools
import json
import math
import os
import pickle
import re
import struct
import tracemalloc

import numpy as np
import pytest
import torch
from diagnostic_msgs.msg import DiagnosticStatus
from nav_msgs.msg import OccupancyGrid
from nav_msgs.srv import GetMap
from rclpy.parameter import Parameter
from safetensors.torch import load_file, save_file
from std_msgs.msg import String

import ros_env
from fastmap_ros.model.checkpoint import DEFAULT_MODEL, load_model, ModelFileError, read_metadata
from fastmap_ros.ros.completer_node import CompleterNode
from fastmap_ros.ros.logs import Throttle, WARN_THROTTLE_S
from fastmap_ros.completion.completer import MapCompleter
from fastmap_ros.runtime.inference import FastMap
from fastmap_ros.completion.topics import layer_topics
from fastmap_ros.worlds.synthetic_maps import explore_sequence, partial_labels, partial_layer_percent
from model_fixtures import make_tiny_model
from msg_adapters import fill_grid, GeometryError, grid_values, GridInfo
from node_process import fresh_domain, Process
from test_completer_node import (call, check_label_outputs, GOAL_TOPIC, Harness, label_grid, MAP_TOPIC,
                                 Player, TIMEOUT, values)

SMALL_MAX_CELLS = 10_000
WARN, OK, ERROR = DiagnosticStatus.WARN, DiagnosticStatus.OK, DiagnosticStatus.ERROR
_stamps = itertools.count(1)


def next_stamp():
    return (9000 + next(_stamps), 0)


@pytest.fixture(scope='module')
def ros(model):
    """Harness (`completer` on labels, `completer_layers` on layer grids, a client) plus `small`
    (max_cells=SMALL_MAX_CELLS, topics under small/), in a domain of this module's own."""
    saved = os.environ['ROS_DOMAIN_ID']
    domain = int(fresh_domain())
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    try:
        harness = Harness(model)
    finally:
        os.environ['ROS_DOMAIN_ID'] = saved
    assert harness.context.get_domain_id() == domain
    harness.small, harness.small_player = extra_node(harness, 'completer_small', 'small',
                                                     max_cells=SMALL_MAX_CELLS)
    yield harness
    remove_node(harness, harness.small)
    harness.close()


def extra_node(ros, name, prefix, **params):
    """Another completer (label input) on <prefix>/semantic_map, <prefix>/goal, outputs under
    prefix (relative: in the run's namespace), added to the harness' executor; -> (node, Player)."""
    node = CompleterNode(name, model=ros.model, context=ros.context, **ros_env.node_options(), parameter_overrides=[
        Parameter('threads', value=1), Parameter('input_topic', value=f'{prefix}/semantic_map'),
        Parameter('goal_topic', value=f'{prefix}/goal'), Parameter('output_prefix', value=prefix),
        *(Parameter(k, value=v) for k, v in params.items())])
    ros.executor.add_node(node)
    return node, Player(ros.client, node, TIMEOUT)


def remove_node(ros, node):
    ros.executor.remove_node(node)
    node.destroy_node()


@pytest.fixture(scope='module')
def scene():
    """(labels int8 (96, 96) as seen, layer percent int8 (16, 96, 96) as seen) of one house."""
    layers, labels, masks = explore_sequence(21, 96, 96)
    return partial_labels(labels, masks[2]), partial_layer_percent(layers, masks[2])


def good_map(scene, stamp=None):
    return label_grid(scene[0], stamp or next_stamp())


def layer_grids(scene, stamp=None):
    info = GridInfo(96, 96, 0.05, frame_id='map', stamp=stamp or next_stamp())
    return [fill_grid(OccupancyGrid(), info, v) for v in scene[1]]


def expect_warning(ros, node, send, problem):
    """send() one bad input; -> the diagnostics status: WARN, naming `problem`, bad_inputs + 1."""
    before = int(node.diagnostics_values()['bad_inputs'])
    start = ros.diag.mark()
    send()
    return ros.wait_status(node.get_name(), lambda s: s.level == WARN and problem in s.message
                           and int(values(s)['bad_inputs']) > before, start)


def expect_recovery(ros, node, player, msgs):
    """The node completes the next good map ({topic: grid}) and is OK again; -> its outputs."""
    start = ros.diag.mark()
    outs = player.publish_maps(msgs)
    ros.wait_status(node.get_name(), lambda s: s.level == OK, start)
    return outs


def label_map_recovers(ros, scene, node=None, player=None, topic=MAP_TOPIC):
    node, player = node or ros.labels_node, player or ros.labels
    good = good_map(scene)
    check_label_outputs(expect_recovery(ros, node, player, {topic: good}), good)


# --- bad label grids ---------------------------------------------------------------------------
def _set(path, value):
    def mutate(msg):
        *owners, name = path.split('.')
        target = msg
        for owner in owners:
            target = getattr(target, owner)
        setattr(target, name, value)
    return mutate


def _labels(value):
    return lambda msg: setattr(msg, 'data', array.array('b', [value]) * len(msg.data))


BAD_LABEL_MAPS = {  # name: (mutation of a good 96 x 96 map, words the diagnostics must carry)
    'data_short': (lambda m: setattr(m, 'data', m.data[:50]), 'data holds 50 cells'),
    'data_long': (lambda m: setattr(m, 'data', m.data + m.data[:7]), 'data holds 9223 cells'),
    'data_empty': (lambda m: setattr(m, 'data', []), 'data holds 0 cells'),
    'width_zero': (_set('info.width', 0), 'width must be in 1..'),
    'height_zero': (_set('info.height', 0), 'height must be in 1..'),
    'resolution_zero': (_set('info.resolution', 0.0), 'resolution must be finite and > 0'),
    'resolution_negative': (_set('info.resolution', -0.05), 'resolution must be finite and > 0'),
    'resolution_nan': (_set('info.resolution', math.nan), 'resolution must be finite and > 0'),
    'resolution_inf': (_set('info.resolution', math.inf), 'resolution must be finite and > 0'),
    # 96 x 96 cells of 100 m are 192000 x 192000 cells at 5 cm: refused before resampling
    'resolution_huge': (_set('info.resolution', 100.0), "at the model's 0.05 m, exceeds max_cells"),
    'origin_nan': (_set('info.origin.position.x', math.nan), 'origin must be 7 finite numbers'),
    'origin_inf': (_set('info.origin.position.y', -math.inf), 'origin must be 7 finite numbers'),
    'orientation_inf': (_set('info.origin.orientation.w', math.inf), 'origin must be 7 finite numbers'),
    'label_17': (_labels(17), 'labels must be in -1..16'),
    'label_127': (_labels(127), 'labels must be in -1..16'),
    'label_minus_2': (_labels(-2), 'labels must be in -1..16'),
    'label_minus_128': (_labels(-128), 'labels must be in -1..16'),
}


@pytest.mark.parametrize('case', list(BAD_LABEL_MAPS))
def test_bad_label_map_is_reported_and_survived(ros, scene, case):
    mutate, problem = BAD_LABEL_MAPS[case]
    bad = good_map(scene)
    mutate(bad)
    pub = ros.labels.publisher(MAP_TOPIC, OccupancyGrid)
    s = expect_warning(ros, ros.labels_node, lambda: pub.publish(bad), problem)
    assert s.message.startswith('bad input: ')
    label_map_recovers(ros, scene)


def test_map_over_max_cells_is_refused(ros, scene):
    big = label_grid(np.full((101, 100), -1, np.int8), next_stamp())  # 10100 > SMALL_MAX_CELLS
    pub = ros.small_player.publisher('small/semantic_map', OccupancyGrid)
    expect_warning(ros, ros.small, lambda: pub.publish(big),
                   f'101 = 10100 cells exceeds max_cells={SMALL_MAX_CELLS}')
    label_map_recovers(ros, scene, ros.small, ros.small_player, 'small/semantic_map')


def test_max_cells_boundary(ros, scene):
    """Exactly max_cells is completed; one cell more (73 x 137 = 10001) is refused."""
    labels = np.full((100, 100), -1, np.int8)
    labels[:, :50] = 1
    exact = label_grid(labels, next_stamp())
    outs = expect_recovery(ros, ros.small, ros.small_player, {'small/semantic_map': exact})
    check_label_outputs(outs, exact)
    over = label_grid(np.full((137, 73), 1, np.int8), next_stamp())
    pub = ros.small_player.publisher('small/semantic_map', OccupancyGrid)
    expect_warning(ros, ros.small, lambda: pub.publish(over),
                   f'137 = 10001 cells exceeds max_cells={SMALL_MAX_CELLS}')
    label_map_recovers(ros, scene, ros.small, ros.small_player, 'small/semantic_map')


def test_oversized_maps_are_refused_before_any_big_allocation(model):
    """A map over max_cells (as width * height, or once resampled to 5 cm) is refused from its
    header: the pipeline allocates next to nothing for it."""
    completer = MapCompleter(model)  # the default max_cells (16 M cells)
    huge = OccupancyGrid()
    huge.info.width = huge.info.height = 2**32 - 1  # and no data at all
    huge.info.resolution = 0.05
    full = label_grid(np.zeros((1, 1), np.int8), (1, 0))
    full.info.width, full.info.height = 4100, 4000  # 16.4 M cells, with their data
    full.data = array.array('b', bytes(4100 * 4000))
    coarse = label_grid(np.zeros((500, 500), np.int8), (1, 0), resolution=0.5)  # 5000 x 5000 at 5 cm
    for msg, problem in ((huge, 'exceeds max_cells'), (full, '16400000 cells exceeds max_cells'),
                         (coarse, '5000 x 5000 = 25000000 cells')):
        tracemalloc.start()
        try:
            with pytest.raises(GeometryError, match=problem):
                completer.complete_label_msg(msg, (1,))
            _, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
        assert peak < 1_000_000, (problem, peak)


# --- bad layer grids ---------------------------------------------------------------------------
def _regrid(index, **change):
    """Layer grid `index` of a set given other geometry (its data fits that geometry)."""
    def mutate(grids):
        old = grids[index]
        info = GridInfo(**{'width': old.info.width, 'height': old.info.height,
                           'resolution': old.info.resolution, 'frame_id': old.header.frame_id,
                           'origin': (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0),
                           'stamp': (old.header.stamp.sec, old.header.stamp.nanosec), **change})
        grids[index] = fill_grid(OccupancyGrid(), info, np.zeros(info.shape, np.int8))
    return mutate


def _restamp_each(grids):
    for k, grid in enumerate(grids):
        grid.header.stamp.nanosec = k


def _percent(index, value):
    return lambda grids: _labels(value)(grids[index])


BAD_LAYER_SETS = {
    # the error names the layer's topic and the field
    'width': (_regrid(3, width=95), '{topics[3]}: info (geometry)'),
    'height': (_regrid(4, height=97), '{topics[4]}: info (geometry)'),
    'origin': (_regrid(6, origin=(0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)), '{topics[6]}: info (geometry)'),
    'resolution': (_regrid(5, resolution=0.1), '{topics[5]}: info (geometry)'),
    'frame': (_regrid(15, frame_id='odom'), '{topics[15]}: info (geometry)'),
    'stamps': (_restamp_each, 'layer grids with different stamps'),
    'percent_101': (_percent(2, 101), '{topics[2]}: data: percent values must be in -1..100'),
    'data_short': (lambda grids: setattr(grids[7], 'data', grids[7].data[:9]), '{topics[7]}: data holds 9 cells'),
}


@pytest.mark.parametrize('case', list(BAD_LAYER_SETS))
def test_bad_layer_grids_are_reported_and_survived(ros, scene, case):
    mutate, problem = BAD_LAYER_SETS[case]
    topics = layer_topics(MAP_TOPIC, ros.model.layer_names)
    grids = layer_grids(scene)
    mutate(grids)
    pubs = [ros.layers.publisher(t, OccupancyGrid) for t in topics]

    def send():
        for pub, grid in zip(pubs, grids):
            pub.publish(grid)
    expect_warning(ros, ros.layers_node, send, problem.format(topics=topics))
    good = layer_grids(scene)
    outs = expect_recovery(ros, ros.layers_node, ros.layers, dict(zip(topics, good)))
    seen = scene[1][1]
    out = grid_values(outs['completed_map/chair'])
    np.testing.assert_array_equal(out[seen >= 0], seen[seen >= 0])


# --- goals --------------------------------------------------------------------------------------
def string_cdr(data: bytes) -> bytes:
    """A std_msgs/String as CDR (little endian) carrying any bytes, UTF-8 or not."""
    return b'\x00\x01\x00\x00' + struct.pack('<I', len(data) + 1) + data + b'\x00'


BAD_GOALS = {
    'unknown': ('unicorn', 'unknown goal'),
    'long_10kB': ('chair, ' * 1463, 'characters long'),  # 10241 characters
    'not_utf8': (b'chair\xff\xfe', 'not valid UTF-8'),
    'control': ('chair\x01\x02', 'non-printable'),
}


@pytest.mark.parametrize('case', list(BAD_GOALS))
def test_bad_goal_is_reported_and_the_goal_kept(ros, scene, case):
    text, problem = BAD_GOALS[case]
    ros.labels.set_goal('bed')
    pub = ros.labels.publisher(GOAL_TOPIC, String)
    msg = string_cdr(text) if isinstance(text, bytes) else String(data=text)
    s = expect_warning(ros, ros.labels_node, lambda: pub.publish(msg), problem)
    assert s.message.startswith('goal rejected: ')
    assert values(s)['goal'] == 'bed' and ros.labels_node.goal_text == 'bed'
    label_map_recovers(ros, scene)


def test_empty_goal_means_unconditional(ros, scene):
    ros.labels.set_goal('chair')
    ros.labels.set_goal('')
    assert ros.labels_node.goal_text == ''
    good = good_map(scene)
    outs = expect_recovery(ros, ros.labels_node, ros.labels, {MAP_TOPIC: good})
    check_label_outputs(outs, good)
    assert not grid_values(outs['goal_likelihood']).any()  # no goal: likelihood 0 everywhere
    assert values(ros.wait_status('completer', lambda s: True, ros.diag.mark()))['goal'] == ''


# --- service ------------------------------------------------------------------------------------
def test_service_before_any_map_warns_then_recovers(ros, scene):
    """(The empty grid itself: test_completer_node.) The early call is reported too, and the
    first good map is completed as usual."""
    node, player = extra_node(ros, 'completer_early', 'early')
    client = ros.client.create_client(GetMap, 'early/complete')
    try:
        assert client.wait_for_service(timeout_sec=TIMEOUT)
        s = expect_warning(ros, node, lambda: call(client), 'called before any valid map')
        assert 'early/semantic_map' in s.message
        label_map_recovers(ros, scene, node, player, 'early/semantic_map')
        completed = call(client).map
        assert (completed.info.width, completed.info.height) == (96, 96)
    finally:
        ros.client.destroy_client(client)
        remove_node(ros, node)


# --- logging --------------------------------------------------------------------------------------
class FakeClock:
    def __init__(self):
        self.now = 1000.0

    def __call__(self):
        return self.now


def test_throttle_one_line_per_period_per_key():
    clock = FakeClock()
    throttle = Throttle(clock)
    assert throttle.ready('a') == 0 and throttle.ready('b') == 0  # first of each key: at once
    clock.now += WARN_THROTTLE_S * 0.99
    assert throttle.ready('a') is None and throttle.ready('a') is None  # within the period: quiet
    clock.now += WARN_THROTTLE_S * 0.02
    assert throttle.ready('a') == 2  # the next line tells how many were left out
    assert throttle.ready('a') is None
    assert throttle.ready('b') == 0
    clock.now += 10.0
    assert throttle.ready('a', period=20.0) is None and throttle.ready('a', period=5.0) == 2


def test_bad_input_log_lines_are_throttled_per_kind(ros, scene, capfd, monkeypatch):
    """Each kind of problem is logged at once; its repeats within the throttle period are not
    (the diagnostics count every one). The node's throttle runs on a clock that stands still here,
    so every repeat falls inside the period however slowly the test runs."""
    monkeypatch.setattr(ros.small, '_throttle', Throttle(FakeClock()))
    pub = ros.small_player.publisher('small/semantic_map', OccupancyGrid)
    capfd.readouterr()
    before = int(ros.small.diagnostics_values()['bad_inputs'])
    for _ in range(3):
        short = good_map(scene)
        short.data = short.data[:10]
        expect_warning(ros, ros.small, lambda: pub.publish(short), 'data holds 10 cells')
    high = good_map(scene)
    _labels(99)(high)
    expect_warning(ros, ros.small, lambda: pub.publish(high), 'labels must be in -1..16')
    assert int(ros.small.diagnostics_values()['bad_inputs']) == before + 4
    err = capfd.readouterr().err
    lines = [line for line in err.splitlines() if f'[{ros_env.logger_name("completer_small")}]' in line]
    assert sum('data holds 10 cells' in line for line in lines) == 1, err
    assert sum('labels must be in -1..16' in line for line in lines) == 1, err
    assert all('WARN' in line for line in lines), err


def test_repeated_worker_error_logs_its_traceback_once(ros, scene, monkeypatch, capfd):
    """The same error map after map: ERROR each time, the traceback logged once; a different error
    gets its own traceback; the worker carries on. (One failure and recovery: test_completer_node.)"""
    node = ros.small
    completer = node.completer
    real = completer.complete_label_msg
    failures = [(RuntimeError, 'injected repeated failure')] * 3 + [(KeyError, 'injected other')]

    def failing(msg, goals=()):
        if failures:
            kind, text = failures.pop(0)
            raise kind(text)
        return real(msg, goals)
    monkeypatch.setattr(completer, 'complete_label_msg', failing)
    pub = ros.small_player.publisher('small/semantic_map', OccupancyGrid)
    capfd.readouterr()
    errors = int(node.diagnostics_values()['errors'])
    for _, expected in list(failures):
        msg = good_map(scene)
        start = ros.diag.mark()
        pub.publish(msg)
        s = ros.wait_status('completer_small', lambda s: s.level == ERROR
                            and int(values(s)['errors']) > errors, start)
        errors = int(values(s)['errors'])
        assert expected in s.message
    label_map_recovers(ros, scene, node, ros.small_player, 'small/semantic_map')
    err = capfd.readouterr().err
    assert err.count('Traceback') == 2, err
    assert err.count('completion failed (stamp') == 2, err  # repeats: 'completion failed again'
    assert 'RuntimeError: injected repeated failure' in err and "KeyError: 'injected other'" in err


# --- model files ----------------------------------------------------------------------------------
class _Unpickled:
    """Unpickling this creates the folder `path`: proof that something ran pickle.load."""

    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (os.makedirs, (self.path,))


def bad_model_files(folder):
    """{name: (path, words the error must carry)}; pickle files leave folder/'unpickled' if loaded."""
    folder.mkdir(exist_ok=True)
    tiny = make_tiny_model(folder / 'tiny.safetensors')
    raw = open(tiny, 'rb').read()
    (folder / 'truncated.safetensors').write_bytes(raw[:len(raw) // 2])
    meta = read_metadata(tiny)
    cfg = json.loads(meta['config'])
    cfg['transformer']['dim'] = 48
    save_file(load_file(tiny), str(folder / 'mismatched.safetensors'),
              metadata={**meta, 'config': json.dumps(cfg)})
    save_file(load_file(tiny), str(folder / 'bad_json.safetensors'),
              metadata={**meta, 'config': meta['config'][:-5]})
    marker = str(folder / 'unpickled')
    (folder / 'pickle.safetensors').write_bytes(pickle.dumps(_Unpickled(marker)))
    (folder / 'a_folder.safetensors').mkdir()
    shipped = load_file(DEFAULT_MODEL)  # the context decoder's tensors: one of another shape
    weight = next(k for k in shipped if k.startswith('context.') and k.endswith('.weight'))
    shipped[weight] = shipped[weight][:1].clone()
    save_file(shipped, str(folder / 'bad_context.safetensors'), metadata=read_metadata(DEFAULT_MODEL))
    unreadable = 'is not a readable safetensors file'
    return {'missing': (folder / 'missing.safetensors', 'does not exist'),
            'truncated': (folder / 'truncated.safetensors', unreadable),
            'mismatched': (folder / 'mismatched.safetensors', 'does not match its config'),
            'bad_json': (folder / 'bad_json.safetensors', 'unreadable fastmap/1 metadata'),
            'directory': (folder / 'a_folder.safetensors', 'is a directory'),
            'bad_context': (folder / 'bad_context.safetensors', 'does not match its config (context)'),
            'pickle': (folder / 'pickle.safetensors', unreadable)}


def test_bad_model_files_are_refused_without_unpickling(tmp_path):
    cases = bad_model_files(tmp_path)
    torch_file = tmp_path / 'torch_save.safetensors'  # a torch.save() checkpoint, renamed
    torch.save({'w': torch.zeros(3), 'x': _Unpickled(str(tmp_path / 'unpickled'))}, torch_file)
    cases['torch_save'] = (torch_file, 'is not a readable safetensors file')
    for name, (path, problem) in cases.items():
        with pytest.raises(ModelFileError, match=re.escape(problem)) as e:
            if name == 'bad_context':
                FastMap(str(path), threads=1)  # the context decoder is loaded apart
            else:
                load_model(str(path))
        assert str(path) in str(e.value), name
    assert not (tmp_path / 'unpickled').exists()


def test_bad_model_file_stops_startup_with_one_clear_line(tmp_path):
    cases = bad_model_files(tmp_path / 'models')
    procs = {name: Process('completer', ['--ros-args', '-p', 'threads:=1', '-p', f'model_path:={path}'],
                           tmp_path / name) for name, (path, _) in cases.items()}
    try:
        for name, proc in procs.items():
            code = proc.wait(timeout=120)
            output = proc.output
            path, problem = cases[name]
            lines = [line for line in output.splitlines() if line.strip()]
            assert code == 1, (name, output)
            assert 'Traceback' not in output, (name, output)
            assert len(lines) == 1, (name, output)
            assert 'cannot start: ModelFileError' in lines[0], (name, output)
            assert f'model file {path} ' in lines[0] and problem in lines[0], (name, output)
    finally:
        for proc in procs.values():
            proc.kill()
    assert not (tmp_path / 'models' / 'unpickled').exists()

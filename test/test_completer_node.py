"""The completer node over DDS: in-process nodes (one shared model) fed from the bundled bags.

Three nodes run in one rclpy context, spun by one executor thread: `completer` (label input, the
defaults), `completer_layers` (layer input on fastmap/semantic_map/<layer>, outputs under
fastmap_layers, publish_layers) and a test client that replays bags and collects outputs. All are
in the run's namespace (ros_env.node_options()), and every name here is relative to it.
"""
import json
import os
import signal
import threading
import time

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import OccupancyGrid
from nav_msgs.srv import GetMap
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

import ros_env
from fastmap_ros import settings
from fastmap_ros.ros.completer_node import CompleterNode, make_executor
from fastmap_ros.tools.bag_player import BagPlayer, stamp_of, TopicLog
from fastmap_ros.completion.goals import parse_goal
from fastmap_ros.completion.completer import MapCompleter
from fastmap_ros.completion.topics import layer_topic_name, layer_topics
from fastmap_ros.worlds.synthetic_maps import explore_sequence, partial_labels
from msg_adapters import fill_grid, grid_info, grid_values, GridInfo
from node_process import Client, NS, own_shm_segments, Process, shm_left, start_completer, STARTUP

TIMEOUT = 30.0
LATCHED = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
LAYERS_PREFIX = 'fastmap_layers'
MAP_TOPIC, GOAL_TOPIC = 'fastmap/semantic_map', 'fastmap/goal'  # relative: in the run's namespace
# README, Message conventions: the layers (label value 1 + index)
README_LAYERS = ['floor', 'chair', 'couch', 'potted plant', 'bed', 'toilet', 'tv', 'dining-table', 'oven',
                 'sink', 'refrigerator', 'book', 'clock', 'vase', 'cup', 'bottle']


def status(array, node_name):
    """The node's status: named by its fully qualified name, so namespaced nodes report apart."""
    for s in array.status:
        if s.name == f'fastmap_ros: {ros_env.run_namespace()}/{node_name}':
            return s
    return None


def values(s):
    return {kv.key: kv.value for kv in s.values}


def relative(rows) -> list:
    """Bag rows with relative topics ('/fastmap/goal' -> 'fastmap/goal'): replayed, they resolve in
    the run's namespace."""
    return [(topic.lstrip('/'), *rest) for topic, *rest in rows]


class Player(BagPlayer):
    """A BagPlayer in the run's namespace: the bag's topics and the goal topic relative (BagPlayer's
    default goal topic is the bag's /fastmap/goal)."""

    def set_goal(self, text, topic=GOAL_TOPIC) -> str:
        return super().set_goal(text, topic)

    def play(self, rows, goal_topic=GOAL_TOPIC, on_map=None) -> list:
        return super().play(relative(rows), goal_topic, on_map)


class Harness:
    def __init__(self, model):
        self.context = Context()
        rclpy.init(context=self.context)
        self.model = model
        self.labels_node = CompleterNode(
            'completer', model=model, context=self.context, **ros_env.node_options(),
            parameter_overrides=[Parameter('threads', value=1)])
        self.layers_node = CompleterNode(
            'completer_layers', model=model, context=self.context, **ros_env.node_options(),
            parameter_overrides=[Parameter('threads', value=1),
                                 Parameter('input_format', value='layers'),
                                 Parameter('output_prefix', value=LAYERS_PREFIX),
                                 Parameter('publish_layers', value=True)])
        self.client = Node('fastmap_test_client', context=self.context, **ros_env.node_options())
        self.executor = make_executor(self.context)
        for node in (self.labels_node, self.layers_node, self.client):
            self.executor.add_node(node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()
        self.labels = Player(self.client, self.labels_node, TIMEOUT)
        self.layers = Player(self.client, self.layers_node, TIMEOUT)
        self.layers_info = TopicLog(self.client, 'fastmap/layers', String, LATCHED)
        self.diag = TopicLog(self.client, 'diagnostics', DiagnosticArray,
                             QoSProfile(depth=500, reliability=ReliabilityPolicy.RELIABLE))

    def close(self):
        self.executor.shutdown(timeout_sec=2.0)
        for node in (self.labels_node, self.layers_node, self.client):
            node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self.thread.join(timeout=5.0)

    def wait_status(self, node_name, pred, start=0, timeout=TIMEOUT):
        def match(array):
            s = status(array, node_name)
            return s is not None and pred(s)
        return status(self.diag.wait(match, start, timeout), node_name)

    def publish_map(self, msg):
        """One label grid into `completer`; -> its outputs."""
        return self.labels.publish_maps({MAP_TOPIC: msg})


@pytest.fixture(scope='module')
def ros(model):
    harness = Harness(model)
    yield harness
    harness.close()


def label_grid(labels, stamp, resolution=0.05, origin=(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)):
    h, w = labels.shape
    return fill_grid(OccupancyGrid(), GridInfo(w, h, resolution, origin, 'map', stamp), labels)


def assert_same_geometry(out, msg):
    assert stamp_of(out) == stamp_of(msg)
    assert grid_info(out) == grid_info(msg)


def check_label_outputs(outs, msg):
    labels_in = grid_values(msg)
    observed = labels_in != -1
    for out in outs.values():
        assert_same_geometry(out, msg)
    completed = grid_values(outs['completed_map'])
    np.testing.assert_array_equal(completed[observed], labels_in[observed])
    assert completed.min() >= 0 and completed.max() <= 16
    likelihood = grid_values(outs['goal_likelihood'])
    assert likelihood.min() >= 0 and likelihood.max() <= 100
    return completed, likelihood


def test_layers_description_is_latched(ros):
    msg = ros.layers_info.wait()
    d = json.loads(msg.data)
    assert d['layers'] == README_LAYERS  # the README's convention, not what the code reads
    assert d['labels'] == {name: 1 + i for i, name in enumerate(README_LAYERS)}
    assert d['labels']['floor'] == 1 and d['labels']['bottle'] == 16
    assert d['unknown'] == -1 and d['empty'] == 0


def test_params_file_lists_the_declared_defaults(ros):
    import yaml
    path = os.path.join(os.path.dirname(__file__), '..', 'params', 'completer.yaml')
    with open(path) as f:
        params = yaml.safe_load(f)['/**']['ros__parameters']
    node = ros.labels_node
    for name, value in params.items():
        if name != 'threads':  # the tests run on one thread
            assert node.get_parameter(name).value == value, name
        assert node.describe_parameter(name).description, name


def test_runtime_parameters(ros):
    node = ros.labels_node
    assert not node.set_parameters([Parameter('goal', value='sofa')])[0].successful
    assert not node.set_parameters([Parameter('window_overlap', value=0.9)])[0].successful
    assert not node.set_parameters([Parameter('input_topic', value='/x')])[0].successful  # read-only
    assert node.set_parameters([Parameter('goal', value='Dining_Table')])[0].successful
    assert node.goal_text == 'dining-table'
    assert node.set_parameters([Parameter('likelihood_smoothing', value=1.5)])[0].successful
    assert node.completer.smoothing == 1.5
    assert node.set_parameters([Parameter('likelihood_smoothing', value=0.0)])[0].successful
    assert not node.set_parameters([Parameter('goal_gain_stat', value='median')])[0].successful
    # a batch with one bad value applies none of them
    assert not node.set_parameters_atomically([Parameter('likelihood_smoothing', value=2.5),
                                               Parameter('goal_gain_stat', value='median')]).successful
    assert node.completer.smoothing == 0.0
    assert node.set_parameters([Parameter('goal_gain_stat', value='max')])[0].successful
    assert node._guidance.weights.gain_stat == 'max'
    assert node.set_parameters([Parameter('goal_gain_stat', value='mean')])[0].successful
    assert node._guidance.weights.gain_stat == 'mean'
    # the default decoder is the shipped model's context decoder; false gives the paper's patch decoder
    assert node.completer.model.context is not None
    assert node.completer.model.use_context and node.diagnostics_values()['decoder'] == 'context'
    assert node.set_parameters([Parameter('context_decoder', value=False)])[0].successful
    assert not node.completer.model.use_context and node.diagnostics_values()['decoder'] == 'patch'
    assert node.set_parameters([Parameter('context_decoder', value=True)])[0].successful
    assert node.completer.model.use_context and node.diagnostics_values()['decoder'] == 'context'


def test_every_runtime_parameter_takes_effect(ros):
    """Each parameter a user may change on the running node (settings: runtime) reaches what it sets;
    the values are put back."""
    node = ros.labels_node
    runtime = {spec.name for spec in settings.SETTINGS if spec.runtime}
    assert runtime <= set(node._live_setters()), runtime - set(node._live_setters())
    changes = {'window_overlap': (0.5, lambda: node.completer.overlap),
               'goal_likelihood': ('marginal', lambda: node.completer.likelihood),
               'house_completion': (False, lambda: node.completer.house_completion),
               'robot_pose_timeout_s': (2.0, lambda: node._robot.timeout_s),
               'goal_pose_min_change_m': (1.5, lambda: node._guidance.min_change_m),
               'occupancy_free_thresh': (0.2, lambda: node._occupancy[0]),
               'occupancy_occupied_thresh': (0.7, lambda: node._occupancy[1]),
               'goal_gain_m': (9.0, lambda: node._guidance.weights.gain_m),
               'goal_commit_m': (1.0, lambda: node._guidance.weights.commit_m),
               'goal_guided_track_m': (5.0, lambda: node._guidance.weights.guided_m)}
    for name, (value, read) in changes.items():
        before = node.get_parameter(name).value
        assert read() == before != value, name
        assert node.set_parameters([Parameter(name, value=value)])[0].successful, name
        assert read() == value, name
        assert node.set_parameters([Parameter(name, value=before)])[0].successful, name
        assert read() == before, name


def test_explore_labels_bag(ros, bag_path, read_bag):
    rows = read_bag(bag_path('explore_labels.mcap'))
    done = ros.labels.play(rows)
    assert len(done) == 6
    assert [g for _, _, g in done] == ['chair'] * 3 + ['potted plant'] * 3  # changed mid-bag
    reference = MapCompleter(ros.model)
    for msgs, outs, goal in done:
        (msg,) = msgs.values()
        completed, likelihood = check_label_outputs(outs, msg)
        # the node gives exactly what the ROS-free pipeline gives (as the bag tool will)
        expected = reference.complete_label_msg(msg, parse_goal(goal, ros.model.layer_names))
        np.testing.assert_array_equal(completed, expected.labels)
        np.testing.assert_array_equal(likelihood, expected.goal_percent)


def test_explore_layers_bag(ros, bag_path, read_bag):
    rows = read_bag(bag_path('explore_layers.mcap'))
    done = ros.layers.play(rows)
    assert len(done) == 6
    topics = layer_topics(MAP_TOPIC, ros.model.layer_names)
    for msgs, outs, _ in done:
        ins = [msgs[t] for t in topics]
        for out in outs.values():
            assert_same_geometry(out, ins[0])
        for name, msg in zip(ros.model.layer_names, ins):
            seen = grid_values(msg)
            out = grid_values(outs[f'completed_map/{layer_topic_name(name)}'])
            np.testing.assert_array_equal(out[seen >= 0], seen[seen >= 0])
            assert out.min() >= 0 and out.max() <= 100
        likelihood = grid_values(outs['goal_likelihood'])
        assert likelihood.min() >= 0 and likelihood.max() <= 100


def test_large_odd_bag(ros, bag_path, read_bag):
    rows = read_bag(bag_path('large_odd.mcap'))
    assert any(r[0] == '/chatter' for r in rows)
    done = ros.labels.play(rows)
    assert len(done) == 3
    for msgs, outs, _ in done:
        (msg,) = msgs.values()
        assert (msg.info.width, msg.info.height) == (451, 317)
        check_label_outputs(outs, msg)


def test_goal_change_recompletes_with_new_likelihood(ros):
    _, labels, masks = explore_sequence(11, 224, 224)
    msg = label_grid(partial_labels(labels, masks[2]), (2000, 1))
    ros.labels.set_goal('chair')
    chair = ros.publish_map(msg)
    marks = ros.labels.marks()
    ros.labels.set_goal('bed')  # the node re-completes the latest map for the new goal
    bed = ros.labels.wait_outputs((2000, 1), marks)
    check_label_outputs(chair, msg)
    check_label_outputs(bed, msg)
    unobserved = grid_values(msg) == -1  # observed cells carry what was seen for either goal
    assert unobserved.any() and not np.array_equal(grid_values(chair['goal_likelihood'])[unobserved],
                                                   grid_values(bed['goal_likelihood'])[unobserved])


def test_service_returns_completed_map(ros):
    _, labels, masks = explore_sequence(12, 230, 210)
    msg = label_grid(partial_labels(labels, masks[3]), (3000, 5), resolution=0.06)
    ros.labels.set_goal('toilet')
    published = ros.publish_map(msg)
    client = ros.client.create_client(GetMap, 'fastmap/complete')
    try:
        assert client.wait_for_service(timeout_sec=TIMEOUT)
        marks = ros.labels.marks()
        response = call(client)
        assert_same_geometry(response.map, msg)
        np.testing.assert_array_equal(grid_values(response.map),
                                      grid_values(published['completed_map']))
        # ... and it published all outputs again
        again = ros.labels.wait_outputs((3000, 5), marks)
        assert_same_geometry(again['goal_likelihood'], msg)
    finally:
        ros.client.destroy_client(client)


def call(client, timeout=TIMEOUT):
    future = client.call_async(GetMap.Request())
    deadline = time.monotonic() + timeout
    while not future.done():
        assert time.monotonic() < deadline, 'service call timed out'
        time.sleep(0.01)
    return future.result()


def test_service_before_any_map_returns_empty_grid(ros):
    node = CompleterNode('completer_fresh', model=ros.model, context=ros.context, **ros_env.node_options(),
                         parameter_overrides=[Parameter('threads', value=1),
                                              Parameter('input_topic', value='fresh/in'),
                                              Parameter('goal_topic', value='fresh/goal'),
                                              Parameter('output_prefix', value='fresh')])
    ros.executor.add_node(node)
    client = ros.client.create_client(GetMap, 'fresh/complete')
    try:
        assert client.wait_for_service(timeout_sec=TIMEOUT)
        response = call(client)
        assert response.map.info.width == 0 and response.map.info.height == 0
        assert len(response.map.data) == 0
    finally:
        ros.client.destroy_client(client)
        ros.executor.remove_node(node)
        node.destroy_node()


def test_unknown_goal_keeps_previous_goal(ros):
    ros.labels.set_goal('sink')
    # (no NUL: a ROS string ends at the first NUL on the wire)
    for junk in ('sofa', 'chair, unicorn', 'x' * 300, 'bed\x07\x1b', 'floor'):
        start = ros.diag.mark()
        ros.labels.publisher(GOAL_TOPIC, String).publish(String(data=junk))
        s = ros.wait_status('completer', lambda s: s.level == DiagnosticStatus.WARN
                            and 'goal rejected' in s.message, start)
        assert values(s)['goal'] == 'sink'
    # still alive, still on the old goal
    _, labels, masks = explore_sequence(13, 224, 224)
    msg = label_grid(partial_labels(labels, masks[1]), (4000, 0))
    start = ros.diag.mark()
    check_label_outputs(ros.publish_map(msg), msg)
    s = ros.wait_status('completer', lambda s: s.level == DiagnosticStatus.OK, start)
    assert values(s)['goal'] == 'sink'


def test_bad_maps_do_not_kill_the_node(ros):
    pub = ros.labels.publisher(MAP_TOPIC, OccupancyGrid)
    short = label_grid(np.zeros((10, 10), np.int8), (5000, 0))
    short.data = short.data[:50]  # data length != width * height
    out_of_range = label_grid(np.full((10, 10), 42, np.int8), (5000, 1))
    zero_res = label_grid(np.zeros((10, 10), np.int8), (5000, 2))
    zero_res.info.resolution = 0.0
    seen = int(values(ros.wait_status('completer', lambda s: True, ros.diag.mark()))['bad_inputs'])
    for bad in (short, out_of_range, zero_res):
        start = ros.diag.mark()
        pub.publish(bad)
        s = ros.wait_status('completer', lambda s: s.level == DiagnosticStatus.WARN
                            and 'bad input' in s.message
                            and int(values(s)['bad_inputs']) > seen, start)
        seen = int(values(s)['bad_inputs'])
    _, labels, masks = explore_sequence(14, 100, 120)
    good = label_grid(partial_labels(labels, masks[0]), (5000, 3))
    start = ros.diag.mark()
    check_label_outputs(ros.publish_map(good), good)
    ros.wait_status('completer', lambda s: s.level == DiagnosticStatus.OK, start)


def test_worker_errors_are_reported_and_survived(ros, monkeypatch):
    completer = ros.labels_node.completer
    real = completer.complete_label_msg
    calls = []

    def fail_once(msg, goals=()):
        calls.append(stamp_of(msg))
        if len(calls) == 1:
            raise RuntimeError('injected failure')
        return real(msg, goals)
    monkeypatch.setattr(completer, 'complete_label_msg', fail_once)
    _, labels, masks = explore_sequence(16, 120, 100)
    first = label_grid(partial_labels(labels, masks[0]), (8000, 0))
    start = ros.diag.mark()
    ros.labels.publisher(MAP_TOPIC, OccupancyGrid).publish(first)
    s = ros.wait_status('completer', lambda s: s.level == DiagnosticStatus.ERROR, start)
    assert 'injected failure' in s.message
    second = label_grid(partial_labels(labels, masks[1]), (8000, 1))
    check_label_outputs(ros.publish_map(second), second)
    assert calls == [(8000, 0), (8000, 1)]


def test_incomplete_layer_sets_are_dropped(ros):
    """Layer grids are matched by stamp; a set that never completes is dropped, not mixed."""
    topics = layer_topics(MAP_TOPIC, ros.model.layer_names)
    layers, _, masks = explore_sequence(17, 150, 160)
    seen = np.where(masks[1][None], layers.astype(np.int8) * 100, -1).astype(np.int8)

    def grids(stamp):
        info = GridInfo(160, 150, 0.05, frame_id='map', stamp=stamp)
        return {t: fill_grid(OccupancyGrid(), info, v) for t, v in zip(topics, seen)}
    start = ros.diag.mark()
    partial = grids((7000, 0))
    for topic in topics[:5]:
        ros.layers.publisher(topic, OccupancyGrid).publish(partial[topic])
    full = grids((7000, 1))
    outs = ros.layers.publish_maps(full)
    for out in outs.values():
        assert_same_geometry(out, full[topics[0]])
    s = ros.wait_status('completer_layers',
                        lambda s: int(values(s)['layer_sets_incomplete']) >= 1, start)
    assert s.level == DiagnosticStatus.OK
    assert all(stamp_of(m) != (7000, 0) for m in ros.layers.outputs['completed_map'].msgs)


def test_latest_map_wins_and_every_map_is_counted(ros, monkeypatch):
    """The worker is held inside a slow completion (it waits for `release`) while four more maps
    arrive: the three older ones are dropped and counted, the newest is completed next, and no
    dropped map is ever completed. (No goal change here: that would add a re-completion.)"""
    node = ros.labels_node
    completer = node.completer
    real = completer.complete_label_msg
    started, release, calls = threading.Event(), threading.Event(), []

    def slow(msg, goals=()):
        calls.append(stamp_of(msg))
        if len(calls) == 1:
            started.set()
            assert release.wait(TIMEOUT), 'never released'
        return real(msg, goals)
    monkeypatch.setattr(completer, 'complete_label_msg', slow)
    pub = ros.labels.publisher(MAP_TOPIC, OccupancyGrid)
    before = node.diagnostics_values()
    _, labels, masks = explore_sequence(15, 224, 224, steps=5)
    msgs = [label_grid(partial_labels(labels, m), (6000, k)) for k, m in enumerate(masks)]
    marks = ros.labels.marks()
    pub.publish(msgs[0])
    assert started.wait(TIMEOUT), 'the first map never reached the worker'
    for msg in msgs[1:]:
        pub.publish(msg)
    # maps 1, 2, 3 each replace the waiting one: three drops, counted as they happen
    start = ros.diag.mark()
    dropped = int(before['maps_dropped']) + 3
    ros.wait_status('completer', lambda s: int(values(s)['maps_dropped']) == dropped
                    and values(s)['maps_completed'] == before['maps_completed'], start)
    release.set()
    check_label_outputs(ros.labels.wait_outputs((6000, 0), marks), msgs[0])
    check_label_outputs(ros.labels.wait_outputs((6000, 4), marks), msgs[-1])
    v = values(ros.wait_status('completer', lambda s: int(values(s)['maps_completed'])
                               == int(before['maps_completed']) + 2, start))
    assert calls == [(6000, 0), (6000, 4)]  # the newest map, not the first that waited
    assert int(v['maps_dropped']) == dropped
    published = {stamp_of(m) for m in ros.labels.outputs['completed_map'].msgs}
    assert not published & {(6000, 1), (6000, 2), (6000, 3)}
    assert {'latency_ms', 'model_ms', 'maps_completed', 'maps_dropped', 'model'} <= set(v)
    assert v['model'] == 'fastmap-default-4L256'  # the model card's name of the shipped model


def check_clean_exit(proc, code, owned):
    """Exit code 0, no traceback, stdout read to its end, the node's own Fast DDS segments gone."""
    output = proc.output
    assert code == 0, output
    assert 'Traceback' not in output and 'exception' not in output.lower(), output
    assert proc.proc.stdout.closed or proc.proc.stdout.read() == '', 'output not flushed'
    assert owned, 'the node made no shared memory segment: the check below proves nothing'
    assert not shm_left(owned), (owned, output)


def test_executable_logs_and_stops_cleanly_on_signals(tmp_path, model):
    """The installed completer: the startup line; on SIGINT / SIGTERM exit code 0, no traceback,
    and none of the Fast DDS shared memory segments it created left behind. (How fast it stops:
    benchmarks/load_node.py.)"""
    signals = (signal.SIGINT, signal.SIGTERM)
    procs = {sig: Process('completer', ['--ros-args', '-p', 'threads:=1', '-p', 'backend:=torch'],
                          tmp_path / sig.name) for sig in signals}
    try:
        for sig, proc in procs.items():
            line = proc.wait_line(STARTUP)
            assert f'model {model.name} ' in line
            assert 'MB' in line and 'params' in line and 'threads=1' in line
            inputs, outputs = proc.wait_line('inputs: '), proc.wait_line('outputs under ')
            assert f'{NS}/fastmap/semantic_map' in inputs and f'under {NS}/fastmap: completed_map,' in outputs
            assert f'{NS}/fastmap/goal' in inputs and f'{NS}/fastmap/complete' in outputs
            assert all(len(text) < 400 for text in (line, inputs, outputs, proc.wait_line('speed: ')))
        owned = {sig: own_shm_segments(proc.proc.pid) for sig, proc in procs.items()}
        codes = {sig: proc.stop(sig) for sig, proc in procs.items()}
        for sig, proc in procs.items():
            check_clean_exit(proc, codes[sig], owned[sig])
    finally:
        for proc in procs.values():
            proc.kill()


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far (/proc/<pid>/stat)."""
    with open(f'/proc/{pid}/stat') as f:
        fields = f.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def test_stop_during_a_long_completion_exits_cleanly(tmp_path):
    """A signal that arrives while a large map is being completed (1400 x 1400 cells, three goals,
    one thread: many seconds of work) ends the node with code 0, without a traceback and without
    its shared memory segments; the running completion is abandoned and said so in the log, its
    result never published. The signal goes once the node has spent CPU time on the map, so the
    map is being completed then, on a fast machine or a slow one."""
    proc = start_completer(tmp_path, 'threads:=1', 'backend:=torch', 'goal:=chair, bed, toilet')
    client = Client(proc.domain)
    try:
        labels = np.full((1400, 1400), -1, np.int8)
        labels[:, :700] = 1  # the left half observed floor, the right half unknown
        client.wait_connected(client.maps)
        idle = cpu_seconds(proc.proc.pid)
        client.maps.publish(fill_grid(OccupancyGrid(), GridInfo(1400, 1400, 0.05, frame_id='map'), labels))
        assert client.maps.wait_for_all_acked(Duration(seconds=TIMEOUT)), 'the node never took the map'
        deadline = time.monotonic() + TIMEOUT
        while cpu_seconds(proc.proc.pid) < idle + 1.0:  # an idle node spends next to nothing
            assert time.monotonic() < deadline and proc.proc.poll() is None, proc.output
            time.sleep(0.05)
        owned = own_shm_segments(proc.proc.pid)
        code = proc.stop(signal.SIGINT)
        assert client.inbox['completed_map'].mark() == 0, 'completed before the signal: needs more work'
        assert proc.output.rstrip().endswith('stopping during a completion; its result is discarded'), \
            proc.output
    finally:
        client.close()
        proc.kill()
    check_clean_exit(proc, code, owned)


def test_node_starts_on_torch_and_switches_to_a_backend_prepared_in_the_background(tmp_path, capfd):
    """backend:=onnx with no cached export: the node is up at once on torch (saying it prepares
    onnx), and switches once the child process has made the graph; diagnostics name the backend."""
    from model_fixtures import make_tiny_model
    path = make_tiny_model(tmp_path / 'tiny.safetensors')
    context = Context()
    rclpy.init(context=context)
    try:
        node = CompleterNode('completer_bg', context=context, **ros_env.node_options(), parameter_overrides=[
            Parameter('model_path', value=path), Parameter('backend', value='onnx'),
            Parameter('threads', value=1), Parameter('output_prefix', value='fastmap_bg')])
        try:
            assert node.completer.model.backend == 'torch'
            assert node.diagnostics_values()['backend'] == 'torch'
            # the line is logged after the switch: once it is there, the node runs on onnx
            err = wait_stderr(capfd, 'backend=onnx from now on', timeout=300)
            assert node.diagnostics_values()['backend'] == 'onnx'
            assert 'backend=torch (preparing onnx in the background)' in err
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def wait_stderr(capfd, text, timeout=TIMEOUT):
    """-> this process's stderr (rclpy logs there) up to the first line holding text."""
    err, deadline = '', time.monotonic() + timeout
    while text not in err:
        assert time.monotonic() < deadline, f'no {text!r} in {timeout} s:\n{err}'
        time.sleep(0.05)
        err += capfd.readouterr().err
    return err


def test_the_model_is_loaded_and_run_in_the_worker_thread(tmp_path, monkeypatch):
    """All multi-threaded torch work in one thread (see CompleterNode._start_worker): the completer
    is built in the worker thread, the maps are completed there, and a build that fails raises in
    the constructor without leaving the thread behind."""
    from model_fixtures import make_tiny_model
    import fastmap_ros.ros.completer_node as completer_node
    path = make_tiny_model(tmp_path / 'tiny.safetensors')
    threads = {}

    class Recording(MapCompleter):
        def __init__(self, *args, **kwargs):
            threads['built'] = threading.current_thread()
            super().__init__(*args, **kwargs)

        def complete_label_msg(self, *args, **kwargs):
            threads['ran'] = threading.current_thread()
            return super().complete_label_msg(*args, **kwargs)

    monkeypatch.setattr(completer_node, 'MapCompleter', Recording)
    context = Context()
    rclpy.init(context=context)
    try:
        overrides = [Parameter('model_path', value=path), Parameter('backend', value='torch'),
                     Parameter('threads', value=1), Parameter('output_prefix', value='fastmap_thread')]
        node = CompleterNode('completer_thread', context=context, **ros_env.node_options(),
                             parameter_overrides=overrides)
        executor = make_executor(context)
        executor.add_node(node)
        client = Node('fastmap_thread_client', context=context, **ros_env.node_options())
        executor.add_node(client)
        spin = threading.Thread(target=executor.spin, daemon=True)
        spin.start()
        try:
            assert threads['built'] is node._worker and node._worker is not threading.main_thread()
            _, labels, masks = explore_sequence(2, 64, 64)
            outs = BagPlayer(client, node, TIMEOUT).publish_maps(
                {MAP_TOPIC: label_grid(partial_labels(labels, masks[1]), (5, 0))})
            assert set(outs) == {'completed_map', 'goal_likelihood', 'completed_occupancy'}
            assert threads['ran'] is node._worker
        finally:
            executor.shutdown()
            node.destroy_node()
        before = set(threading.enumerate())
        with pytest.raises(ValueError, match='layer_names'):
            CompleterNode('completer_bad', context=context, **ros_env.node_options(), parameter_overrides=overrides + [
                Parameter('layer_names', value=['a', 'b'])])
        time.sleep(0.2)
        assert not [t for t in set(threading.enumerate()) - before if t.name == 'fastmap_worker']
    finally:
        rclpy.try_shutdown(context=context)


def test_a_model_load_that_hangs_fails_start_up_with_a_clear_error(monkeypatch):
    """The constructor waits for the worker's build with a timeout: a build that hangs gives a
    StartupTimeout naming the wait (main: one 'cannot start' line, exit 1), and the worker, once
    its build returns, ends without serving."""
    import fastmap_ros.ros.completer_node as completer_node
    release, entered = threading.Event(), threading.Event()

    def hanging(*args, **kwargs):
        entered.set()
        release.wait(60)
        return object()
    monkeypatch.setattr(completer_node, 'MapCompleter', hanging)
    monkeypatch.setattr(CompleterNode, 'STARTUP_TIMEOUT_S', 0.5)
    context = Context()
    rclpy.init(context=context)
    before = set(threading.enumerate())
    try:
        with pytest.raises(completer_node.StartupTimeout, match='did not load the model in 0.5 s'):
            CompleterNode('completer_hang', context=context, **ros_env.node_options(),
                          parameter_overrides=[Parameter('backend', value='torch')])
        assert entered.is_set()
        (worker,) = [t for t in set(threading.enumerate()) - before if t.name == 'fastmap_worker']
        release.set()
        worker.join(10)
        assert not worker.is_alive()
    finally:
        release.set()
        rclpy.try_shutdown(context=context)


def test_a_signal_between_the_shutdown_check_and_the_call_is_the_shutdown_asked_for(monkeypatch):
    """A SIGINT while main() ends can shut the context down inside rclpy.try_shutdown, between its
    ok() check and its call (RCLError "rcl_shutdown already called", seen once in a suite run): the
    node then exits 0; an error with the context still up is raised."""
    from fastmap_ros.ros import completer_node
    state = {'ok': True}

    def shut_under_the_call():
        state['ok'] = False
        raise RuntimeError('failed to shutdown: rcl_shutdown already called on the given context')

    monkeypatch.setattr(completer_node.rclpy, 'try_shutdown', shut_under_the_call)
    monkeypatch.setattr(completer_node.rclpy, 'ok', lambda: state['ok'])
    completer_node._try_shutdown()  # no error: the context is down, as asked

    def fails_with_the_context_up():
        raise RuntimeError('something else')

    monkeypatch.setattr(completer_node.rclpy, 'try_shutdown', fails_with_the_context_up)
    state['ok'] = True
    with pytest.raises(RuntimeError, match='something else'):
        completer_node._try_shutdown()

"""The completer node over DDS: in-process nodes (one shared model) fed from the bundled bags.

Three nodes run in one rclpy context, spun by one executor thread: `completer` (label input, the
defaults), `completer_layers` (layer input on /fastmap/semantic_map/<layer>, outputs under
/fastmap_layers, publish_layers) and a test client that replays bags and collects outputs.
"""
import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import OccupancyGrid
from nav_msgs.srv import GetMap
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from fastmap_ros.ros.completer_node import CompleterNode, make_executor
from fastmap_ros.tools.bag_player import BagPlayer, stamp_of, TopicLog
from fastmap_ros.completion.goals import parse_goal
from fastmap_ros.completion.completer import MapCompleter
from fastmap_ros.completion.topics import layer_topic_name, layer_topics
from fastmap_ros.model.synthetic_maps import explore_sequence, partial_labels
from msg_adapters import fill_grid, grid_info, grid_values, GridInfo

TIMEOUT = 30.0
STOP_S = 5.0  # the node must stop within 2 s of SIGINT / SIGTERM; generous margin for slow hosts
LATCHED = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
LAYERS_PREFIX = '/fastmap_layers'


def status(array, node_name):
    for s in array.status:
        if s.name == f'fastmap_ros: {node_name}':
            return s
    return None


def values(s):
    return {kv.key: kv.value for kv in s.values}


class Harness:
    def __init__(self, model):
        self.context = Context()
        rclpy.init(context=self.context)
        self.model = model
        self.labels_node = CompleterNode(
            'completer', model=model, context=self.context,
            parameter_overrides=[Parameter('threads', value=1)])
        self.layers_node = CompleterNode(
            'completer_layers', model=model, context=self.context,
            parameter_overrides=[Parameter('threads', value=1),
                                 Parameter('input_format', value='layers'),
                                 Parameter('output_prefix', value=LAYERS_PREFIX),
                                 Parameter('publish_layers', value=True)])
        self.client = Node('fastmap_test_client', context=self.context)
        self.executor = make_executor(self.context)
        for node in (self.labels_node, self.layers_node, self.client):
            self.executor.add_node(node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()
        self.labels = BagPlayer(self.client, self.labels_node, TIMEOUT)
        self.layers = BagPlayer(self.client, self.layers_node, TIMEOUT)
        self.layers_info = TopicLog(self.client, '/fastmap/layers', String, LATCHED)
        self.diag = TopicLog(self.client, '/diagnostics', DiagnosticArray,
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
        return self.labels.publish_maps({'/fastmap/semantic_map': msg})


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
    assert d['layers'] == list(ros.model.layer_names)
    assert d['labels']['floor'] == 1 and d['labels']['bottle'] == 16
    assert d['unknown'] == -1 and d['empty'] == 0


def test_params_file_lists_the_declared_defaults(ros):
    import yaml
    path = os.path.join(os.path.dirname(__file__), '..', 'params', 'completer.yaml')
    with open(path) as f:
        params = yaml.safe_load(f)['completer']['ros__parameters']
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
    # the default decoder is the shipped model's context decoder; false gives the paper's patch decoder
    assert node.completer.model.context is not None
    assert node.completer.model.use_context and node.diagnostics_values()['decoder'] == 'context'
    assert node.set_parameters([Parameter('context_decoder', value=False)])[0].successful
    assert not node.completer.model.use_context and node.diagnostics_values()['decoder'] == 'patch'
    assert node.set_parameters([Parameter('context_decoder', value=True)])[0].successful
    assert node.completer.model.use_context and node.diagnostics_values()['decoder'] == 'context'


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
    topics = layer_topics('/fastmap/semantic_map', ros.model.layer_names)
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
    assert not np.array_equal(grid_values(chair['goal_likelihood']),
                              grid_values(bed['goal_likelihood']))


def test_service_returns_completed_map(ros):
    _, labels, masks = explore_sequence(12, 230, 210)
    msg = label_grid(partial_labels(labels, masks[3]), (3000, 5), resolution=0.06)
    ros.labels.set_goal('toilet')
    published = ros.publish_map(msg)
    client = ros.client.create_client(GetMap, '/fastmap/complete')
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
    node = CompleterNode('completer_fresh', model=ros.model, context=ros.context,
                         parameter_overrides=[Parameter('threads', value=1),
                                              Parameter('input_topic', value='/fresh/in'),
                                              Parameter('goal_topic', value='/fresh/goal'),
                                              Parameter('output_prefix', value='/fresh')])
    ros.executor.add_node(node)
    client = ros.client.create_client(GetMap, '/fresh/complete')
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
        ros.labels.publisher('/fastmap/goal', String).publish(String(data=junk))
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
    pub = ros.labels.publisher('/fastmap/semantic_map', OccupancyGrid)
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
    ros.labels.publisher('/fastmap/semantic_map', OccupancyGrid).publish(first)
    s = ros.wait_status('completer', lambda s: s.level == DiagnosticStatus.ERROR, start)
    assert 'injected failure' in s.message
    second = label_grid(partial_labels(labels, masks[1]), (8000, 1))
    check_label_outputs(ros.publish_map(second), second)
    assert calls == [(8000, 0), (8000, 1)]


def test_incomplete_layer_sets_are_dropped(ros):
    """Layer grids are matched by stamp; a set that never completes is dropped, not mixed."""
    topics = layer_topics('/fastmap/semantic_map', ros.model.layer_names)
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


def test_latest_map_wins_and_every_map_is_counted(ros):
    """Maps published faster than the worker completes them: the last one is always completed,
    each one is either completed or counted as dropped. (No goal change here: that would add a
    re-completion.)"""
    pub = ros.labels.publisher('/fastmap/semantic_map', OccupancyGrid)
    start = ros.diag.mark()
    base = values(ros.wait_status('completer', lambda s: True, start))
    counted = int(base['maps_completed']) + int(base['maps_dropped'])
    _, labels, masks = explore_sequence(15, 224, 224, steps=4)
    msgs = [label_grid(partial_labels(labels, m), (6000, k)) for k, m in enumerate(masks)]
    marks = ros.labels.marks()
    for msg in msgs:
        pub.publish(msg)
    check_label_outputs(ros.labels.wait_outputs((6000, len(msgs) - 1), marks), msgs[-1])

    def all_counted(s):
        v = values(s)
        return int(v['maps_completed']) + int(v['maps_dropped']) >= counted + len(msgs)
    s = ros.wait_status('completer', all_counted)
    v = values(s)
    assert int(v['maps_completed']) + int(v['maps_dropped']) == counted + len(msgs)
    assert {'latency_ms', 'model_ms', 'maps_completed', 'maps_dropped', 'model'} <= set(v)
    assert v['model'] == ros.model.name


def shm_segments() -> set:
    return {name for name in os.listdir('/dev/shm') if 'fastrtps' in name}


def test_executable_logs_and_stops_cleanly_on_signals(tmp_path, model):
    """main(): the startup line; on SIGINT / SIGTERM it stops within STOP_S (a functional deadline,
    not a speed figure), with no traceback and no Fast DDS shared memory segment left behind."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(int(os.environ['ROS_DOMAIN_ID']) + 100),
               ROS_LOG_DIR=str(tmp_path), PYTHONUNBUFFERED='1')
    cmd = [sys.executable, '-m', 'fastmap_ros.ros.completer_node', '--ros-args', '-p', 'threads:=1']
    shm_before = shm_segments()
    procs = {sig: subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                   text=True) for sig in (signal.SIGINT, signal.SIGTERM)}
    lines = {sig: [] for sig in procs}
    sent, ended = {}, {}

    def read(sig, proc):
        lines[sig].extend(proc.stdout)
        proc.wait()
        ended[sig] = time.monotonic()
    readers = [threading.Thread(target=read, args=item, daemon=True) for item in procs.items()]
    for reader in readers:
        reader.start()
    try:
        for sig, proc in procs.items():
            deadline = time.monotonic() + 60.0
            while not any('model ' in line for line in lines[sig]):
                assert proc.poll() is None, ''.join(lines[sig])
                assert time.monotonic() < deadline, ''.join(lines[sig])
                time.sleep(0.05)
            line = next(line for line in lines[sig] if 'model ' in line)
            assert f'model {model.name} ' in line
            assert 'MB' in line and 'params' in line and 'threads=1' in line
            assert '/fastmap/semantic_map' in line and '/fastmap/completed_map' in line
            assert '/fastmap/goal' in line and '/fastmap/complete' in line
            sent[sig] = time.monotonic()
            proc.send_signal(sig)
        for reader in readers:
            reader.join(timeout=TIMEOUT)
        for sig, proc in procs.items():
            output = ''.join(lines[sig])
            assert proc.returncode == 0, output
            assert 'Traceback' not in output and 'exception' not in output.lower(), output
            stop_s = ended[sig] - sent[sig]
            print(f'{signal.Signals(sig).name}: stopped {stop_s:.2f} s after the signal')
            assert stop_s < STOP_S, output
        assert shm_segments() <= shm_before
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()


def test_stop_during_a_long_completion_is_prompt(tmp_path):
    """A signal that arrives while a large map is being completed (here 1400 x 1400 cells, three
    goals, one thread: many seconds of work) stops the node within STOP_S, without a traceback and
    without shared memory segments left; the running completion is abandoned and said so in the log."""
    domain = int(os.environ['ROS_DOMAIN_ID']) + 101
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_LOG_DIR=str(tmp_path), PYTHONUNBUFFERED='1')
    cmd = [sys.executable, '-m', 'fastmap_ros.ros.completer_node', '--ros-args', '-p', 'threads:=1',
           '-p', 'goal:=chair, bed, toilet']
    shm_before = shm_segments()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
    reader.start()
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    client = Node('fastmap_stop_test', context=context)
    completed = []
    executor = make_executor(context)
    executor.add_node(client)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        reliable = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
        pub = client.create_publisher(OccupancyGrid, '/fastmap/semantic_map', reliable)
        client.create_subscription(OccupancyGrid, '/fastmap/completed_map',
                                   lambda msg: completed.append(msg), LATCHED)
        deadline = time.monotonic() + 60.0
        while pub.get_subscription_count() < 1:
            assert proc.poll() is None and time.monotonic() < deadline, ''.join(lines)
            time.sleep(0.05)
        labels = np.full((1400, 1400), -1, np.int8)
        labels[:, :700] = 1  # the left half observed floor, the right half unknown
        pub.publish(fill_grid(OccupancyGrid(), GridInfo(1400, 1400, 0.05, frame_id='map'), labels))
        time.sleep(2.0)
        assert not completed, 'the large map was completed before the signal: the test needs more work'
        sent = time.monotonic()
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=TIMEOUT)
        stop_s = time.monotonic() - sent
        reader.join(timeout=5.0)
        output = ''.join(lines)
        print(f'stopped {stop_s:.2f} s after SIGINT during a completion')
        assert proc.returncode == 0, output
        assert 'Traceback' not in output, output
        assert 'stopping during a completion' in output, output
        assert stop_s < STOP_S, output
    finally:
        if proc.poll() is None:
            proc.kill()
        executor.shutdown(timeout_sec=2.0)
        spinner.join(timeout=5.0)
        client.destroy_node()
        rclpy.try_shutdown(context=context)
        context.destroy()  # this client's participant and its segments go now, not at collection
    assert shm_segments() <= shm_before  # neither the node nor this client left segments behind


def test_node_starts_on_torch_and_switches_to_a_backend_prepared_in_the_background(tmp_path, capfd):
    """backend:=onnx with no cached export: the node is up at once on torch (saying it prepares
    onnx), and switches once the child process has made the graph; diagnostics name the backend."""
    from model_fixtures import make_tiny_model
    path = make_tiny_model(tmp_path / 'tiny.safetensors')
    context = Context()
    rclpy.init(context=context)
    try:
        node = CompleterNode('completer_bg', context=context, parameter_overrides=[
            Parameter('model_path', value=path), Parameter('backend', value='onnx'),
            Parameter('threads', value=1), Parameter('output_prefix', value='/fastmap_bg')])
        try:
            assert node.completer.model.backend == 'torch'
            assert node.diagnostics_values()['backend'] == 'torch'
            deadline = time.monotonic() + 300
            while node.completer.model.backend != 'onnx' and time.monotonic() < deadline:
                time.sleep(0.2)
            assert node.diagnostics_values()['backend'] == 'onnx'
            time.sleep(0.2)
            err = capfd.readouterr().err
            assert 'backend=torch (preparing onnx in the background)' in err
            assert 'backend=onnx from now on' in err
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)

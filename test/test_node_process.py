"""The installed `completer` as a user meets it: lib/fastmap_ros/completer started as a child process
(from a directory with a decoy fastmap_ros/ source tree), fed and asked from this process over DDS,
both in the run's ROS namespace (node_process.NS; topic names here are relative to it)."""
import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from nav_msgs.msg import OccupancyGrid
from rclpy.node import NodeNameNonExistentError
from std_msgs.msg import String

import ros_env
from fastmap_ros.worlds.synthetic_maps import explore_sequence, partial_labels
from msg_adapters import fill_grid, grid_info, grid_values, GridInfo
from node_process import Client, fresh_domain, NS, Process, result_of, stamp_of, STARTUP, start_completer, TIMEOUT


def label_grid(labels, stamp, resolution=0.05):
    h, w = labels.shape
    origin = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    return fill_grid(OccupancyGrid(), GridInfo(w, h, resolution, origin, 'map', stamp), labels)


@pytest.fixture(scope='module')
def maps():
    """Partial label grids of one synthetic exploration, growing map by map."""
    _, labels, masks = explore_sequence(21, 224, 224)
    return [partial_labels(labels, m) for m in masks]


@pytest.fixture(scope='module')
def node(tmp_path_factory):
    """The installed completer with its defaults, once auto's background preparation (the run's
    export cache starts empty) has switched it, as a node on a prepared cache starts."""
    proc = start_completer(tmp_path_factory.mktemp('completer'))
    proc.wait_line('from now on', timeout=540)  # the child runs at low priority: slow on a loaded machine
    client = Client(proc.domain)
    yield proc, client
    client.close()
    proc.kill()


def check_completion(out, msg):
    assert stamp_of(out) == stamp_of(msg) and grid_info(out) == grid_info(msg)
    given, completed = grid_values(msg), grid_values(out)
    observed = given != -1
    np.testing.assert_array_equal(completed[observed], given[observed])
    assert (completed >= 0).all(), 'a completed map has no unknown cell'


def test_service_called_twenty_times_and_maps_go_on(node, maps):
    proc, client = node
    stamp = 100
    for i in range(3):
        stamp += 1
        check_completion(client.publish_map(label_grid(maps[i], (stamp, 0)))['completed_map'],
                         label_grid(maps[i], (stamp, 0)))
    for call in range(20):
        marks = client.marks()
        response = client.call()
        # the service answers with the latest map completed now, and publishes all outputs again
        assert stamp_of(response.map) == (stamp, 0)
        again = client.outputs_for((stamp, 0), marks)
        np.testing.assert_array_equal(grid_values(response.map), grid_values(again['completed_map']))
        stamp += 1
        msg = label_grid(maps[call % len(maps)], (stamp, 0))
        check_completion(client.publish_map(msg)['completed_map'], msg)
    assert 'Traceback' not in proc.output


def test_back_to_back_calls_and_calls_during_a_completion(node, maps):
    proc, client = node
    before = stamp_of(client.call().map)
    big = label_grid(np.kron(maps[-1], np.ones((4, 4), np.int8)), (500, 0))  # 896 x 896: a long completion
    marks = client.marks()
    client.wait_connected(client.maps)
    client.maps.publish(big)
    # calls back to back, made while the big map travels and is completed: every one is answered,
    # with the map completed before it or with the big one, until the big one is the answer
    responses = []
    while not responses or stamp_of(responses[-1].map) != (500, 0):
        assert len(responses) < 400, 'the big map never became the answer'
        futures = [client.call_async() for _ in range(3)]
        responses += [result_of(f) for f in futures]
    assert {stamp_of(r.map) for r in responses} <= {before, (500, 0)}
    assert all(r.map.info.width > 0 for r in responses)
    done = client.outputs_for((500, 0), marks)
    check_completion(done['completed_map'], big)
    msg = label_grid(maps[2], (501, 0))
    check_completion(client.publish_map(msg)['completed_map'], msg)


def test_goal_change_then_service(node, maps):
    proc, client = node
    msg = label_grid(maps[4], (600, 0))
    client.publish_map(msg)
    marks = client.marks()
    client.set_goal('bed')
    # the node completes the latest map again for the new goal
    client.outputs_for((600, 0), marks)
    proc.wait_line('goal: bed')
    response = client.call()
    assert stamp_of(response.map) == (600, 0)
    client.set_goal('')
    proc.wait_line('goal: none')


def test_after_a_rejected_map_the_service_says_its_answer_is_an_earlier_map(node, maps):
    """A map with labels out of range is dropped; the service then answers with the last valid map,
    stamped as that map, and logs that the latest was rejected; a valid map after it ends that."""
    proc, client = node
    good = label_grid(maps[3], (700, 0))
    client.publish_map(good)
    bad = label_grid(maps[3], (701, 0))
    bad.data = [100 if v == 1 else v for v in bad.data]  # a 0/100 occupancy grid on the label topic
    client.wait_connected(client.maps)
    client.maps.publish(bad)
    proc.wait_line('dropped a bad input map (stamp (701, 0))')
    assert stamp_of(client.call().map) == (700, 0)
    line = proc.wait_line('the latest map (stamp (701, 0)) was rejected')
    assert 'answered with the last valid map (stamp (700, 0))' in line, line
    client.publish_map(label_grid(maps[3], (702, 0)))
    assert stamp_of(client.call().map) == (702, 0)
    assert 'stamp (702, 0)) was rejected' not in proc.output


def test_service_before_any_map_returns_an_empty_grid_and_then_works(tmp_path, maps):
    proc = start_completer(tmp_path, 'backend:=torch', 'threads:=1')
    client = Client(proc.domain)
    try:
        response = client.call()
        assert response.map.info.width == 0 and len(response.map.data) == 0
        proc.wait_line('called before any valid map')
        msg = label_grid(maps[1], (7, 0))
        check_completion(client.publish_map(msg)['completed_map'], msg)
        assert stamp_of(client.call().map) == (7, 0)
    finally:
        client.close()
        code = proc.stop()
    assert code == 0, proc.output
    assert 'Traceback' not in proc.output


SYSTEM_TOPICS = {'/rosout', '/parameter_events'}  # every node's, at the root whatever its namespace


def node_graph(client, name='completer', timeout=30.0) -> dict:
    """-> {'publishers' | 'subscriptions' | 'services': [names]} of node `name` in the run's
    namespace, as the client discovers them, once its outputs and its service are seen (discovery is
    asynchronous: polled up to `timeout` s)."""
    node, deadline, graph = client.node, time.monotonic() + timeout, {}
    while time.monotonic() < deadline:
        try:
            graph = {'publishers': node.get_publisher_names_and_types_by_node(name, NS),
                     'subscriptions': node.get_subscriber_names_and_types_by_node(name, NS),
                     'services': node.get_service_names_and_types_by_node(name, NS)}
        except NodeNameNonExistentError:  # not discovered yet
            graph = {}
        graph = {kind: sorted(n for n, _ in entries) for kind, entries in graph.items()}
        if (f'{NS}/fastmap/completed_map' in graph.get('publishers', ())
                and f'{NS}/fastmap/complete' in graph.get('services', ())):
            return graph
        time.sleep(0.2)
    raise AssertionError(f'{NS}/{name} not discovered in {timeout} s: {graph}, nodes '
                         f'{node.get_node_names_and_namespaces()}')


def test_the_node_s_names_carry_the_run_s_namespace(node):
    """Tests isolate themselves: the child completer is in the run's namespace, so even a test run
    on the same domain would not meet it. Every topic it publishes or subscribes and every service
    it offers starts with the namespace (its /diagnostics too, remapped), none is at the bare
    /fastmap/..., and only the system topics stay at the root."""
    proc, client = node
    assert NS.startswith('/fastmap_test_') and NS.count('/') == 1
    graph = node_graph(client)
    assert f'{NS}/diagnostics' in graph['publishers'], graph
    assert f'{NS}/fastmap/semantic_map' in graph['subscriptions'], graph
    for kind, names in graph.items():
        assert not [n for n in names if n.startswith('/fastmap/')], (kind, names)
        assert not [n for n in names if not n.startswith(NS + '/') and n not in SYSTEM_TOPICS], (kind, names)
    assert ('completer', NS) in client.node.get_node_names_and_namespaces()
    assert not [t for t, _ in client.node.get_topic_names_and_types() if t.startswith('/fastmap/')]
    assert f'[{ros_env.logger_name("completer")}]' in proc.wait_line(STARTUP)


def test_sigint_after_service_use_exits_cleanly(node, maps):
    proc, client = node
    client.call()
    code = proc.stop()
    assert code == 0, proc.output
    assert 'Traceback' not in proc.output and 'shadowed' not in proc.output


def test_sigint_at_the_start_up_line_exits_cleanly(tmp_path):
    """SIGINT the moment the start-up line appears, while main() still sets up the executor (a
    signal there used to end in exit 1 or an RCLError traceback): exit code 0, no traceback."""
    proc = start_completer(tmp_path, 'backend:=torch', 'threads:=1')
    try:
        code = proc.stop(signal.SIGINT)
    finally:
        proc.kill()
    assert code == 0 and 'Traceback' not in proc.output and 'cannot start' not in proc.output, proc.output


def test_params_file_as_documented(tmp_path, maps):
    """--params-file params/completer.yaml (the README's command) starts the node as its defaults."""
    params = Path(__file__).resolve().parent.parent / 'params' / 'completer.yaml'
    proc = Process('completer', ['--ros-args', '--params-file', str(params), '-p', 'backend:=torch'], tmp_path)
    client = None
    try:
        line = proc.wait_line(STARTUP)
        assert 'decoder=context' in line and 'threads=2' in line and 'backend=torch' in line
        client = Client(proc.domain)
        msg = label_grid(maps[3], (9, 0))
        check_completion(client.publish_map(msg)['completed_map'], msg)
    finally:
        if client is not None:
            client.close()
        code = proc.stop()
    assert code == 0, proc.output


@pytest.mark.parametrize('param, text', [
    ('threads:=0', 'Parameter threads out of range. Min: 1, Max: 64'),
    ('backend:=gpu', "backend must be one of"),
    ('input_durability:=latched', 'input_durability must be one of'),
    ('window_overlap:=0.9', 'Parameter window_overlap out of range'),
    ('threads:=65', 'Parameter threads out of range. Min: 1, Max: 64'),
    ('input_format:=grid', 'input_format must be one of'),
    ('likelihood_smoothing:=20.5', 'Parameter likelihood_smoothing out of range'),
    ('max_cells:=0', 'Parameter max_cells out of range'),
    ('goal:=unicorn', 'unknown goal'),
    ('layer_names:=[floor, chair]', 'layer_names has 2 names, the model has 16 layers'),
])
def test_bad_startup_parameters_stop_with_one_clear_line(tmp_path, param, text):
    proc = Process('completer', ['--ros-args', '-p', param], tmp_path)
    code = proc.wait()
    assert code != 0
    assert text in proc.output and 'Traceback' not in proc.output, proc.output


README_LAYERS = ['floor', 'chair', 'couch', 'potted plant', 'bed', 'toilet', 'tv', 'dining-table', 'oven',
                 'sink', 'refrigerator', 'book', 'clock', 'vase', 'cup', 'bottle']


def status_of(array, name='completer'):
    """The status of the node `name` (below the run's namespace), named by its fully qualified name."""
    return next((s for s in array.status if s.name == f'fastmap_ros: {NS}/{name}'), None)


def diag_values(s):
    return {kv.key: kv.value for kv in s.values}


def test_latched_input_late_subscriber_diagnostics_goals_and_runtime_parameters(tmp_path, maps, model):
    """input_durability transient_local: a map published before the node started is completed;
    a subscriber that joins later gets the latched outputs, /fastmap/layers (with layer_names
    renamed) and /diagnostics; goal strings; parameters set over the SetParameters service (as
    `ros2 param set` does) change the completion exactly as the same settings do in-process.
    Any resolution: 7 cm cells here."""
    from fastmap_ros.completion.completer import MapCompleter
    domain = fresh_domain()
    early = Client(domain)
    msg = label_grid(maps[5], (42, 0), resolution=0.07)
    early.maps.publish(msg)  # nobody listens yet: only a transient_local subscription gets it
    names = ['seat' if n == 'chair' else n for n in README_LAYERS]
    proc = start_completer(tmp_path, 'threads:=1', 'backend:=torch', 'input_durability:=transient_local',
                           f'layer_names:=[{", ".join(repr(n) for n in names)}]', domain=domain)
    late = None
    try:
        check_completion(early.outputs_for((42, 0), {'completed_map': 0})['completed_map'], msg)
        late = Client(domain, diagnostics=True)
        first = late.outputs_for((42, 0), late.marks())
        check_completion(first['completed_map'], msg)
        assert json.loads(late.info.wait().data)['layers'] == names
        s = status_of(late.diag.wait(lambda a: status_of(a) is not None
                                     and int(diag_values(status_of(a))['maps_completed']) >= 1))
        v = diag_values(s)
        assert v['model'] == 'fastmap-default-4L256' and v['decoder'] == 'context' and v['backend'] == 'torch'
        # goal strings: case, space, underscore and hyphen insensitive; bad ones rejected, goal kept
        marks = late.marks()
        late.set_goal('Dining_Table, BED')
        proc.wait_line('goal: dining-table, bed')
        late.outputs_for((42, 0), marks)  # the latest map again, for the new goal
        late.set_goal('unicorn')
        rejected = proc.wait_line('goal rejected')
        assert 'seat' in rejected and 'keeping goal: dining-table, bed' in rejected
        # runtime parameters: one re-completion of the latest map with all four
        marks = late.marks()
        results = late.set_parameters('completer', window_overlap=0.5, likelihood_smoothing=2.0,
                                      context_decoder=False, goal='Seat')
        assert all(r.successful for r in results), results
        assert not late.set_parameters('completer', window_overlap=0.9)[0].successful
        out = late.outputs_for((42, 0), marks)
        proc.wait_line('goal: seat')
        use_context = model.use_context
        model.use_context = False
        try:
            want = MapCompleter(model, overlap=0.5, smoothing=2.0).complete_label_msg(msg, (1,))
        finally:
            model.use_context = use_context
        np.testing.assert_array_equal(grid_values(out['completed_map']), want.labels)
        np.testing.assert_array_equal(grid_values(out['goal_likelihood']), want.goal_percent)
        unobserved = grid_values(msg) == -1  # observed cells carry what was seen for either goal
        assert unobserved.any() and not np.array_equal(grid_values(out['goal_likelihood'])[unobserved],
                                                       grid_values(first['goal_likelihood'])[unobserved])
        late.diag.wait(lambda a: status_of(a) is not None and diag_values(status_of(a))['decoder'] == 'patch')
    finally:
        for client in (early, late):
            if client is not None:
                client.close()
        code = proc.stop()
    assert code == 0 and 'Traceback' not in proc.output, proc.output


def test_layer_input_with_layer_outputs(tmp_path):
    from fastmap_ros.completion.topics import layer_topics
    from fastmap_ros.worlds.synthetic_maps import partial_layer_percent
    layers, _, masks = explore_sequence(22, 120, 130)
    seen = partial_layer_percent(layers, masks[2])
    proc = start_completer(tmp_path, 'threads:=1', 'backend:=torch', 'input_format:=layers',
                           'publish_layers:=true')
    topics = layer_topics('fastmap/semantic_map', README_LAYERS)
    outputs = ['goal_likelihood'] + layer_topics('completed_map', README_LAYERS)
    client = Client(proc.domain, layer_inputs=topics, outputs=outputs)
    try:
        info = GridInfo(130, 120, 0.05, (1.0, -2.0, 0.0, 0.0, 0.0, 0.0, 1.0), 'map', (77, 5))
        grids = {t: fill_grid(OccupancyGrid(), info, v) for t, v in zip(topics, seen)}
        outs = client.publish_layer_set(grids, outputs)
        for name, layer in zip(layer_topics('completed_map', README_LAYERS), seen):
            out = grid_values(outs[name])
            assert grid_info(outs[name]) == grid_info(grids[topics[0]])
            np.testing.assert_array_equal(out[layer >= 0], layer[layer >= 0])
            assert out.min() >= 0 and out.max() <= 100
    finally:
        client.close()
        code = proc.stop()
    assert code == 0, proc.output


def bag_outputs(path):
    from rosbags.rosbag2 import Reader
    from fastmap_ros.offline.bag_io import deserialize, GRID_TYPE
    with Reader(path) as reader:
        return {(c.topic, t): deserialize(bytes(raw), GRID_TYPE) for c, t, raw in reader.messages()
                if c.topic.startswith('/fastmap/')}, reader


def test_installed_bag_tool_decoders_topic_and_storages(tmp_path, maps, model, make_bags):
    """lib/fastmap_ros/bag_complete: the shipped model's default (context) decoder and
    --patch-decoder, a map topic of its own (--topic), mcap and sqlite3 output: each output equals
    the in-process completion of the same map with the same decoder."""
    from rosbags.rosbag2 import Writer
    from fastmap_ros.completion.completer import MapCompleter
    src = tmp_path / 'in'
    small = [m[60:140, 50:150] for m in maps[2:4]]
    with Writer(src, version=9) as writer:
        conn = writer.add_connection('/robot/map', 'nav_msgs/msg/OccupancyGrid', typestore=make_bags.TS)
        for k, labels in enumerate(small):
            info = GridInfo(100, 80, 0.05, frame_id='map', stamp=(10 + k, 0))
            writer.write(conn, (10 + k) * 10**9, make_bags.grid_cdr(info, labels))
    runs = {'context': ('out_context', '--storage', 'sqlite3'),
            'patch': ('out_patch.mcap', '--patch-decoder', '--storage', 'mcap')}
    procs = {name: Process('bag_complete', [str(src), str(tmp_path / out), '--topic', '/robot/map', *rest,
                                            '--threads', '1', '--backend', 'torch', '--no-progress'],
                           tmp_path / f'cwd_{name}') for name, (out, *rest) in runs.items()}
    for name, proc in procs.items():
        assert proc.wait(timeout=300) == 0, proc.output
        assert 'Traceback' not in proc.output and '2 maps completed' in proc.output, proc.output
    assert (tmp_path / 'out_context' / 'metadata.yaml').is_file()
    assert list((tmp_path / 'out_context').glob('*.db3'))
    use_context = model.use_context
    try:
        for name, (out, *_) in runs.items():
            got, _ = bag_outputs(tmp_path / out)
            model.use_context = name == 'context'
            completer = MapCompleter(model)
            for k, labels in enumerate(small):
                want = completer.complete_labels(labels, GridInfo(100, 80, 0.05), ())
                np.testing.assert_array_equal(
                    grid_values(got['/fastmap/completed_map', (10 + k) * 10**9]), want.labels)
    finally:
        model.use_context = use_context
    context, _ = bag_outputs(tmp_path / 'out_context')
    patch, _ = bag_outputs(tmp_path / 'out_patch.mcap')
    assert any(not np.array_equal(grid_values(context[key]), grid_values(patch[key])) for key in context)


def _warns(s, count) -> bool:
    return (s is not None and s.level == DiagnosticStatus.WARN and 'bad input' in s.message
            and int(diag_values(s)['bad_inputs']) >= count)


def completes_and_is_ok(client, msg):
    """msg is completed, and the node's diagnostics say OK after it."""
    start = client.diag.mark()
    check_completion(client.publish_map(msg)['completed_map'], msg)
    client.diag.wait(lambda a: status_of(a) is not None and status_of(a).level == DiagnosticStatus.OK, start)


def test_bad_maps_to_the_installed_node_log_a_line_and_warn(tmp_path, maps):
    """README, Behaviour: a short map (data length) and one with labels out of -1..16 each give a
    log line naming the problem and a diagnostics WARN; the node then completes a good map."""
    proc = start_completer(tmp_path, 'backend:=torch', 'threads:=1')
    client = Client(proc.domain, diagnostics=True)
    try:
        short = label_grid(np.zeros((10, 10), np.int8), (71, 0))
        short.data = short.data[:50]
        out_of_range = label_grid(np.full((10, 10), 42, np.int8), (72, 0))
        client.wait_connected(client.maps)
        for k, (bad, words) in enumerate(((short, ('data', '50', '100')), (out_of_range, ('42',)))):
            start = client.diag.mark()
            client.maps.publish(bad)
            s = status_of(client.diag.wait(lambda a: _warns(status_of(a), k + 1), start))
            line = proc.wait_line(f'stamp {stamp_of(bad)}')
            assert 'WARN' in line and 'dropped a bad input map' in line, line
            assert all(w in line for w in words) and all(w in s.message for w in words), (line, s.message)
        completes_and_is_ok(client, label_grid(maps[3], (73, 0)))
    finally:
        client.close()
        code = proc.stop()
    assert code == 0 and 'Traceback' not in proc.output, proc.output


def test_the_installed_node_says_when_it_cannot_keep_up(tmp_path, maps):
    """Issue 23, item 8: the start-up line gives the rate of a 224 x 224 map with a goal on this CPU;
    maps that come faster than the node completes them give a diagnostics WARN with both rates,
    and the node is OK again once the stream slows down."""
    proc = start_completer(tmp_path, 'backend:=torch', 'threads:=1', 'goal:=chair')
    client = Client(proc.domain, diagnostics=True)
    try:
        proc.wait_line(STARTUP)
        line = proc.wait_line('speed: ')
        assert 'one 224 x 224 map with a goal takes' in line and 'maps/s' in line, line
        big = np.kron(maps[-1], np.ones((6, 6), np.int8))  # 1344 x 1344: 36 windows a map, on any CPU slow
        client.wait_connected(client.maps)
        start = client.diag.mark()

        def behind(a):
            s = status_of(a)
            return s is not None and s.level == DiagnosticStatus.WARN and 'cannot keep up' in s.message

        deadline = time.monotonic() + TIMEOUT
        stamp = 900
        while not any(behind(a) for a in list(client.diag.msgs[start:])):  # 20 maps/s until the node says so
            assert time.monotonic() < deadline, 'no diagnostics WARN while maps came faster than completed'
            stamp += 1
            client.maps.publish(label_grid(big, (stamp, 0)))
            time.sleep(0.05)
        s = status_of(client.diag.wait(behind, start))
        values = diag_values(s)
        assert float(values['max_rate_hz']) < float(values['input_rate_hz']), values
        assert 'cannot keep up' in proc.wait_line('cannot keep up')
        time.sleep(6.0)  # the stream stopped: one map now comes at a rate the node serves
        completes_and_is_ok(client, label_grid(maps[3], (990, 0)))
    finally:
        client.close()
        code = proc.stop()
    assert code == 0 and 'Traceback' not in proc.output, proc.output


def _children(pid: int) -> list:
    """Pids of the running (not zombie) child processes of pid."""
    out = []
    for entry in os.listdir('/proc'):
        if entry.isdigit():
            try:
                with open(f'/proc/{entry}/stat') as f:
                    fields = f.read().rsplit(')', 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid and fields[0] != 'Z':
                out.append(int(entry))
    return out


def _running(pid: int) -> bool:
    try:
        with open(f'/proc/{pid}/stat') as f:
            return f.read().rsplit(')', 1)[1].split()[0] != 'Z'
    except OSError:
        return False


def test_sigint_during_an_auto_export_leaves_no_child_process(tmp_path):
    """backend auto with nothing cached (this test's own export cache): the node serves on torch
    while a child process exports and measures; SIGINT then ends the node with code 0 and the
    child with it."""
    proc = start_completer(tmp_path, 'threads:=1')
    try:
        assert 'preparing auto in the background' in proc.wait_line(STARTUP)
        deadline = time.monotonic() + TIMEOUT
        while not (kids := [k for k in _children(proc.proc.pid) if 'fastmap_ros.runtime.prepare' in
                            Path(f'/proc/{k}/cmdline').read_bytes().decode(errors='replace')]):
            assert time.monotonic() < deadline and proc.proc.poll() is None, proc.output
            time.sleep(0.05)
        code = proc.stop(signal.SIGINT)
    finally:
        proc.kill()
    assert code == 0 and 'Traceback' not in proc.output, proc.output
    assert 'backend=' not in proc.output.split('preparing auto in the background', 1)[1], 'finished first'
    deadline = time.monotonic() + 10
    while any(_running(k) for k in kids) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(_running(k) for k in kids), 'the export child outlived the node'


def test_a_latched_goal_sent_before_the_node_started_is_taken(tmp_path, maps):
    """goal_durability transient_local: a goal a latched publisher sent before the node subscribed
    reaches it (the start-up line names the durability); the next map is completed for it."""
    domain = fresh_domain()
    early = Client(domain)
    try:
        early.goals.publish(String(data='bed'))  # nobody subscribes yet: only a latched goal arrives
        proc = start_completer(tmp_path, 'threads:=1', 'backend:=torch', 'goal_durability:=transient_local',
                               domain=domain)
        try:
            proc.wait_line(STARTUP)
            line = proc.wait_line('inputs: ')
            assert '(transient_local; now' in line, line
            assert 'goal: bed' in proc.wait_line('goal: ')
            msg = label_grid(maps[2], (31, 0))
            out = early.publish_map(msg)
            unobserved = grid_values(msg) == -1
            assert unobserved.any() and grid_values(out['goal_likelihood'])[unobserved].max() > 0
        finally:
            code = proc.stop()
    finally:
        early.close()
    assert code == 0 and 'Traceback' not in proc.output, proc.output

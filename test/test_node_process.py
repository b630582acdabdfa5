"""The installed `completer` as a user meets it: lib/fastmap_ros/completer started as a child process
(from a directory with a decoy fastmap_ros/ source tree), fed and asked from this process over DDS."""
from pathlib import Path

import numpy as np
import pytest
from nav_msgs.msg import OccupancyGrid

from fastmap_ros.model.synthetic_maps import explore_sequence, partial_labels
from msg_adapters import fill_grid, grid_info, grid_values, GridInfo
from node_process import Client, Process, result_of, stamp_of, start_completer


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
    """The installed completer with its defaults (backend auto prepares ONNX Runtime meanwhile)."""
    proc = start_completer(tmp_path_factory.mktemp('completer'))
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


def test_sigint_after_service_use_exits_cleanly(node, maps):
    proc, client = node
    client.call()
    code = proc.stop()
    assert code == 0, proc.output
    assert 'Traceback' not in proc.output and 'shadowed' not in proc.output


def test_params_file_as_documented(tmp_path, maps):
    """--params-file params/completer.yaml (the README's command) starts the node as its defaults."""
    params = Path(__file__).resolve().parent.parent / 'params' / 'completer.yaml'
    proc = Process('completer', ['--ros-args', '--params-file', str(params), '-p', 'backend:=torch'], tmp_path)
    client = None
    try:
        line = proc.wait_line('model ')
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
])
def test_bad_startup_parameters_stop_with_one_clear_line(tmp_path, param, text):
    proc = Process('completer', ['--ros-args', '-p', param], tmp_path)
    code = proc.wait()
    assert code != 0
    assert text in proc.output and 'Traceback' not in proc.output, proc.output

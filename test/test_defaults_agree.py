"""One default everywhere: the installed node, `predict` and the installed bag tool, each with its
defaults, give the same completed map for the same partial map and goal. `backend: auto` measures
the backends on the machine it runs on, and under load its decision is not cached (each tool would
measure again and may choose another: torch-bf16 differs from torch in a few cells), so the other two
tools are given the backend the node chose; every other setting is each tool's default."""
import re
import subprocess
import sys

import numpy as np
from nav_msgs.msg import OccupancyGrid
from rosbags.typesys import get_typestore, Stores

from fastmap_ros.worlds.synthetic_maps import explore_sequence, partial_labels
from msg_adapters import fill_grid, grid_values, GridInfo, labels_to_layers, layers_to_labels
from node_process import child_env, Client, decoy_dir, Process, stamp_of, STARTUP

GOAL, GOAL_INDEX = 'couch', 2
ORIGIN = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
T0 = 1_700_000_000 * 10**9


def test_node_predict_and_bag_tool_agree_with_their_defaults(tmp_path, make_bags, read_bag):
    _, labels, masks = explore_sequence(8, 224, 224)
    partial = partial_labels(labels, masks[2])
    info = GridInfo(224, 224, 0.05, ORIGIN, 'map', (T0 // 10**9, 0))
    msg = fill_grid(OccupancyGrid(), info, partial)

    # the node, as installed, once its default backend is ready
    node = Process('completer', [], tmp_path / 'node')
    client = None
    try:
        started = node.wait_line(STARTUP)
        backend = re.search(r'backend=([\w-]+)', started).group(1)
        if 'preparing' in started:
            backend = re.search(r'backend=([\w-]+) from now on', node.wait_line('from now on', timeout=900)).group(1)
        assert 'decoder=context' in started
        client = Client(node.domain)
        client.set_goal(GOAL)
        node.wait_line(f'goal: {GOAL}')
        outs = client.publish_map(msg)
        from_node = grid_values(outs['completed_map'])
        likelihood_node = grid_values(outs['goal_likelihood'])
    finally:
        if client is not None:
            client.close()
        node.stop()
    assert 'Traceback' not in node.output

    # predict, run as installed (from a directory with a decoy source tree)
    layers, observed = labels_to_layers(partial, 16)
    np.savez(tmp_path / 'x.npz', layers=layers.astype(np.uint8)[None], observed=observed[None],
             goal=np.array([GOAL_INDEX], np.int16))
    cwd = decoy_dir(tmp_path / 'predict')
    r = subprocess.run([sys.executable, '-P', '-m', 'fastmap_ros', 'predict', '--input', str(tmp_path / 'x.npz'),
                        '--output', str(tmp_path / 'y.npz'), '--backend', backend], cwd=cwd, env=child_env(cwd, '0'),
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    with np.load(tmp_path / 'y.npz') as y:
        probs = y['layers'][0].astype(np.float32)
    from_predict = np.where(observed, partial, layers_to_labels(probs, threshold=0.5))

    # the bag tool, as installed
    bags = make_bags
    rows = [(bags.GOAL_TOPIC, bags.STRING_TYPE, T0 - 1000, bags.string_cdr(GOAL)),
            (bags.MAP_TOPIC, bags.GRID_TYPE, T0, bags.grid_cdr(info, partial))]
    bags.write_bag(tmp_path / 'in.mcap', rows)
    tool = Process('bag_complete', [str(tmp_path / 'in.mcap'), str(tmp_path / 'out.mcap'), '--no-progress',
                                    '--backend', backend],
                   tmp_path / 'bag')
    assert tool.wait(timeout=900) == 0, tool.output
    store = get_typestore(Stores.ROS2_JAZZY)
    done = [store.deserialize_cdr(raw, msgtype) for topic, msgtype, _, raw in read_bag(tmp_path / 'out.mcap')
            if topic == '/fastmap/completed_map']
    assert len(done) == 1 and stamp_of(done[0]) == info.stamp
    from_bag = np.asarray(done[0].data, np.int8).reshape(224, 224)
    (likelihood_bag,) = [np.asarray(store.deserialize_cdr(raw, msgtype).data, np.int8).reshape(224, 224)
                         for topic, msgtype, _, raw in read_bag(tmp_path / 'out.mcap')
                         if topic == '/fastmap/goal_likelihood']

    # predict writes float16 probabilities (the contract allows it): a cell within float16's step of
    # the 0.5 threshold may round to the other side there, and nowhere else may differ
    near_threshold = (np.abs(probs - 0.5) <= 2.0 ** -11).any(0)  # float16's step at 0.5 is 2^-11
    assert near_threshold.mean() < 0.01
    np.testing.assert_array_equal(from_node[~near_threshold], from_predict[~near_threshold])
    np.testing.assert_array_equal(from_node, from_bag)
    # the goal likelihood (the shipped house-scale prior) as well
    np.testing.assert_array_equal(likelihood_node, likelihood_bag)
    assert likelihood_node[~observed].max() > 0
    assert (from_node[~observed] != 0).any(), 'the completion adds something to the unknown part'

"""Offline bag completion (fastmap_ros.offline.bag_complete): outputs equal MapCompleter's for the same map
and goal, whatever the batch size; IN is copied unchanged; OUT appears only when complete."""
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import get_types_from_msg, get_typestore, Stores

from fastmap_ros.offline import bag_complete
from fastmap_ros.offline.bag_io import deserialize, empty_grid, GRID_TYPE, serialize, STRING_TYPE
from fastmap_ros.runtime.inference import FastMap
from fastmap_ros.completion.completer import MapCompleter
from fastmap_ros.completion.topics import layer_topics
from fastmap_ros.worlds.synthetic_maps import explore_sequence, partial_labels
from fastmap_ros.offline.batching import BatchCompleter
from fastmap_ros.offline.goal_timeline import GoalTimeline
from model_fixtures import make_tiny_model
from node_process import decoy_dir, executable, sigint_default
from node_replay import replay_through_node
from msg_adapters import grid_info, grid_values, GridInfo

ROOT = Path(__file__).resolve().parent.parent
MAP, GOAL = '/fastmap/semantic_map', '/fastmap/goal'
T0 = 1_700_000_000 * 10**9
OUT_TOPICS = ('/fastmap/completed_map', '/fastmap/goal_likelihood')


@pytest.fixture(scope='module')
def tiny_path(tmp_path_factory):
    return make_tiny_model(tmp_path_factory.mktemp('model') / 'tiny.safetensors')


@pytest.fixture(scope='module')
def completer(tiny_path):
    return MapCompleter(FastMap(tiny_path, threads=1))


def run(tiny_path, capsys, *args):
    rc = bag_complete.main([str(a) for a in args]
                           + ['--model', tiny_path, '--threads', '1', '--backend', 'torch', '--no-progress'])
    out, err = capsys.readouterr()
    return rc, out, err


def read(path):
    """[(topic, msgtype, log time, raw bytes)] and {topic: connection} of a bag."""
    with Reader(path) as reader:
        msgs = [(c.topic, c.msgtype, t, bytes(raw)) for c, t, raw in reader.messages()]
        return msgs, {c.topic: c for c in reader.connections}


@pytest.fixture
def grid_raw(make_bags):
    def raw(labels, ns, frame='map'):
        info = GridInfo(labels.shape[1], labels.shape[0], 0.05, (-1.0, 2.0, 0.0, 0, 0, 0, 1),
                        frame, (ns // 10**9, ns % 10**9))
        return make_bags.grid_cdr(info, labels)
    return raw


def expected(completer, msgs, goal_of, publish_layers=False, layers=False):
    """{(topic, log time): raw} that MapCompleter gives for the input maps of a bag."""
    completer.publish_layers = publish_layers
    names = completer.layer_names
    out = {}
    index = {topic: i for i, topic in enumerate(layer_topics(MAP, names))} if layers else {MAP: 0}
    inputs = [(t, index[topic], deserialize(raw, GRID_TYPE)) for topic, _, t, raw in msgs
              if topic in index]
    if layers:  # a set is complete at its last layer's log time
        sets = {}
        for t, i, msg in inputs:
            stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
            sets.setdefault(stamp, []).append((t, i, msg))
        jobs = [(max(t for t, _, _ in group), [m for _, _, m in sorted(group, key=lambda g: g[1])])
                for group in sets.values()]
    else:
        jobs = [(t, msg) for t, _, msg in inputs]
    for t, payload in jobs:
        goals = goal_of(t)
        result = (completer.complete_layer_msgs(payload, goals) if layers
                  else completer.complete_label_msg(payload, goals))
        for name, msg in result.messages(empty_grid, names).items():
            out['/fastmap/' + name, t] = serialize(msg)
    completer.publish_layers = False
    return out


def outputs(msgs):
    return {(topic, t): raw for topic, _, t, raw in msgs if topic.startswith('/fastmap/completed')
            or topic == '/fastmap/goal_likelihood'}


def assert_grids_close(a, b, labels):
    """Two OccupancyGrids of one completion equal in header and geometry, and in values to float
    rounding: batches of other sizes (the windows of several maps in one model call, or one window
    per call) run other float32 kernels, so a label may flip where a probability sits on a threshold
    and a percent may round the other way."""
    assert grid_info(a) == grid_info(b)
    va, vb = grid_values(a).astype(int), grid_values(b).astype(int)
    if labels:
        assert ((va == -1) == (vb == -1)).all() and np.mean(va != vb) < 1e-3
    else:
        assert np.abs(va - vb).max() <= 1


def assert_same_outputs(got, want):
    """{(topic, log time): raw grid} of two runs: the same messages, equal to float rounding."""
    assert got.keys() == want.keys()
    for key, raw in want.items():
        if got[key] != raw:
            a, b = deserialize(got[key], GRID_TYPE), deserialize(raw, GRID_TYPE)
            assert a.info.map_load_time == b.info.map_load_time
            assert_grids_close(a, b, labels=key[0] == '/fastmap/completed_map')


def explore_goal(t):
    """Goals of the explore_* bags (make_bags.GOALS): chair from 0.5 s, Potted Plant from 3.5 s."""
    return (3,) if t >= T0 + 35 * 10**8 else (1,) if t >= T0 + 5 * 10**8 else ()


def assert_copied(in_path, out_path):
    """Every message of IN is in OUT unchanged, on a connection like IN's."""
    src, src_conns = read(in_path)
    dst, dst_conns = read(out_path)
    copied = [m for m in dst if m[0] in src_conns]
    assert sorted(copied) == sorted(src)
    for topic, conn in src_conns.items():
        other = dst_conns[topic]
        assert (other.msgtype, other.msgdef, other.ext) == (conn.msgtype, conn.msgdef, conn.ext)
        assert other.msgcount == conn.msgcount
        # what the storage carries: sqlite3 a type hash, mcap none (its schemas are the msgdef above)
        assert other.digest == conn.digest


def qos(durability=QosDurability.VOLATILE, reliability=QosReliability.RELIABLE, depth=1):
    zero = QosTime(0, 0)
    return Qos(QosHistory.KEEP_LAST, depth, reliability, durability, zero, zero,
               QosLiveliness.AUTOMATIC, zero, False)


def write_bag(path, messages, store, plugin=StoragePlugin.MCAP, version=9, qos_of=None):
    """messages: (topic, msgtype, log time, raw) -> a rosbag2 directory at path; any type of
    `store`, any rosbag2 version, per-topic QoS."""
    with Writer(path, version=version, storage_plugin=plugin) as writer:
        conns = {}
        for topic, msgtype, t, raw in sorted(messages, key=lambda m: m[2]):
            if topic not in conns:
                conns[topic] = writer.add_connection(
                    topic, msgtype, typestore=store,
                    offered_qos_profiles=[(qos_of or {}).get(topic, qos())])
            writer.write(conns[topic], t, raw)
    return path


def test_labels_mcap_equal_map_completer_and_follow_goal(tiny_path, completer, capsys, tmp_path,
                                                         bag_path):
    src = bag_path('explore_labels.mcap')
    rc, out, err = run(tiny_path, capsys, src, tmp_path / 'out.mcap', '--batch', 4)
    assert rc == 0, err
    assert '6 maps completed' in out
    msgs, conns = read(tmp_path / 'out.mcap')
    got = outputs(msgs)
    want = expected(completer, read(src)[0], explore_goal)
    assert len(got) == 12
    assert_same_outputs(got, want)
    # the goal changes mid-bag, and so does the likelihood: completing with the old goal differs
    late = [t for topic, _, t, _ in msgs if topic == MAP][-1]
    (late_map,) = [m for m in read(src)[0] if m[2] == late]
    stale = expected(completer, [late_map], lambda t: (1,))
    unobserved = grid_values(deserialize(late_map[3], GRID_TYPE)) == -1  # observed cells: what was seen
    assert unobserved.any() and not np.array_equal(
        grid_values(deserialize(stale['/fastmap/goal_likelihood', late], GRID_TYPE))[unobserved],
        grid_values(deserialize(got['/fastmap/goal_likelihood', late], GRID_TYPE))[unobserved])
    # stamped like the input, written at its log time, latched QoS
    for (topic, t), raw in got.items():
        msg = deserialize(raw, GRID_TYPE)
        assert (msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec, msg.header.frame_id) == \
            (t, 'map')
        assert msg.info.map_load_time.sec * 10**9 + msg.info.map_load_time.nanosec == t
    for topic in OUT_TOPICS:
        (profile,) = conns[topic].ext.offered_qos_profiles
        assert profile.durability == QosDurability.TRANSIENT_LOCAL
        assert profile.reliability == QosReliability.RELIABLE
    assert_copied(src, tmp_path / 'out.mcap')


def test_batch_sizes_give_identical_bags(tiny_path, capsys, tmp_path, bag_path):
    src = bag_path('large_odd.mcap')  # 3 maps of 451 x 317 at 7 cm: 12 windows each
    runs = {}
    for batch in (1, 3):
        rc, _, err = run(tiny_path, capsys, src, tmp_path / f'b{batch}.mcap', '--batch', batch,
                         '--publish-layers')
        assert rc == 0, err
        runs[batch] = outputs(read(tmp_path / f'b{batch}.mcap')[0])
    assert len(runs[1]) == 3 * 18
    assert_same_outputs(runs[3], runs[1])


def test_batch_completer_equals_single_calls(completer):
    """Maps of different sizes, goals and none (unconditional model calls) in one batch, with
    model calls split into chunks of a few windows."""
    layers, labels, masks = explore_sequence(2, 300, 260, 0.05, steps=4)
    maps = [partial_labels(labels, m) for m in masks]
    maps.append(partial_labels(labels[:150, :200], masks[1][:150, :200]))
    goals = [(1,), (), (2, 5), (4,), ()]
    infos = [GridInfo(m.shape[1], m.shape[0], 0.05 if k != 2 else 0.04) for k, m in enumerate(maps)]
    single = [completer.complete_labels(m, info, g) for m, info, g in zip(maps, infos, goals)]
    with BatchCompleter(completer, batch=4, max_windows=3) as batcher:
        jobs = [lambda c, m=m, info=info, g=g: c.complete_labels(m, info, g)
                for m, info, g in zip(maps, infos, goals)]
        jobs.append(lambda c: c.complete_labels(np.full((4, 4), 99, np.int8), GridInfo(4, 4, 0.05)))
        batched = batcher.complete_many(jobs)
    assert isinstance(batched[-1], ValueError)  # a bad map fails alone
    for a, b in zip(single, batched[:-1]):  # other batch sizes: equal to float rounding
        assert np.mean(a.labels != b.labels) < 1e-3
        assert np.abs(a.goal_percent.astype(int) - b.goal_percent).max() <= 1
    assert not np.array_equal(single[0].labels, single[3].labels)  # a mix-up would show


def test_sqlite3_directory_both_ways(tiny_path, completer, capsys, tmp_path, bag_path):
    src = bag_path('explore_labels_sqlite3')
    rc, _, err = run(tiny_path, capsys, src, tmp_path / 'out', '--batch', 2)
    assert rc == 0, err
    assert (tmp_path / 'out' / 'metadata.yaml').is_file() and list((tmp_path / 'out').glob('*.db3'))
    want = expected(completer, read(src)[0], explore_goal)
    assert_same_outputs(outputs(read(tmp_path / 'out')[0]), want)
    assert_copied(src, tmp_path / 'out')
    # a single .db3 file out of an mcap bag, and sqlite3 storage asked for a .mcap name
    rc, _, err = run(tiny_path, capsys, bag_path('explore_labels.mcap'), tmp_path / 'one.db3')
    assert rc == 0, err
    one, conns = read(tmp_path / 'one.db3')
    assert_same_outputs(outputs(one), want)
    # the .mcap has no type hashes: they are computed from its definitions, as recorded ones
    recorded = read(src)[1]
    assert [conns[t].digest for t in (MAP, GOAL)] == [recorded[t].digest for t in (MAP, GOAL)]
    rc, _, err = run(tiny_path, capsys, src, tmp_path / 'x.mcap', '--storage', 'sqlite3')
    assert rc == 1 and 'sqlite3' in err and not (tmp_path / 'x.mcap').exists()


def test_layers_input_with_layer_outputs(tiny_path, completer, capsys, tmp_path, bag_path):
    src = bag_path('explore_layers.mcap')
    rc, out, err = run(tiny_path, capsys, src, tmp_path / 'out.mcap', '--input-format', 'layers',
                       '--publish-layers', '--batch', 4)
    assert rc == 0, err
    msgs, conns = read(tmp_path / 'out.mcap')
    got = outputs(msgs)
    want = expected(completer, read(src)[0], explore_goal, publish_layers=True, layers=True)
    assert len(want) == 6 * 18
    assert_same_outputs(got, want)
    for topic in layer_topics('/fastmap/completed_map', completer.layer_names):
        assert conns[topic].ext.offered_qos_profiles[0].durability == QosDurability.TRANSIENT_LOCAL
    assert_copied(src, tmp_path / 'out.mcap')
    # the wrong input format says what the bag holds
    rc, _, err = run(tiny_path, capsys, src, tmp_path / 'labels.mcap')
    assert rc == 1 and '/fastmap/semantic_map/chair' in err
    assert not (tmp_path / 'labels.mcap').exists()


def test_unrelated_topics_copied_unchanged(tiny_path, capsys, tmp_path, grid_raw, make_bags):
    """Custom types, other QoS, a version 8 sqlite3 bag, an undecodable map and bad goals."""
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg('int32 a\nfloat64[] b\nstring c', 'my_pkg/msg/Thing'))
    thing = store.types['my_pkg/msg/Thing']
    _, labels, masks = explore_sequence(1, 96, 96, 0.05, steps=3)
    msgs = [('/thing', 'my_pkg/msg/Thing', T0 + k * 3 * 10**8,
             bytes(store.serialize_cdr(thing(a=k, b=np.arange(k, dtype=np.float64), c='x' * k),
                                       'my_pkg/msg/Thing'))) for k in range(10)]
    msgs += [(MAP, GRID_TYPE, T0 + (k + 1) * 10**9, grid_raw(partial_labels(labels, m), T0 + k))
             for k, m in enumerate(masks)]
    msgs += [(MAP, GRID_TYPE, T0 + 15 * 10**8, b'\x00\x01\x00\x00garbage'),
             (GOAL, STRING_TYPE, T0 + 12 * 10**8, make_bags.string_cdr('bed')),
             (GOAL, STRING_TYPE, T0 + 22 * 10**8, make_bags.string_cdr('no such thing')),
             (GOAL, STRING_TYPE, T0 + 23 * 10**8, make_bags.string_cdr('floor'))]
    special = {'/thing': qos(QosDurability.TRANSIENT_LOCAL, QosReliability.BEST_EFFORT, 7)}
    src = write_bag(tmp_path / 'in', msgs, store, StoragePlugin.SQLITE3, 8, special)
    rc, out, err = run(tiny_path, capsys, src, tmp_path / 'out', '--goal', 'chair')
    assert rc == 0, err
    assert '1 message(s) could not be decoded' in err and MAP in err
    assert '2 goal(s) rejected' in err and GOAL in err
    assert_copied(src, tmp_path / 'out')
    got, conns = read(tmp_path / 'out')
    assert conns['/thing'].ext.offered_qos_profiles == [special['/thing']]
    assert len(got) == len(msgs) + 2 * 3
    completer = MapCompleter(FastMap(tiny_path, threads=1))
    # --goal before the bag's first goal, then bed, kept over the two invalid ones
    decodable = [m for m in got if not m[3].endswith(b'garbage')]
    want = expected(completer, decodable, lambda t: (4,) if t > T0 + 12 * 10**8 else (1,))
    assert_same_outputs(outputs(got), want)


def test_refuses_to_overwrite_unless_forced(tiny_path, capsys, tmp_path, bag_path):
    src = bag_path('explore_labels.mcap')
    out = tmp_path / 'out.mcap'
    out.write_bytes(b'old')
    rc, _, err = run(tiny_path, capsys, src, out)
    assert rc == 1 and '--force' in err and out.read_bytes() == b'old'
    rc, _, err = run(tiny_path, capsys, src, out, '--force')
    assert rc == 0, err
    assert len(read(out)[0]) == 8 + 12
    (tmp_path / 'notabag').mkdir()
    (tmp_path / 'notabag' / 'keep.txt').write_text('x')
    rc, _, err = run(tiny_path, capsys, src, tmp_path / 'notabag', '--force')
    assert rc == 1 and 'not a rosbag2 bag' in err and (tmp_path / 'notabag' / 'keep.txt').exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ['notabag', 'out.mcap']


def test_interrupted_run_leaves_no_output(tiny_path, capsys, tmp_path, monkeypatch, bag_path):
    calls = []

    def interrupt(self, msg, goals=()):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return original(self, msg, goals)

    original = MapCompleter.complete_label_msg
    monkeypatch.setattr(MapCompleter, 'complete_label_msg', interrupt)
    rc, _, err = run(tiny_path, capsys, bag_path('explore_labels.mcap'), tmp_path / 'out.mcap',
                     '--batch', 1)
    assert rc == 130 and 'not written' in err
    assert list(tmp_path.iterdir()) == []


def test_installed_tool_interrupted_mid_run_leaves_no_out(tmp_path, grid_raw, make_bags):
    """lib/fastmap_ros/bag_complete on a bag of large maps, SIGINT once it writes its staging
    folder beside OUT: exit 130, one line saying OUT was not written, neither OUT nor the staging
    folder left. The shipped model on one thread, 16 different maps of 1400 x 1400 cells: tens of
    seconds of work, so the signal lands mid-run even when a loaded machine delays this test's
    polling by seconds (8 equal maps and the tiny model took about 2 s, and two suites at once saw
    the tool finish first)."""
    msgs = []
    for k in range(16):
        labels = np.full((1400, 1400), -1, np.int8)
        labels[:, :700] = 1  # half observed floor: every window of the unknown half is work
        # and seen cells strewn over every window, new ones each map: no window's result is reused
        labels[np.random.default_rng(k).random(labels.shape) < 0.02] = 1
        msgs.append((MAP, GRID_TYPE, T0 + k * 10**9, grid_raw(labels, T0 + k * 10**9)))
    src = write_bag(tmp_path / 'big', msgs, make_bags.TS)
    out_dir = tmp_path / 'out'
    out_dir.mkdir()
    proc = subprocess.Popen([str(executable('bag_complete')), str(src), str(out_dir / 'o.mcap'),
                             '--threads', '1', '--backend', 'torch', '--no-progress'],
                            cwd=decoy_dir(tmp_path / 'cwd'), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, preexec_fn=sigint_default)
    try:
        deadline = time.monotonic() + 120
        while not any(out_dir.iterdir()):  # the staging folder: reading done, maps being completed
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.02)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, (out, err)
    assert 'Traceback' not in err and 'not written' in err and len(err.strip().splitlines()) == 1, err
    assert 'maps completed' not in out
    assert list(out_dir.iterdir()) == []


def test_truncated_bags_give_one_line_errors(tiny_path, capsys, tmp_path, bag_path, grid_raw,
                                             make_bags):
    data = bag_path('explore_labels.mcap').read_bytes()
    (tmp_path / 'cut.mcap').write_bytes(data[:len(data) // 2])
    shutil.copytree(bag_path('explore_labels_sqlite3'), tmp_path / 'cut_sqlite3')
    (db3,) = (tmp_path / 'cut_sqlite3').glob('*.db3')
    os.truncate(db3, db3.stat().st_size // 2)
    for src in (tmp_path / 'cut_sqlite3', db3):
        rc, out, err = run(tiny_path, capsys, src, tmp_path / 'out.mcap')
        assert rc == 1 and str(src) in err and len(err.strip().splitlines()) == 1
    # the installed tool (lib/fastmap_ros/bag_complete, from a folder with a decoy source tree):
    # no traceback, nothing written
    r = subprocess.run([str(executable('bag_complete')), str(tmp_path / 'cut.mcap'),
                        str(tmp_path / 'out.mcap'), '--model', tiny_path, '--threads', '1'],
                       capture_output=True, text=True, timeout=120, cwd=decoy_dir(tmp_path / 'cwd'))
    assert r.returncode == 1, r.stderr
    assert 'Traceback' not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert 'cut.mcap' in r.stderr and 'truncated or corrupt' in r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ['cut.mcap', 'cut_sqlite3', 'cwd']
    # messages missing from what the index promises are an error too
    msgs = [(MAP, GRID_TYPE, T0, grid_raw(np.zeros((8, 8), np.int8), T0))]
    src = write_bag(tmp_path / 'short', msgs, make_bags.TS, StoragePlugin.SQLITE3)
    meta = (src / 'metadata.yaml').read_text()
    (src / 'metadata.yaml').write_text(meta.replace('message_count: 1', 'message_count: 2'))
    rc, _, err = run(tiny_path, capsys, src, tmp_path / 'out.mcap')
    assert rc == 1 and 'only 1 could be read' in err and not (tmp_path / 'out.mcap').exists()


def test_bad_goal_argument_and_missing_input(tiny_path, capsys, tmp_path, bag_path):
    rc, _, err = run(tiny_path, capsys, bag_path('explore_labels.mcap'), tmp_path / 'o.mcap',
                     '--goal', 'unicorn')
    assert rc == 2 and 'unicorn' in err
    rc, _, err = run(tiny_path, capsys, tmp_path / 'nope.mcap', tmp_path / 'o.mcap')
    assert rc == 1 and 'does not exist' in err


def test_goal_timeline_known_answers():
    timeline = GoalTimeline((7,))
    timeline.add(20, (1,))
    timeline.add(10, (2, 3))  # added out of order
    timeline.add(20, (4,))  # same log time: the later message wins
    assert [timeline.at(t) for t in (0, 9, 10, 19, 20, 10**18)] == \
        [(7,), (7,), (2, 3), (2, 3), (4,), (4,)]
    assert GoalTimeline().at(5) == ()


def test_known_answers_on_a_hand_built_bag(tiny_path, capsys, tmp_path, grid_raw, make_bags):
    """Four maps and three goals at hand-picked log times: outputs at each map's log time, stamped
    like it; no goal before the first goal message, so a likelihood of 0 everywhere (README);
    the rejected goal keeps 'chair', so the same map gives the same likelihood; '' means no goal."""
    labels = np.full((40, 50), -1, np.int8)
    labels[:, :25] = 1
    labels[10:20, 5:15] = 2  # a chair
    at = {'a': T0 + 10, 'chair': T0 + 20, 'b': T0 + 30, 'junk': T0 + 40, 'c': T0 + 50,
          'none': T0 + 60, 'd': T0 + 70}
    msgs = [(MAP, GRID_TYPE, at[k], grid_raw(labels, 555 * 10**9 + i)) for i, k in enumerate('abcd')]
    msgs += [(GOAL, STRING_TYPE, at[k], make_bags.string_cdr(text))
             for k, text in (('chair', 'Chair'), ('junk', 'unicorn'), ('none', ''))]
    src = write_bag(tmp_path / 'in', msgs, make_bags.TS)
    rc, _, err = run(tiny_path, capsys, src, tmp_path / 'out.mcap')
    assert rc == 0, err
    got = outputs(read(tmp_path / 'out.mcap')[0])
    assert sorted(got) == sorted((topic, at[k]) for topic in OUT_TOPICS for k in 'abcd')
    grids = {key: deserialize(raw, GRID_TYPE) for key, raw in got.items()}
    for i, k in enumerate('abcd'):
        for topic in OUT_TOPICS:
            stamp = grids[topic, at[k]].header.stamp
            assert (stamp.sec, stamp.nanosec) == (555, i)
    likelihood = {k: grid_values(grids['/fastmap/goal_likelihood', at[k]]) for k in 'abcd'}
    assert not likelihood['a'].any() and not likelihood['d'].any()
    assert likelihood['b'].any() and np.array_equal(likelihood['b'], likelihood['c'])
    assert '1 goal(s) rejected' in err


def test_a_layer_set_is_completed_at_its_last_layer(tiny_path, capsys, tmp_path, grid_raw, make_bags):
    """Layer grids of one stamp logged over 16 log times: one output, at the last one's log time;
    a set that never gets all its layers is reported and not completed."""
    names = MapCompleter(FastMap(tiny_path, threads=1)).layer_names
    topics = layer_topics(MAP, names)
    seen = np.full((30, 30), -1, np.int8)
    seen[:, :15] = 0
    msgs = [(topic, GRID_TYPE, T0 + 100 + 7 * k, grid_raw(seen, 10**9)) for k, topic in enumerate(topics)]
    msgs += [(topic, GRID_TYPE, T0 + 1000 + k, grid_raw(seen, 2 * 10**9)) for k, topic in enumerate(topics[:9])]
    src = write_bag(tmp_path / 'in', msgs, make_bags.TS)
    rc, _, err = run(tiny_path, capsys, src, tmp_path / 'out.mcap', '--input-format', 'layers')
    assert rc == 0, err
    assert sorted(outputs(read(tmp_path / 'out.mcap')[0])) == [(t, T0 + 100 + 7 * 15) for t in OUT_TOPICS]
    assert '1 layer set(s)' in err and 'never got all 16 layers' in err


def test_bad_content_and_bad_arguments_give_one_line_errors(tiny_path, capsys, tmp_path, grid_raw,
                                                            make_bags, bag_path):
    """Valid CDR with bad content is reported and copied; OUT == IN, OUT inside IN, --batch 0 and
    --max-cells out of range stop with one error line; --max-cells below a map's size rejects it."""
    good = np.zeros((20, 20), np.int8)
    msgs = [(MAP, GRID_TYPE, T0 + 1, grid_raw(np.full((20, 20), 42, np.int8), T0 + 1)),
            (MAP, GRID_TYPE, T0 + 2, grid_raw(good, T0 + 2))]
    src = write_bag(tmp_path / 'in', msgs, make_bags.TS)
    rc, _, err = run(tiny_path, capsys, src, tmp_path / 'out.mcap')
    assert rc == 0, err
    assert '1 map(s) rejected; copied unchanged, not completed on /fastmap/semantic_map' in err
    assert 'labels must be in -1..16' in err
    out = read(tmp_path / 'out.mcap')[0]
    assert sorted(outputs(out)) == [(t, T0 + 2) for t in OUT_TOPICS] and len(out) == 2 + 2
    rc, _, err = run(tiny_path, capsys, src, tmp_path / 'small.mcap', '--max-cells', 399)
    assert rc == 0 and '2 map(s) rejected' in err and 'exceeds max_cells=399' in err, err
    assert outputs(read(tmp_path / 'small.mcap')[0]) == {}
    before = {p.name: p.read_bytes() for p in src.iterdir()}
    rc, _, err = run(tiny_path, capsys, src, src, '--force')
    assert rc == 1 and 'OUT must not be IN' in err and len(err.strip().splitlines()) == 1
    assert {p.name: p.read_bytes() for p in src.iterdir()} == before
    sqlite = shutil.copytree(bag_path('explore_labels_sqlite3'), tmp_path / 'dir_in')
    listing = sorted(p.name for p in sqlite.iterdir())
    rc, _, err = run(tiny_path, capsys, sqlite, sqlite / 'inner.mcap')
    assert rc == 1 and 'OUT must not lie inside IN' in err and len(err.strip().splitlines()) == 1
    assert sorted(p.name for p in sqlite.iterdir()) == listing
    for option, value, problem in (('--batch', 0, '--batch must be >= 1'),
                                   ('--max-cells', 0, '--max-cells must be in 1..')):
        with pytest.raises(SystemExit) as e:
            run(tiny_path, capsys, src, tmp_path / 'x.mcap', option, value)
        err = capsys.readouterr().err
        assert e.value.code == 2 and problem in err.strip().splitlines()[-1], err
        assert not (tmp_path / 'x.mcap').exists()


def test_corrupt_bags_and_metadata_give_one_line_errors(tiny_path, capsys, tmp_path, bag_path):
    """A corrupt (not truncated) mcap, a bag directory without or with a corrupt metadata.yaml:
    one error line naming the input, nothing written."""
    data = bytearray(bag_path('explore_labels.mcap').read_bytes())
    middle = len(data) // 2
    data[middle:middle + 4096] = bytes(range(256)) * 16  # overwrite, keep the length
    (tmp_path / 'corrupt.mcap').write_bytes(bytes(data))
    missing = shutil.copytree(bag_path('explore_labels_sqlite3'), tmp_path / 'no_meta')
    (missing / 'metadata.yaml').unlink()
    broken = shutil.copytree(bag_path('explore_labels_sqlite3'), tmp_path / 'bad_meta')
    (broken / 'metadata.yaml').write_text('rosbag2_bagfile_information: [unclosed\n')
    for src in (tmp_path / 'corrupt.mcap', missing, broken):
        rc, _, err = run(tiny_path, capsys, src, tmp_path / 'out.mcap')
        assert rc == 1 and str(src) in err and len(err.strip().splitlines()) == 1, err
        assert not (tmp_path / 'out.mcap').exists()


def test_batches_gather_maps_into_one_model_call(completer, monkeypatch):
    sizes = []
    real = completer.model.complete_windows

    def counting(layers, observed, goals, conditional=True):
        sizes.append(len(goals))
        return real(layers, observed, goals, conditional)

    monkeypatch.setattr(completer.model, 'complete_windows', counting)
    _, labels, masks = explore_sequence(3, 224, 224, 0.05, steps=5)
    with BatchCompleter(completer, batch=4) as batcher:
        jobs = [lambda c, m=m: c.complete_labels(partial_labels(labels, m),
                                                 GridInfo(224, 224, 0.05), (2,)) for m in masks]
        results = batcher.complete_many(jobs)
    assert sizes == [4, 1]  # one window per map: 4 maps in one call, then the fifth
    assert all(not isinstance(r, Exception) for r in results)


def test_equals_the_live_node(tiny_path, capsys, tmp_path, bag_path):
    """The labels bag replayed into a completer node (same model) gives the bag tool's outputs."""
    from fastmap_ros.tools.bag_player import read_rows

    rc, _, err = run(tiny_path, capsys, bag_path('explore_labels.mcap'), tmp_path / 'out.mcap',
                     '--batch', 3)
    assert rc == 0, err
    offline = {(topic, t): deserialize(raw, GRID_TYPE) for (topic, t), raw
               in outputs(read(tmp_path / 'out.mcap')[0]).items()}
    played, _ = replay_through_node(
        FastMap(tiny_path, threads=1), read_rows(bag_path('explore_labels.mcap')), '/bagtest',
        timeout=30.0)
    assert len(played) == 6
    log_time = {deserialize(raw, GRID_TYPE).header.stamp.sec * 10**9
                + deserialize(raw, GRID_TYPE).header.stamp.nanosec: t
                for topic, _, t, raw in read(bag_path('explore_labels.mcap'))[0] if topic == MAP}
    for msgs, outs, goal in played:
        (msg,) = msgs.values()
        t = log_time[msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec]
        for name in ('completed_map', 'goal_likelihood'):
            mine = offline['/fastmap/' + name, t]
            assert_grids_close(outs[name], mine, labels=name == 'completed_map')
    assert {goal for _, _, goal in played} == {'chair', 'potted plant'}


def test_the_documented_options_give_what_map_completer_gives_with_those_settings(
        tiny_path, capsys, tmp_path, bag_path):
    """--window-overlap, --likelihood-smoothing, --no-reuse-windows and --output-prefix (the README's
    bag options) reach the completion: the bag equals MapCompleter with the same settings, under the
    prefix given, and differs from the defaults' bag."""
    src = bag_path('explore_labels.mcap')
    rc, _, err = run(tiny_path, capsys, src, tmp_path / 'opts.mcap', '--window-overlap', 0.5,
                     '--likelihood-smoothing', 3.0, '--no-reuse-windows', '--output-prefix', '/robot1/fastmap')
    assert rc == 0, err
    msgs, _ = read(tmp_path / 'opts.mcap')
    got = {(topic.replace('/robot1/fastmap/', '/fastmap/'), t): raw for topic, _, t, raw in msgs
           if topic.startswith('/robot1/fastmap/')}
    assert not [m for m in msgs if m[0].startswith('/fastmap/completed')]
    same = MapCompleter(FastMap(tiny_path, threads=1), overlap=0.5, smoothing=3.0, reuse_windows=False)
    assert_same_outputs(got, expected(same, read(src)[0], explore_goal))
    defaults = expected(MapCompleter(FastMap(tiny_path, threads=1)), read(src)[0], explore_goal)
    assert any(got[k] != defaults[k] for k in got if k[0] == '/fastmap/goal_likelihood')


def test_goal_topic_option_reads_the_goals_from_that_topic(tiny_path, capsys, tmp_path, bag_path, make_bags):
    """--goal-topic: goals come from the topic given. The explore bag's goals on /fastmap/goal, read
    from /robot1/goal, give the same bag as the original (a relabelled copy of the bag); the original
    read with --goal-topic naming a topic it lacks completes every map with the --goal given."""
    src = bag_path('explore_labels.mcap')
    rows = [('/robot1/goal' if topic == make_bags.GOAL_TOPIC else topic, msgtype, t, raw)
            for topic, msgtype, t, raw in read(src)[0]]
    make_bags.write_bag(tmp_path / 'moved.mcap', rows)
    rc, _, err = run(tiny_path, capsys, tmp_path / 'moved.mcap', tmp_path / 'moved_out.mcap',
                     '--goal-topic', '/robot1/goal')
    assert rc == 0, err
    got = outputs(read(tmp_path / 'moved_out.mcap')[0])
    same = MapCompleter(FastMap(tiny_path, threads=1))
    assert_same_outputs(got, expected(same, read(src)[0], explore_goal))
    rc, _, err = run(tiny_path, capsys, src, tmp_path / 'none_out.mcap', '--goal-topic', '/robot1/goal',
                     '--goal', 'bed')
    assert rc == 0, err
    assert_same_outputs(outputs(read(tmp_path / 'none_out.mcap')[0]), expected(same, read(src)[0], lambda t: (4,)))

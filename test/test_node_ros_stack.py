"""The installed `completer` in a robot's ROS 2 stack, as a child process: namespaces and the /**
params file (two robots on one domain), the poses localizers publish and their staleness,
completed_occupancy for RViz and nav2, goal_pose hysteresis with goal_status, and the package's
Python log lines on /rosout. Every node is in the run's namespace (node_process.NS), a robot's
namespace below it (<NS>/r1); topic and service names here are relative to it."""
import json
import time
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import Log
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

import ros_env
from fastmap_ros.completion.goal_pose import SPENT_RADIUS_M
from fastmap_ros.model.layers import LAYER_NAMES
from fastmap_ros.worlds.synthetic_maps import explore_sequence, partial_labels
from msg_adapters import grid_info, grid_values, labels_to_occupancy
from node_process import (Client, fresh_domain, Inbox, NS, Process, result_of, stamp_of, STARTUP,
                          start_completer, TIMEOUT)
from test_node_process import check_completion, diag_values, label_grid, status_of

ROOT_PARAMS = Path(__file__).resolve().parent.parent / 'params' / 'completer.yaml'

OCCUPANCY = 'completed_occupancy'
POSE_TYPES = {'PoseStamped': PoseStamped, 'PoseWithCovarianceStamped': PoseWithCovarianceStamped,
              'Odometry': Odometry}


@pytest.fixture(scope='module')
def maps():
    _, labels, masks = explore_sequence(21, 224, 224)
    return [partial_labels(labels, m) for m in masks]


def test_two_namespaced_nodes_on_one_domain_with_one_params_file(tmp_path, maps):
    """-r __ns:=/r1 and /r2 (<NS>/r1 and <NS>/r2 in this run): each node's topics and service move
    into its namespace, each completes its own maps, nothing is published under <NS>/fastmap, and
    the /** params file applies to both."""
    params = yaml.safe_load(ROOT_PARAMS.read_text())
    assert list(params) == ['/**']
    params['/**']['ros__parameters'].update(threads=1, backend='torch', likelihood_smoothing=1.5)
    path = tmp_path / 'robots.yaml'
    path.write_text(yaml.safe_dump(params))
    domain = fresh_domain()
    procs = {ns: Process('completer', ['--ros-args', '-r', f'__ns:=/{ns}', '--params-file', str(path)],
                         tmp_path / ns, domain) for ns in ('r1', 'r2')}
    clients = {}
    try:
        for ns, proc in procs.items():
            line = proc.wait_line(STARTUP)
            assert f'[{ros_env.logger_name(ns + ".completer")}]' in line, line
            assert 'threads=1' in line and 'backend=torch' in line, line
            assert f'inputs: labels on {NS}/{ns}/fastmap/semantic_map' in proc.wait_line('inputs: ')
            assert f'service {NS}/{ns}/fastmap/complete' in proc.wait_line('outputs under ')
        clients = {ns: Client(domain, prefix=f'{ns}/fastmap', input_topic=f'{ns}/fastmap/semantic_map',
                              goal_topic=f'{ns}/fastmap/goal', outputs=('completed_map', OCCUPANCY))
                   for ns in procs}
        sent = {'r1': label_grid(maps[2], (31, 0)), 'r2': label_grid(maps[-1][:150, :200], (32, 0))}
        outs = {ns: clients[ns].publish_map(sent[ns], outputs=('completed_map', OCCUPANCY)) for ns in procs}
        for ns, out in outs.items():
            check_completion(out['completed_map'], sent[ns])
            assert grid_info(out[OCCUPANCY]) == grid_info(sent[ns])
            # only its own map came back on its topics
            assert {stamp_of(m) for m in clients[ns].inbox['completed_map'].msgs} == {stamp_of(sent[ns])}
        for ns, client in clients.items():
            assert stamp_of(client.call().map) == stamp_of(sent[ns])
            assert client.set_parameters(f'{ns}/completer', window_overlap=0.5)[0].successful
        user = clients['r1'].node
        # discovery is asynchronous: r1's client may learn of r2's endpoints a little later
        counts = {}
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            counts = {'r1': user.count_publishers('r1/fastmap/completed_map'),
                      'r2': user.count_publishers('r2/fastmap/completed_map'),
                      'diagnostics': user.count_publishers('diagnostics')}
            if counts['r1'] == 1 and counts['r2'] == 1 and counts['diagnostics'] >= 2:
                break
            time.sleep(0.2)
        assert counts['r1'] == 1 and counts['r2'] == 1, counts
        # stays absolute, as nav2's diagnostics (/diagnostics, which the run remaps to <NS>/diagnostics)
        assert counts['diagnostics'] >= 2, counts
        assert user.count_publishers('r1/diagnostics') == 0 and user.count_publishers('r2/diagnostics') == 0
        # ... and the two report apart on it, each under its fully qualified name
        watch = Client(domain, diagnostics=True)
        try:
            for ns in procs:
                status = watch.diag.wait(lambda a, ns=ns: status_of(a, f'{ns}/completer') is not None)
                assert status_of(status, f'{ns}/completer').hardware_id == 'fastmap_ros'
        finally:
            watch.close()
        assert user.count_publishers('fastmap/completed_map') == 0
        assert user.count_subscribers('fastmap/semantic_map') == 0
    finally:
        for client in clients.values():
            client.close()
        codes = {ns: proc.stop() for ns, proc in procs.items()}
    for ns, proc in procs.items():
        assert codes[ns] == 0 and 'Traceback' not in proc.output, proc.output


def wait_diag(client, pred, timeout=60.0, start=0):
    """The values of the first of the node's diagnostics from index start on that satisfy pred."""
    return diag_values(status_of(client.diag.wait(lambda a: status_of(a) is not None
                                                  and pred(diag_values(status_of(a))), start, timeout)))


def pose_msg(node, kind, x, y, age_s=0.0, frame='map'):
    msg = POSE_TYPES[kind]()
    msg.header.frame_id = frame
    msg.header.stamp = (node.get_clock().now() - rclpy_duration(age_s)).to_msg()
    pose = msg.pose if kind == 'PoseStamped' else msg.pose.pose
    pose.position.x, pose.position.y = x, y
    pose.orientation.w = 1.0
    return msg


def rclpy_duration(seconds):
    from rclpy.duration import Duration
    return Duration(seconds=seconds)


class Goals:
    """Inboxes of goal_pose and goal_status, and a robot pose publisher of one type."""

    def __init__(self, client, kind='PoseStamped', topic='fastmap/robot_pose'):
        self.client, self.kind = client, kind
        self.goal_pose = Inbox(client.node, 'fastmap/goal_pose', PoseStamped)
        self.status = Inbox(client.node, 'fastmap/goal_status', String)
        self.robot = client.node.create_publisher(POSE_TYPES[kind], topic, QoSProfile(depth=5))

    def status_for(self, stamp, start=0) -> dict:
        msg = self.status.wait(lambda m: json.loads(m.data)['stamp'] == list(stamp), start)
        return json.loads(msg.data)

    def send_robot(self, x, y, age_s=0.0, frame='map'):
        """Publish a robot pose and wait until the node's diagnostics show it."""
        self.client.wait_connected(self.robot)
        # the pose subscription is best effort: a pose lost on a loaded machine is sent again
        for attempt in range(20):
            self.robot.publish(pose_msg(self.client.node, self.kind, x, y, age_s, frame))
            try:
                wait_diag(self.client, lambda v: v.get('robot_pose', '').startswith(f'{x:.2f}, {y:.2f}')
                          and v['robot_pose_type'] == self.kind, timeout=3.0)
                return
            except AssertionError:
                if attempt == 19:
                    raise


@pytest.mark.parametrize('kind, param', [('PoseWithCovarianceStamped', 'robot_pose_type:=auto'),
                                         ('Odometry', 'robot_pose_type:=Odometry'),
                                         ('PoseStamped', 'robot_pose_type:=PoseStamped')])
def test_robot_pose_types_timeout_and_off_map(tmp_path, maps, kind, param):
    """AMCL's PoseWithCovarianceStamped (found by auto), Odometry and PoseStamped rank the goal pose
    from the robot; a pose older than robot_pose_timeout_s, or off the map, is not used and warned
    about."""
    proc = start_completer(tmp_path, 'backend:=torch', 'threads:=1', 'goal:=bed', param)
    client = Client(proc.domain, diagnostics=True)
    goals = Goals(client, kind)
    try:
        if kind == 'PoseWithCovarianceStamped':
            proc.wait_line(f'robot pose: {kind} on {NS}/fastmap/robot_pose')
        goals.send_robot(5.0, 5.0)
        msg = label_grid(maps[2], (41, 0))
        client.publish_map(msg)
        status = goals.status_for((41, 0))
        assert status['robot_pose'] == 'used' and status['state'] == 'exploring', status
        assert status['distance_m'] is not None  # a path length from the robot
        goals.send_robot(5.5, 5.0, age_s=60.0)
        client.publish_map(label_grid(maps[2], (42, 0)))
        assert goals.status_for((42, 0))['robot_pose'] == 'stale'
        assert 'old (robot_pose_timeout_s 5)' in proc.wait_line('s old (robot_pose_timeout_s')
        goals.send_robot(1000.0, 5.0)
        client.publish_map(label_grid(maps[2], (43, 0)))
        assert goals.status_for((43, 0))['robot_pose'] == 'off_map'
        proc.wait_line('lies off the map')
        # robot_pose_timeout_s is a runtime parameter: 0 = never stale
        assert client.set_parameters('completer', robot_pose_timeout_s=0.0)[0].successful
        goals.send_robot(5.0, 5.0, age_s=60.0)
        client.publish_map(label_grid(maps[2], (44, 0)))
        assert goals.status_for((44, 0))['robot_pose'] == 'used'
    finally:
        client.close()
        code = proc.stop()
    assert code == 0 and 'Traceback' not in proc.output, proc.output


@pytest.mark.parametrize('latched', [True, False])
def test_a_latched_pose_published_once_before_the_node_is_used_while_the_robot_stands(tmp_path, maps, latched):
    """AMCL publishes amcl_pose latched (reliable, transient local) and only on change: one pose sent
    before the node starts reaches it, and stays in use while the robot stands, past
    robot_pose_timeout_s. The control: the same pose from a volatile publisher, which a node that
    starts later never gets (robot_pose none)."""
    domain = fresh_domain()
    client = Client(domain)
    qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
    amcl = client.node.create_publisher(PoseWithCovarianceStamped, 'fastmap/robot_pose', qos)
    amcl.publish(pose_msg(client.node, 'PoseWithCovarianceStamped', 5.0, 5.0, age_s=2.0))
    proc = Process('completer', ['--ros-args', '-p', 'backend:=torch', '-p', 'threads:=1', '-p', 'goal:=bed',
                                 '-p', 'robot_pose_timeout_s:=1.0'], tmp_path, domain)
    goals = Goals(client, 'PoseWithCovarianceStamped', topic='fastmap/unused_pose')
    try:
        proc.wait_line(STARTUP)
        line = proc.wait_line(f'robot pose: PoseWithCovarianceStamped on {NS}/fastmap/robot_pose')
        assert ('latched' in line) == latched, line
        time.sleep(1.5)  # the robot stands: AMCL sends nothing new, past robot_pose_timeout_s
        client.publish_map(label_grid(maps[2], (45, 0)))
        status = goals.status_for((45, 0))
        assert status['robot_pose'] == ('used' if latched else 'none'), status
        if latched:
            assert status['distance_m'] is not None
    finally:
        client.close()
        code = proc.stop()
    assert code == 0 and 'Traceback' not in proc.output, proc.output


def test_goal_pose_hysteresis_and_goal_status(tmp_path, maps):
    """goal_pose is published again only when it moves more than goal_pose_min_change_m, the goal
    changes or the state changes; goal_status says seen / exploring / none with each completion."""
    proc = start_completer(tmp_path, 'backend:=torch', 'threads:=1', 'goal:=bed')
    client = Client(proc.domain)
    goals = Goals(client)
    try:
        client.publish_map(label_grid(maps[2], (51, 0)))
        first = goals.status_for((51, 0))
        assert first['state'] == 'exploring' and first['goal'] == 'bed' and first['goal_pose_sent'], first
        assert isinstance(first['score'], float)
        pose = goals.goal_pose.wait(lambda m: stamp_of(m) == (51, 0))
        assert (round(pose.pose.position.x, 3), round(pose.pose.position.y, 3)) == (first['x'], first['y'])
        # the same map again: the same pose, not sent again
        client.publish_map(label_grid(maps[2], (52, 0)))
        again = goals.status_for((52, 0))
        assert (again['state'], again['x'], again['y'], again['goal_pose_sent']) == \
            ('exploring', first['x'], first['y'], False)
        # a seen goal: the state changes, the pose is sent
        mark = goals.status.mark()
        client.set_goal('chair')
        seen = goals.status_for((52, 0), mark)
        assert seen['state'] == 'seen' and seen['goal'] == 'chair' and seen['goal_pose_sent'], seen
        goals.goal_pose.wait(lambda m: stamp_of(m) == (52, 0))
        # back to bed: a goal change sends the pose, although it is where it was before
        mark = goals.status.mark()
        client.set_goal('bed')
        back = goals.status_for((52, 0), mark)
        assert back['goal_pose_sent'] and back['goal'] == 'bed'
        # no goal: state none, nothing sent
        mark = goals.status.mark()
        client.set_goal('')
        assert goals.status_for((52, 0), mark)['state'] == 'none'
        sent_stamps = [stamp_of(m) for m in goals.goal_pose.msgs]
        assert sent_stamps == [(51, 0), (52, 0), (52, 0)], sent_stamps  # (52, 0) for chair and for bed
        assert client.set_parameters('completer', goal_pose_min_change_m=-1.0)[0].successful is False
    finally:
        client.close()
        code = proc.stop()
    assert code == 0 and 'Traceback' not in proc.output, proc.output


def room_with_a_hidden_pocket():
    """A 6 m x 6 m room (5 cm cells) seen whole but for a pocket between a couch and the east wall,
    which the couch wraps round, so no ray reaches it and no frontier leads to it."""
    labels = np.zeros((120, 120), np.int8)
    labels[5:115, 5:115] = 1
    labels[35:86, 90:105] = 1 + 2  # the couch (layer 2) ...
    labels[40:81, 100:105] = -1  # ... round the pocket behind it, against the wall (col 105 on)
    return labels


def test_a_robot_standing_on_the_pose_it_was_sent_gets_another_or_none(tmp_path):
    """The installed node sends the robot to look behind the couch; once it stands there and the map
    shows nothing new, the node never sends that pose again: each next exploring pose lies more than
    SPENT_RADIUS_M from every pose reached (round the couch), or goal_status says none, with the
    reason. (That every vantage point is used up in the end: test_goal_pose.py.)"""
    proc = start_completer(tmp_path, 'backend:=torch', 'threads:=1', 'goal:=bed')
    client = Client(proc.domain, diagnostics=True)
    goals = Goals(client)
    labels = room_with_a_hidden_pocket()
    reached = []
    try:
        goals.send_robot(1.0, 3.0)
        status = None
        for k in range(12):
            stamp = (61 + k, 0)
            client.publish_map(label_grid(labels, stamp))
            status = goals.status_for(stamp)
            if status['state'] == 'none':
                break
            assert status['state'] == 'exploring' and status['robot_pose'] == 'used', status
            xy = (status['x'], status['y'])
            assert all(np.hypot(xy[0] - x, xy[1] - y) > SPENT_RADIUS_M for x, y in reached), (xy, reached)
            reached.append(xy)
            goals.send_robot(*xy)  # it drives there; the pocket stays unseen
        assert len(reached) >= 2 or reached and status['state'] == 'none', (status, reached)
        if status['state'] == 'none':
            assert status['reason'] in ('no reachable frontier', 'nothing left to reveal'), status
    finally:
        client.close()
        code = proc.stop()
    assert code == 0 and 'Traceback' not in proc.output, proc.output


def corridor(width=200):
    """A 1 m x 10 m corridor seen from column 40 to 159, unknown at both ends."""
    labels = np.full((20, width), 1, np.int8)
    labels[:, :40] = labels[:, 160:] = -1
    return labels


def test_the_likelihoods_weight_wears_down_with_the_robots_track(tmp_path):
    """goal_guided_track_m: goal_status counts the robot's track while looking for the goal and the
    share of goal_gain_m the likelihood still has (falling to 0 at the setting); at 0 the pose is the
    nearest frontier; a goal change starts the track afresh."""
    proc = start_completer(tmp_path, 'backend:=torch', 'threads:=1', 'goal:=bed', 'goal_commit_m:=0.0',
                           'goal_guided_track_m:=3.0', 'robot_pose_timeout_s:=0.0')
    client = Client(proc.domain, diagnostics=True)
    goals = Goals(client)
    try:
        labels = corridor()
        statuses = []
        for k, x in enumerate((4.5, 6.0, 5.5, 7.0)):  # 1.5, 2.0 and 3.5 m of track; the right end nearest last
            goals.send_robot(x, 0.5)
            client.publish_map(label_grid(labels, (81 + k, 0)))
            statuses.append(goals.status_for((81 + k, 0)))
        assert [s['track_m'] for s in statuses] == pytest.approx([0.0, 1.5, 2.0, 3.5], abs=0.06), statuses
        assert [s['guidance'] for s in statuses] == pytest.approx([1.0, 0.5, 1 / 3, 0.0], abs=0.02), statuses
        assert statuses[3]['state'] == 'exploring' and statuses[3]['x'] > 7.5, statuses[3]
        mark = goals.status.mark()
        client.set_goal('chair')  # the node completes the latest map again, for the new goal
        fresh = goals.status_for((84, 0), mark)
        assert fresh['goal'] == 'chair' and fresh['guidance'] == 1.0 and fresh['track_m'] == 0.0, fresh
    finally:
        client.close()
        code = proc.stop()
    assert code == 0 and 'Traceback' not in proc.output, proc.output


def test_the_goal_pose_keeps_the_robot_on_its_way(tmp_path):
    """goal_commit_m: a re-plan that finds another frontier a little nearer keeps the pose the robot
    was sent to; with goal_commit_m 0 it turns back (goal_gain_m 0: the path alone ranks)."""
    proc = start_completer(tmp_path, 'backend:=torch', 'threads:=1', 'goal:=bed', 'goal_gain_m:=0.0',
                           'robot_pose_timeout_s:=0.0')
    client = Client(proc.domain, diagnostics=True)
    goals = Goals(client)
    try:
        labels = corridor()
        goals.send_robot(7.0, 0.5)  # column 140: the right end is 1 m away, the left one 5 m
        client.publish_map(label_grid(labels, (71, 0)))
        first = goals.status_for((71, 0))
        assert first['state'] == 'exploring' and first['x'] > 7.5, first
        goals.send_robot(4.5, 0.5)  # column 90: now the left end is the nearer, by 1 m
        client.publish_map(label_grid(labels, (72, 0)))
        kept = goals.status_for((72, 0))
        assert kept['x'] > 7.5, kept
        assert client.set_parameters('completer', goal_commit_m=0.0)[0].successful
        client.publish_map(label_grid(labels, (73, 0)))
        turned = goals.status_for((73, 0))
        assert turned['x'] < 2.5 and turned['goal_pose_sent'], turned
        assert client.set_parameters('completer', goal_commit_m=-1.0)[0].successful is False
    finally:
        client.close()
        code = proc.stop()
    assert code == 0 and 'Traceback' not in proc.output, proc.output


def test_a_seen_goal_that_is_not_there_is_dropped_and_exploration_goes_on(tmp_path):
    """A segmenter's false positive: a 'bed' seen in the corridor. The node sends the robot to it
    (seen); the robot reaches that pose and still looks (no bed there), so the node drops that bed
    and sends it exploring; the maps keep showing the false bed and it is never sent back to it."""
    proc = start_completer(tmp_path, 'backend:=torch', 'threads:=1', 'goal:=bed', 'robot_pose_timeout_s:=0.0')
    client = Client(proc.domain, diagnostics=True)
    goals = Goals(client)
    labels = corridor()
    labels[8:12, 100:104] = 1 + LAYER_NAMES.index('bed')  # 0.2 m of "bed" at x 5.0-5.2 m
    try:
        goals.send_robot(3.0, 0.5)
        client.publish_map(label_grid(labels, (81, 0)))
        seen = goals.status_for((81, 0))
        assert seen['state'] == 'seen' and seen['goal_pose_sent'], seen
        goals.send_robot(seen['x'], seen['y'])  # it arrives: no bed to be found
        states = []
        for k in range(3):
            client.publish_map(label_grid(labels, (82 + k, 0)))
            states.append(goals.status_for((82 + k, 0)))
        assert [s['state'] for s in states] == ['exploring'] * 3, states
        assert all(abs(s['x'] - 5.1) > 1.0 for s in states), states  # towards an end of the corridor
    finally:
        client.close()
        code = proc.stop()
    assert code == 0 and 'Traceback' not in proc.output, proc.output


def test_completed_occupancy_for_rviz_and_nav2(tmp_path, maps, model):
    """completed_occupancy: 0 free, 100 occupied, -1 unknown, the input's header and geometry, equal to
    msg_adapters.labels_to_occupancy of the same completion; thresholds are runtime parameters."""
    from fastmap_ros.completion.completer import MapCompleter
    proc = start_completer(tmp_path, 'backend:=torch', 'threads:=1')
    client = Client(proc.domain, outputs=('completed_map', OCCUPANCY))
    try:
        msg = label_grid(maps[3], (61, 0), resolution=0.05)
        out = client.publish_map(msg, outputs=('completed_map', OCCUPANCY))
        occ = grid_values(out[OCCUPANCY])
        assert out[OCCUPANCY].header == msg.header and grid_info(out[OCCUPANCY]) == grid_info(msg)
        assert set(np.unique(occ)) <= {-1, 0, 100} and {0, 100} <= set(np.unique(occ))
        given, completed = maps[3], grid_values(out['completed_map'])
        np.testing.assert_array_equal(occ[given == 1], 0)  # observed floor: free
        assert (occ[(given == 0) | (given > 1)] == 100).all()  # walls, clutter, objects: occupied
        assert (occ[(given == -1) & (completed > 1)] == 100).all()  # completed objects
        want = MapCompleter(model).complete_label_msg(msg, ())
        np.testing.assert_array_equal(occ, labels_to_occupancy(want.labels, want.observed, want.floor_percent))
        # thresholds at 0 and 1: every completed cell that is no object is unknown
        assert all(r.successful for r in client.set_parameters(
            'completer', occupancy_free_thresh=0.0, occupancy_occupied_thresh=1.0))
        marks = client.marks(('completed_map', OCCUPANCY))
        client.call()
        wide = grid_values(client.outputs_for((61, 0), marks)[OCCUPANCY])
        unknown = (given == -1) & (completed <= 1)
        assert unknown.any() and (wide[unknown] == -1).all() and (wide[given != -1] == occ[given != -1]).all()
        # rclpy sets a request's parameters one by one: the second would cross the first
        ok, bad = client.set_parameters('completer', occupancy_free_thresh=0.5, occupancy_occupied_thresh=0.4)
        assert ok.successful and not bad.successful and 'must not exceed' in bad.reason
    finally:
        client.close()
        code = proc.stop()
    assert code == 0 and 'Traceback' not in proc.output, proc.output


def test_goal_likelihood_fused_at_start_and_changed_while_running(tmp_path, maps, model):
    """goal_likelihood: fused gives MapCompleter's fused likelihood, and set at run time to prior
    (or back) the next completion follows it; diagnostics name the source in use."""
    from fastmap_ros.completion.completer import MapCompleter
    proc = start_completer(tmp_path, 'backend:=torch', 'threads:=1', 'goal:=bed', 'goal_likelihood:=fused')
    client = Client(proc.domain, diagnostics=True)
    try:
        msg = label_grid(maps[3], (91, 0))
        fused = grid_values(client.publish_map(msg)['goal_likelihood'])
        assert wait_diag(client, lambda v: v.get('maps_completed') == '1')['goal_likelihood'] == 'fused'
        bed = (LAYER_NAMES.index('bed'),)
        want = {source: MapCompleter(model, likelihood=source).complete_label_msg(msg, bed).goal_percent
                for source in ('fused', 'prior')}
        np.testing.assert_array_equal(fused, want['fused'])
        assert (want['fused'] != want['prior']).any()
        assert client.set_parameters('completer', goal_likelihood='prior')[0].successful
        marks = client.marks()
        client.call()
        prior = grid_values(client.outputs_for((91, 0), marks)['goal_likelihood'])
        np.testing.assert_array_equal(prior, want['prior'])
        assert wait_diag(client, lambda v: v.get('goal_likelihood') == 'prior')
        assert not client.set_parameters('completer', goal_likelihood='oracle')[0].successful
    finally:
        client.close()
        code = proc.stop()
    assert code == 0 and 'Traceback' not in proc.output, proc.output


def test_robot_pose_none_in_another_frame_and_from_a_best_effort_publisher(tmp_path):
    """goal_status says how the robot pose was used: none before any pose, used from a best-effort
    publisher (odometry often is), frame for a pose in another frame (no tf here)."""
    proc = start_completer(tmp_path, 'backend:=torch', 'threads:=1', 'goal:=bed', 'robot_pose_timeout_s:=0.0')
    client = Client(proc.domain, diagnostics=True)
    goals = Goals(client)
    goals.robot = client.node.create_publisher(
        PoseStamped, 'fastmap/robot_pose', QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT))
    labels = corridor()
    try:
        client.publish_map(label_grid(labels, (101, 0)))
        assert goals.status_for((101, 0))['robot_pose'] == 'none'
        goals.send_robot(5.0, 0.5)
        client.publish_map(label_grid(labels, (102, 0)))
        assert goals.status_for((102, 0))['robot_pose'] == 'used'
        mark = proc.mark()
        goals.send_robot(5.5, 0.5, frame='odom')  # another position: the diagnostics show this one
        client.publish_map(label_grid(labels, (103, 0)))
        status = goals.status_for((103, 0))
        assert status['robot_pose'] == 'frame' and status['state'] == 'exploring', status
        assert "robot pose in frame 'odom', the map is in 'map'" in proc.wait_line('robot pose in frame', start=mark)
    finally:
        client.close()
        code = proc.stop()
    assert code == 0 and 'Traceback' not in proc.output, proc.output


def test_publish_goal_pose_false_offers_no_guidance_topics(tmp_path, maps):
    proc = start_completer(tmp_path, 'backend:=torch', 'threads:=1', 'goal:=bed', 'publish_goal_pose:=false')
    client = Client(proc.domain, diagnostics=True)
    try:
        client.publish_map(label_grid(maps[3], (111, 0)))
        wait_diag(client, lambda v: v.get('maps_completed') == '1')
        user = client.node
        assert user.count_publishers('fastmap/completed_map') == 1
        for name in ('goal_pose', 'frontiers', 'goal_status'):
            assert user.count_publishers(f'fastmap/{name}') == 0, name
        assert 'goal_pose' not in proc.wait_line('outputs under ')
    finally:
        client.close()
        code = proc.stop()
    assert code == 0 and 'Traceback' not in proc.output, proc.output


def test_package_log_lines_reach_rosout(tmp_path):
    """A warning of the package's Python logging (runtime/backends.py: a cached ONNX graph that
    does not load) reaches /rosout through the node logger, with the node's name and WARN level."""
    from fastmap_ros.model.checkpoint import DEFAULT_MODEL
    from fastmap_ros.runtime.backends import cache_paths, file_sha256
    model = tmp_path / 'model.safetensors'
    shutil.copy(DEFAULT_MODEL, model)  # a folder of its own for its cached exports
    paths = cache_paths(str(model), file_sha256(str(model)))
    graph = paths['onnx']
    Path(graph).write_bytes(b'not an onnx graph')
    # the goal prior's and the house completion's graphs there too (corrupt as well): the backend
    # counts as prepared, so the node itself loads the graphs at start and logs what it finds, rather
    # than a background child
    for part in ('prior', 'house'):
        Path(paths[part]).write_bytes(b'not an onnx graph')
    domain = fresh_domain()
    client = Client(domain)
    latched = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)  # as rcl offers /rosout
    rosout = Inbox(client.node, '/rosout', Log, latched)
    proc = Process('completer', ['--ros-args', '-p', 'backend:=onnx', '-p', 'threads:=1',
                                 '-p', f'model_path:={model}'], tmp_path / 'cwd', domain)
    try:
        line = proc.wait_line('unusable')
        assert '[WARN]' in line and f'[{ros_env.logger_name("completer")}]' in line and graph in line, line
        log = rosout.wait(lambda m: 'unusable' in m.msg, timeout=TIMEOUT)
        assert log.name == ros_env.logger_name('completer') and log.level == Log.WARN and graph in log.msg, log
        # it exports the graph again and starts on it (the start-up line: the warning holds 'model ' too)
        proc.wait_line(' params), backend=', timeout=600)
    finally:
        client.close()
        code = proc.stop()
    assert code == 0 and 'Traceback' not in proc.output, proc.output


def change_state(client, transition, node='completer'):
    """What nav2's lifecycle_manager does: lifecycle_msgs/srv/ChangeState; -> success."""
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState
    service = client.node.create_client(ChangeState, f'{node}/change_state')
    try:
        assert service.wait_for_service(timeout_sec=TIMEOUT), 'no change_state service'
        request = ChangeState.Request(transition=Transition(id=getattr(Transition, f'TRANSITION_{transition}')))
        return result_of(service.call_async(request), 600).success
    finally:
        client.node.destroy_client(service)


def lifecycle_state(client, node='completer') -> str:
    from lifecycle_msgs.srv import GetState
    service = client.node.create_client(GetState, f'{node}/get_state')
    try:
        assert service.wait_for_service(timeout_sec=TIMEOUT), 'no get_state service'
        return result_of(service.call_async(GetState.Request())).current_state.label
    finally:
        client.node.destroy_client(service)


def wait_count(count, topic, want):
    deadline = time.monotonic() + TIMEOUT
    while count(topic) != want:
        assert time.monotonic() < deadline, f'{topic}: {count(topic)} endpoints, want {want}'
        time.sleep(0.05)


def test_managed_node_follows_lifecycle_transitions(tmp_path, maps):
    """managed:=true: unconfigured until configure (which loads the model and creates the outputs),
    subscribed only while active, publishing nothing once deactivated, the model freed by cleanup,
    configurable again, and shut down, all through lifecycle_msgs service calls."""
    proc = start_completer(tmp_path, 'managed:=true', 'backend:=torch', 'threads:=1',
                           ready='waiting for a lifecycle manager')
    client = Client(proc.domain)
    pubs, subs = client.node.count_publishers, client.node.count_subscribers
    try:
        assert lifecycle_state(client) == 'unconfigured' and 'model ' not in proc.output
        assert pubs('fastmap/completed_map') == 0 and subs('fastmap/semantic_map') == 0
        assert change_state(client, 'CONFIGURE')
        assert 'model fastmap-default-4L256' in proc.wait_line(STARTUP)
        assert lifecycle_state(client) == 'inactive'
        wait_count(pubs, 'fastmap/completed_map', 1)
        assert subs('fastmap/semantic_map') == 0
        assert client.call().map.info.width == 0  # inactive: the service answers an empty grid
        proc.wait_line('called while the node is inactive')
        assert change_state(client, 'ACTIVATE') and lifecycle_state(client) == 'active'
        msg = label_grid(maps[2], (71, 0))
        check_completion(client.publish_map(msg)['completed_map'], msg)
        assert change_state(client, 'DEACTIVATE') and lifecycle_state(client) == 'inactive'
        wait_count(subs, 'fastmap/semantic_map', 0)
        marks = client.marks()
        assert client.call().map.info.width == 0
        assert client.inbox['completed_map'].mark() == marks['completed_map']
        assert change_state(client, 'CLEANUP') and lifecycle_state(client) == 'unconfigured'
        proc.wait_line('model freed')
        wait_count(pubs, 'fastmap/completed_map', 0)
        # configured and activated again, it completes as before
        assert change_state(client, 'CONFIGURE') and change_state(client, 'ACTIVATE')
        msg = label_grid(maps[3], (72, 0))
        check_completion(client.publish_map(msg)['completed_map'], msg)
        assert change_state(client, 'ACTIVE_SHUTDOWN') and lifecycle_state(client) == 'finalized'
        wait_count(pubs, 'fastmap/completed_map', 0)
    finally:
        client.close()
        code = proc.stop()
    assert code == 0 and 'Traceback' not in proc.output, proc.output


def test_managed_node_that_cannot_configure_stays_unconfigured(tmp_path):
    """A model file that does not load: configure fails with one line and the node stays
    unconfigured (a lifecycle manager reports it); the process goes on until it is stopped."""
    bad = tmp_path / 'bad.safetensors'
    bad.write_bytes(b'not a model')
    proc = start_completer(tmp_path, 'managed:=true', f'model_path:={bad}', ready='waiting for a lifecycle manager')
    client = Client(proc.domain)
    try:
        assert not change_state(client, 'CONFIGURE')
        assert str(bad) in proc.wait_line('cannot configure')
        assert lifecycle_state(client) == 'unconfigured'
    finally:
        client.close()
        code = proc.stop()
    assert code == 0 and 'Traceback' not in proc.output, proc.output

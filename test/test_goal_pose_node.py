"""The installed `completer` publishes where to go: fastmap/goal_pose, fastmap/frontiers and the
images (in the run's namespace, as every name here), checked from another process over DDS."""
import math

import numpy as np
import pytest
from geometry_msgs.msg import PoseArray
from sensor_msgs.msg import Image

from fastmap_ros import settings
from fastmap_ros.completion.colors import labels_to_rgb
from fastmap_ros.completion.goal_pose import frontier_cells
from fastmap_ros.worlds.synthetic_maps import explore_sequence, partial_labels
from msg_adapters import grid_values
from node_process import Client, Inbox, stamp_of, start_completer
from test_node_process import label_grid
from test_node_ros_stack import Goals, wait_diag

RES = 0.05
CHAIR_LABEL = 2


def cell_of(pose, origin=(0.0, 0.0)):
    """(row, col) of a pose on an unrotated grid."""
    return (int(math.floor((pose.position.y - origin[1]) / RES)),
            int(math.floor((pose.position.x - origin[0]) / RES)))


def yaw_of(pose):
    return 2 * math.atan2(pose.orientation.z, pose.orientation.w)


class Guidance(Goals):
    """Goals' inboxes and robot pose (volatile, stamped with the clock: the node stops using it after
    robot_pose_timeout_s; a latched pose would never go stale, a latched source sends on change), and
    the frontiers and images."""

    def __init__(self, client):
        super().__init__(client)
        self.frontiers = Inbox(client.node, 'fastmap/frontiers', PoseArray)
        self.images = {name: Inbox(client.node, f'fastmap/{name}/image', Image)
                       for name in ('completed_map', 'goal_likelihood')}


@pytest.fixture(scope='module')
def chair_node(tmp_path_factory):
    proc = start_completer(tmp_path_factory.mktemp('goal_pose'), 'backend:=torch', 'goal:=chair')
    client = Client(proc.domain, diagnostics=True)
    yield proc, client, Guidance(client)
    client.close()
    proc.kill()


def room_with_a_chair():
    labels = np.full((60, 80), 1, np.int8)
    labels[:, :2] = labels[:, -2:] = labels[:2] = labels[-2:] = 0  # walls
    labels[28:33, 60:65] = CHAIR_LABEL
    return labels


def test_seen_goal_gives_a_pose_next_to_it_facing_it(chair_node):
    proc, client, guide = chair_node
    labels = room_with_a_chair()
    guide.send_robot(0.5, 1.5)  # row 30, col 10: left of the chair
    msg = label_grid(labels, (11, 0))
    client.publish_map(msg)
    pose = guide.goal_pose.wait(lambda m: stamp_of(m) == (11, 0)).pose
    row, col = cell_of(pose)
    assert labels[row, col] == 1
    chair = np.argwhere(labels == CHAIR_LABEL)
    assert np.hypot(*(chair - (row, col)).T).min() * RES <= 0.55
    assert col < 60 and abs(yaw_of(pose)) < 0.8  # on the robot's side, facing +x (the chair)
    frontiers = guide.frontiers.wait(lambda m: stamp_of(m) == (11, 0))
    assert frontiers.header.frame_id == 'map' and len(frontiers.poses) == 1
    assert frontiers.poses[0].position == pose.position


def test_unseen_goal_gives_a_frontier_pose_near_high_likelihood(chair_node):
    proc, client, guide = chair_node
    # no robot: an earlier test's robot pose must be stale (robot_pose_timeout_s), so that the pose is
    # the frontier nearest the most likely region (with a robot, path length weighs against the gain)
    timeout = settings.default('robot_pose_timeout_s')
    # (diagnostics from now on: those from before the first pose have no age at all)
    wait_diag(client, lambda v: float(v.get('robot_pose_age_s', 0.0)) > timeout + 0.5, timeout=timeout + 30.0,
              start=client.diag.mark())
    _, truth, masks = explore_sequence(21, 224, 224)
    labels = partial_labels(truth, masks[3])
    labels[labels == CHAIR_LABEL] = 1  # no chair seen yet
    msg = label_grid(labels, (12, 0))
    likelihood = grid_values(client.publish_map(msg)['goal_likelihood']).astype(np.float32) / 100
    stamp = (12, 0)
    pose = guide.goal_pose.wait(lambda m: stamp_of(m) == stamp).pose
    frontiers = guide.frontiers.wait(lambda m: stamp_of(m) == stamp)
    status = guide.status_for(stamp)
    assert status['robot_pose'] == 'stale', status
    observed = labels != -1
    front = frontier_cells(observed, labels == 1)
    row, col = cell_of(pose)
    assert front[row, col], 'the pose is on a frontier of the input map'
    assert len(frontiers.poses) >= 2 and frontiers.poses[0].position == pose.position
    # its gain (highest likelihood in unseen space within 1.5 m) is among the frontiers' best
    unseen = np.where(observed, 0, likelihood)
    r = int(1.5 / RES)

    def gain(y, x):
        return unseen[max(0, y - r):y + r + 1, max(0, x - r):x + r + 1].max()

    gains = [gain(y, x) for y, x in np.argwhere(front)]
    assert gain(row, col) >= 0.5 * max(gains) > 0


def test_images_follow_the_completed_map(chair_node):
    proc, client, guide = chair_node
    msg = label_grid(room_with_a_chair(), (13, 0))
    out = client.publish_map(msg)
    image = guide.images['completed_map'].wait(lambda m: stamp_of(m) == (13, 0))
    heat = guide.images['goal_likelihood'].wait(lambda m: stamp_of(m) == (13, 0))
    completed = grid_values(out['completed_map'])
    for img in (image, heat):
        assert (img.encoding, img.height, img.width, img.step) == ('rgb8', 60, 80, 240)
    rgb = np.frombuffer(bytes(image.data), np.uint8).reshape(60, 80, 3)
    np.testing.assert_array_equal(rgb, labels_to_rgb(completed)[::-1])  # north up


def test_no_goal_no_pose_and_images_off(tmp_path):
    proc = start_completer(tmp_path, 'backend:=torch', 'threads:=1', 'publish_images:=false')
    client = Client(proc.domain, diagnostics=True)
    guide = Guidance(client)
    try:
        client.publish_map(label_grid(room_with_a_chair(), (21, 0)))
        # the completion is over (guidance is published before its diagnostics) with no goal: nothing
        wait_diag(client, lambda v: v.get('maps_completed') == '1' and v.get('goal_state') == 'none')
        assert guide.goal_pose.count() == 0 and guide.frontiers.count() == 0
        assert all(inbox.count() == 0 for inbox in guide.images.values())
        client.set_goal('chair')  # the node completes the latest map again: now there is a pose
        guide.goal_pose.wait(lambda m: stamp_of(m) == (21, 0))
    finally:
        client.close()
        code = proc.stop()
    assert code == 0, proc.output
    assert 'Traceback' not in proc.output

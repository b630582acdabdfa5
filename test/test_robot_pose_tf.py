"""The robot pose through tf (ros/robot_pose.py), where tf2_ros can be imported. tf2_ros is not among
this environment's wheels, so a stand-in with its interface (Buffer.lookup_transform,
TransformListener, TransformException) is put in sys.modules; the node's own code runs unchanged."""
import math
import sys
import types

import pytest
import rclpy
from geometry_msgs.msg import PoseStamped, TransformStamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

import ros_env
from fastmap_ros.ros.logs import Throttle
from fastmap_ros.ros.robot_pose import apply_transform, RobotPoseSource
from msg_adapters import GridInfo

MAP = GridInfo(200, 200, 0.05, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0), 'map')  # 10 x 10 m


def fake_tf2_ros():
    module = types.ModuleType('tf2_ros')

    class TransformException(Exception):
        pass

    class LookupException(TransformException):
        pass

    class Buffer:
        def __init__(self):
            self.transforms = {}  # (target, source) -> TransformStamped

        def lookup_transform(self, target, source, time):
            if (target, source) not in self.transforms:
                raise LookupException(f'"{source}" passed to lookupTransform argument source_frame does not exist')
            return self.transforms[target, source]

    class TransformListener:
        def __init__(self, buffer, node):
            self.buffer, self.node = buffer, node

    module.TransformException, module.LookupException = TransformException, LookupException
    module.Buffer, module.TransformListener = Buffer, TransformListener
    return module


def transform(node, x, y, yaw, age_s=0.0):
    t = TransformStamped()
    t.header.stamp = (node.get_clock().now() - rclpy.duration.Duration(seconds=age_s)).to_msg()
    t.transform.translation.x, t.transform.translation.y = x, y
    t.transform.rotation.z, t.transform.rotation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    return t


@pytest.fixture
def source(monkeypatch):
    monkeypatch.setitem(sys.modules, 'tf2_ros', fake_tf2_ros())
    context = Context()
    rclpy.init(context=context)
    node = Node('pose_tf_test', context=context, **ros_env.node_options())
    warnings = []
    pose = RobotPoseSource(node, 'robot_pose_tf', 'PoseStamped', 5.0,
                           lambda key, status, line: warnings.append(line), Throttle(), 'base_link', 0.5)
    pose.start()
    yield node, pose, warnings
    pose.stop()
    node.destroy_node()
    rclpy.try_shutdown(context=context)


def test_apply_transform_rotates_then_translates():
    t = transform(types.SimpleNamespace(get_clock=lambda: rclpy.clock.Clock()), 1.0, 2.0, math.pi / 2).transform
    assert apply_transform(t, 1.0, 0.0) == pytest.approx((1.0, 3.0))
    assert apply_transform(t, 0.0, 1.0) == pytest.approx((0.0, 2.0))


def test_with_no_pose_on_the_topic_the_base_frame_is_looked_up(source):
    node, pose, warnings = source
    assert pose.has_tf and pose.cell(MAP, 'map') == (None, 'none') and 'base_link' in warnings[-1]
    buffer = pose._tf[1]
    buffer.transforms['map', 'base_link'] = transform(node, 3.0, 4.0, 0.3)
    xy, use = pose.cell(MAP, 'map')
    assert use == 'used' and xy == pytest.approx((3.0, 4.0))
    buffer.transforms['map', 'base_link'] = transform(node, 3.0, 4.0, 0.3, age_s=2.0)  # > transform_tolerance
    assert pose.cell(MAP, 'map') == (None, 'stale') and 'transform_tolerance' in warnings[-1]
    buffer.transforms['map', 'base_link'] = transform(node, 30.0, 4.0, 0.0)
    assert pose.cell(MAP, 'map') == (None, 'off_map')


def test_a_topic_pose_in_another_frame_is_transformed(source):
    node, pose, warnings = source
    qos = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(PoseStamped, "robot_pose_tf", qos)
    msg = PoseStamped()
    msg.header.frame_id = 'odom'
    msg.header.stamp = node.get_clock().now().to_msg()
    msg.pose.position.x, msg.pose.position.y = 1.0, 0.0
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    for _ in range(200):
        pub.publish(msg)
        executor.spin_once(timeout_sec=0.05)
        if pose.latest is not None:
            break
    assert pose.latest is not None
    assert pose.cell(MAP, 'map') == (None, 'frame') and "'odom'" in warnings[-1]
    pose._tf[1].transforms['map', 'odom'] = transform(node, 2.0, 5.0, math.pi / 2)
    xy, use = pose.cell(MAP, 'map')
    assert use == 'used' and xy == pytest.approx((2.0, 6.0))
    executor.shutdown()

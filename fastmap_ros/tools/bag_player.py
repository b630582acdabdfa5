"""Bag rows replayed into a running completer node over DDS, paced by the node, and the outputs
collected (the demo; tests and benchmarks use it too)."""
import threading
import time

from fastmap_ros import settings
from fastmap_ros.offline.bag_io import GRID_TYPE, STRING_TYPE

GOAL_TOPIC = settings.GOAL_TOPIC


def read_rows(path) -> list:
    """-> [(topic, msgtype, timestamp ns, raw CDR bytes)] of a rosbag2 bag, in time order."""
    from rosbags.rosbag2 import Reader
    with Reader(path) as reader:
        rows = [(c.topic, c.msgtype, t, bytes(raw)) for c, t, raw in reader.messages()]
    return sorted(rows, key=lambda r: r[2])


class TopicLog:
    """Every message received on one topic (and when: time.perf_counter() at its receipt), and
    waiting for one that matches."""

    def __init__(self, node, topic, msg_type, qos):
        self.msgs = []
        self.times = []
        self.cond = threading.Condition()
        self.topic = topic
        self.sub = node.create_subscription(msg_type, topic, self._on_msg, qos)

    def _on_msg(self, msg):
        with self.cond:
            self.msgs.append(msg)
            self.times.append(time.perf_counter())
            self.cond.notify_all()

    def mark(self) -> int:
        with self.cond:
            return len(self.msgs)

    def wait(self, pred=lambda m: True, start=0, timeout=60.0):
        """The first message from index `start` on for which pred is true; AssertionError if none
        arrives in time."""
        deadline = time.monotonic() + timeout
        with self.cond:
            while True:
                for msg in self.msgs[start:]:
                    if pred(msg):
                        return msg
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f'no matching message on {self.topic} in {timeout:.0f} s '
                                         f'({len(self.msgs)} received)')
                self.cond.wait(left)


def stamp_of(msg) -> tuple:
    return (msg.header.stamp.sec, msg.header.stamp.nanosec)


class BagPlayer:
    """Replays bag rows into a running (in-process) completer node over DDS, paced by the node:
    after a goal it waits until the node uses it, after a map until its outputs arrive."""

    def __init__(self, client, completer, timeout=60.0):
        from nav_msgs.msg import OccupancyGrid
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import String
        self.client, self.completer, self.timeout = client, completer, timeout
        self.types = {GRID_TYPE: OccupancyGrid, STRING_TYPE: String}
        self.input_qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                                    durability=DurabilityPolicy.VOLATILE)
        latched = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.outputs = {name: TopicLog(client, completer.output_topic(name), OccupancyGrid, latched)
                        for name in completer.output_names}
        self.publishers = {}

    def publisher(self, topic, msg_type, wait=True):
        if topic not in self.publishers:
            self.publishers[topic] = self.client.create_publisher(msg_type, topic, self.input_qos)
        pub = self.publishers[topic]
        deadline = time.monotonic() + self.timeout
        while wait and pub.get_subscription_count() < 1:
            if time.monotonic() > deadline:
                raise AssertionError(f'nobody subscribes {topic}')
            time.sleep(0.02)
        return pub

    def marks(self) -> dict:
        return {name: log.mark() for name, log in self.outputs.items()}

    def wait_outputs(self, stamp, marks) -> dict:
        """Each output grid with this stamp that arrived after marks."""
        return {name: log.wait(lambda m: stamp_of(m) == stamp, marks[name], self.timeout)
                for name, log in self.outputs.items()}

    def set_goal(self, text, topic=GOAL_TOPIC) -> str:
        """Publish a goal string and wait until the node has taken it; -> the goal it now uses."""
        from std_msgs.msg import String
        from fastmap_ros.completion.goals import format_goal, parse_goal
        names = self.completer.layer_names
        expected = format_goal(parse_goal(text, names), names)
        self.publisher(topic, String).publish(String(data=text))
        deadline = time.monotonic() + self.timeout
        while self.completer.goal_text != expected:
            if time.monotonic() > deadline:
                raise AssertionError(f'the node did not take goal {text!r}')
            time.sleep(0.01)
        return expected

    def publish_maps(self, msgs: dict) -> dict:
        """Publish {topic: OccupancyGrid} of one stamp; -> that stamp's outputs."""
        marks = self.marks()
        for topic, msg in msgs.items():
            self.publisher(topic, type(msg)).publish(msg)
        return self.wait_outputs(stamp_of(next(iter(msgs.values()))), marks)

    def play(self, rows, goal_topic=GOAL_TOPIC, on_map=None) -> list:
        """-> [(input msgs {topic: msg}, outputs {name: msg}, goal text)] per map in the bag.
        Maps of one timestamp (layer grids) go out together; other topics are replayed as is."""
        from rclpy.serialization import deserialize_message
        done, goal, i = [], self.completer.goal_text, 0
        while i < len(rows):
            topic, msgtype, ns, raw = rows[i]
            if msgtype not in self.types:
                i += 1
                continue
            if topic == goal_topic:
                goal = self.set_goal(deserialize_message(raw, self.types[msgtype]).data, topic)
                i += 1
            elif msgtype == GRID_TYPE:
                group = [r for r in rows[i:] if r[2] == ns and r[1] == GRID_TYPE]
                msgs = {r[0]: deserialize_message(r[3], self.types[GRID_TYPE]) for r in group}
                outs = self.publish_maps(msgs)
                done.append((msgs, outs, goal))
                if on_map:
                    on_map(msgs, outs, goal)
                i += len(group)
            else:  # unrelated topics are replayed too; nobody needs to listen
                self.publisher(topic, self.types[msgtype], wait=False).publish(
                    deserialize_message(raw, self.types[msgtype]))
                i += 1
        return done

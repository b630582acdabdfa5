"""`python -m fastmap_ros demo [--bag PATH] [--output demo.png]`: start the completer node
in-process, replay a bundled bag into it over DDS, and draw the last partial map, its completion
and the goal likelihood side by side.

The demo runs in a ROS domain of its own (--domain-id, default one derived from the process id)
restricted to this machine, so it never feeds maps into a robot's running system.
"""
import argparse
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

PACKAGE_DIR = Path(__file__).resolve().parent
DEFAULT_BAG = 'explore_labels.mcap'
MAP_TOPIC = '/fastmap/semantic_map'
GOAL_TOPIC = '/fastmap/goal'
GRID_TYPE = 'nav_msgs/msg/OccupancyGrid'
STRING_TYPE = 'std_msgs/msg/String'

# RGB per label value: -1 unknown, 0 observed with no layer, 1 + i layer i
UNKNOWN_RGB = (70, 70, 78)
EMPTY_RGB = (250, 250, 250)
LAYER_RGB = [
    (222, 210, 188),  # floor
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
    (174, 199, 232), (255, 187, 120), (152, 223, 138), (255, 152, 150), (197, 176, 213),
]


def label_palette() -> np.ndarray:
    """(18, 3) uint8 colours indexed by label + 1."""
    return np.array([UNKNOWN_RGB, EMPTY_RGB] + LAYER_RGB, np.uint8)


def labels_to_rgb(labels: np.ndarray) -> np.ndarray:
    pal = label_palette()
    return pal[np.clip(labels.astype(np.int16) + 1, 0, len(pal) - 1)]


def percent_to_rgb(percent: np.ndarray) -> np.ndarray:
    """0..100 -> a black-red-yellow-white ramp; -1 (unknown) grey."""
    t = np.clip(percent.astype(np.float32) / 100.0, 0, 1)
    rgb = np.stack([np.clip(3 * t, 0, 1), np.clip(3 * t - 1, 0, 1), np.clip(3 * t - 2, 0, 1)], -1)
    rgb = (rgb * 255).astype(np.uint8)
    rgb[percent < 0] = UNKNOWN_RGB
    return rgb


def render(partial, completed, likelihood, layer_names, goal='', path='demo.png', scale=None):
    """Write partial | completed | likelihood (row 0 = map origin, drawn at the bottom) with a
    legend of the layers present; -> path."""
    from PIL import Image, ImageDraw, ImageFont
    h, w = partial.shape
    scale = scale or max(1, int(np.ceil(360 / max(h, w))))
    panels = [labels_to_rgb(partial), labels_to_rgb(completed), percent_to_rgb(likelihood)]
    titles = ['partial map (input)', 'completed map', f'goal likelihood: {goal or "no goal"}']
    pad, top, legend_h = 8, 24, 22
    pw, ph = w * scale, h * scale
    canvas = Image.new('RGB', (3 * pw + 4 * pad, top + ph + pad + 2 * legend_h + pad), 'white')
    draw = ImageDraw.Draw(canvas)
    font = ImageFont.load_default(size=14)
    for k, (rgb, title) in enumerate(zip(panels, titles)):
        img = Image.fromarray(np.ascontiguousarray(rgb[::-1])).resize((pw, ph), Image.NEAREST)
        x = pad + k * (pw + pad)
        canvas.paste(img, (x, top))
        draw.text((x, 4), title, fill='black', font=font)
    present = sorted(set(np.unique(completed).tolist()) | set(np.unique(partial).tolist()))
    entries = [('unknown', UNKNOWN_RGB)] * (-1 in present) + [('empty', EMPTY_RGB)]
    entries += [(layer_names[v - 1], LAYER_RGB[v - 1]) for v in present if 1 <= v <= len(layer_names)]
    x, y = pad, top + ph + pad
    for name, rgb in entries:
        width = 18 + int(draw.textlength(name, font=font)) + 14
        if x + width > canvas.width:
            x, y = pad, y + legend_h
        draw.rectangle([x, y + 3, x + 12, y + 15], fill=tuple(rgb), outline='black')
        draw.text((x + 16, y), name, fill='black', font=font)
        x += width
    canvas.save(path)
    return path


def bag_candidates(name: str) -> list:
    """Where a bundled bag can be: the source tree, then the installed share/fastmap_ros/bags."""
    places = [PACKAGE_DIR.parent / 'bags']
    try:
        from ament_index_python.packages import get_package_share_directory
        places.append(Path(get_package_share_directory('fastmap_ros')) / 'bags')
    except Exception:  # no ament index (AMENT_PREFIX_PATH unset) or package not installed
        pass
    places.append(Path(sys.prefix) / 'share' / 'fastmap_ros' / 'bags')
    return [p / name for p in places]


def default_bag() -> Path:
    for path in bag_candidates(DEFAULT_BAG):
        if path.exists():
            return path
    raise SystemExit(f'no bundled bag {DEFAULT_BAG} found (looked in '
                     f'{", ".join(str(p.parent) for p in bag_candidates(DEFAULT_BAG))}); use --bag')


def read_rows(path) -> list:
    """-> [(topic, msgtype, timestamp ns, raw CDR bytes)] of a rosbag2 bag, in time order."""
    from rosbags.rosbag2 import Reader
    with Reader(path) as reader:
        rows = [(c.topic, c.msgtype, t, bytes(raw)) for c, t, raw in reader.messages()]
    return sorted(rows, key=lambda r: r[2])


class TopicLog:
    """Every message received on one topic, and waiting for one that matches."""

    def __init__(self, node, topic, msg_type, qos):
        self.msgs = []
        self.cond = threading.Condition()
        self.topic = topic
        self.sub = node.create_subscription(msg_type, topic, self._on_msg, qos)

    def _on_msg(self, msg):
        with self.cond:
            self.msgs.append(msg)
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
        from .goals import format_goal, parse_goal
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


def input_labels(msgs: dict, layer_names) -> np.ndarray:
    """The label grid of one input (a label grid, or the layer grids of one stamp)."""
    from msg_adapters import grid_values, layers_to_labels, stack_layer_grids
    from .pipeline import layer_topics
    if len(msgs) == 1:
        return grid_values(next(iter(msgs.values()))).copy()
    ordered = [msgs[t] for t in layer_topics(MAP_TOPIC, layer_names)]
    probs, observed, _ = stack_layer_grids(ordered, len(layer_names))
    return layers_to_labels(probs, observed=observed)


def main(argv=None):
    ap = argparse.ArgumentParser(prog='python -m fastmap_ros demo', description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--bag', default=None, help=f'rosbag2 bag (default: bundled {DEFAULT_BAG})')
    ap.add_argument('--output', default='demo.png', help='PNG to write (default: demo.png)')
    ap.add_argument('--goal', default=None, help='goal to use instead of the bag\'s goal messages')
    ap.add_argument('--model', default='', help='model .safetensors (default: the shipped one)')
    ap.add_argument('--threads', type=int, default=2)
    ap.add_argument('--backend', default='torch',
                    help='node backend (default torch: a short demo does not wait for an ONNX export)')
    ap.add_argument('--domain-id', type=int, default=None,
                    help='ROS_DOMAIN_ID for the demo (default: 100 + pid %% 100)')
    args = ap.parse_args(argv)
    bag = Path(args.bag) if args.bag else default_bag()
    rows = read_rows(bag)
    topics = {r[0] for r in rows if r[1] == GRID_TYPE}
    if not topics:
        raise SystemExit(f'{bag} has no nav_msgs/msg/OccupancyGrid messages')
    layers = MAP_TOPIC not in topics
    if args.goal is not None:
        rows = [r for r in rows if r[0] != GOAL_TOPIC]
    os.environ['ROS_DOMAIN_ID'] = str(args.domain_id if args.domain_id is not None
                                      else 100 + os.getpid() % 100)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from msg_adapters import grid_values
    from .completer_node import CompleterNode, make_executor

    context = Context()
    rclpy.init(args=['fastmap_demo'], context=context)
    nodes, executor, thread = [], None, None
    try:
        params = [Parameter('threads', value=args.threads), Parameter('model_path', value=args.model),
                  Parameter('backend', value=args.backend),
                  Parameter('input_format', value='layers' if layers else 'labels')]
        if args.goal is not None:
            params.append(Parameter('goal', value=args.goal))
        node = CompleterNode('completer', context=context, parameter_overrides=params)
        client = Node('fastmap_demo_player', context=context)
        nodes = [node, client]
        executor = make_executor(context)
        for n in nodes:
            executor.add_node(n)
        thread = threading.Thread(target=executor.spin, daemon=True)
        thread.start()
        player = BagPlayer(client, node)
        print(f'replaying {bag} ({len(rows)} messages, {"layer" if layers else "label"} grids)')
        done = player.play(rows, on_map=lambda msgs, outs, goal: print(
            f'  map {stamp_of(next(iter(msgs.values())))}: completed, goal {goal or "none"}'))
        if not done:
            raise SystemExit(f'{bag}: no map was completed')
        msgs, outs, goal = done[-1]
        path = render(input_labels(msgs, node.layer_names), grid_values(outs['completed_map']),
                      grid_values(outs['goal_likelihood']), node.layer_names, goal, args.output)
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=2.0)
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown(context=context)
        if thread is not None:
            thread.join(timeout=5.0)
    print(os.path.abspath(path))
    return 0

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
from pathlib import Path

import numpy as np

from fastmap_ros import settings
from fastmap_ros.offline.bag_io import GRID_TYPE
from fastmap_ros.tools.bag_player import BagPlayer, read_rows, stamp_of

PACKAGE_DIR = Path(__file__).resolve().parents[1]  # fastmap_ros
DEFAULT_BAG = 'explore_labels.mcap'
MAP_TOPIC = settings.INPUT_TOPIC
GOAL_TOPIC = settings.GOAL_TOPIC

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


def input_labels(msgs: dict, layer_names) -> np.ndarray:
    """The label grid of one input (a label grid, or the layer grids of one stamp)."""
    from msg_adapters import grid_values, layers_to_labels, stack_layer_grids
    from fastmap_ros.completion.topics import layer_topics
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
    from fastmap_ros.ros.completer_node import CompleterNode, make_executor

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

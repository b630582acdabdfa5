"""`python -m fastmap_ros demo [--bag PATH | --floor NPZ NAME] [--output demo.png]`: start the
completer node in-process, replay partial maps into it over DDS, and draw four panels side by side:
the last partial map with the robot's path, its completion, the ground truth and the goal
likelihood.

The default bag (bags/demo_home.mcap) is a generated home explored through its doorways; it also
carries the ground truth (/fastmap/ground_truth) and the path (/fastmap/robot_path), which are drawn,
not replayed. `--floor ../shared/data/gibson/train_maps.npz Merom_0` does the same for a Gibson
floor: it is explored with the same code (fastmap_ros.worlds.homes.explore_home) and completed
through the node. A bag without ground truth gives three panels.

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
from fastmap_ros.completion.colors import EMPTY_RGB, LAYER_RGB, labels_to_rgb, percent_to_rgb, UNKNOWN_RGB
from fastmap_ros.offline.bag_io import GRID_TYPE, STRING_TYPE
from fastmap_ros.tools.bag_player import BagPlayer, read_rows, stamp_of

PACKAGE_DIR = Path(__file__).resolve().parents[1]  # fastmap_ros
DEFAULT_BAG = 'demo_home.mcap'
MAP_TOPIC = settings.INPUT_TOPIC
GOAL_TOPIC = settings.GOAL_TOPIC
TRUTH_TOPIC = '/fastmap/ground_truth'  # drawn, not replayed
ROBOT_PATH_TOPIC = '/fastmap/robot_path'
PATH_TYPE = 'nav_msgs/msg/Path'
T0_NS = 1_700_000_000 * 10**9
EDGE_RGB, PATH_RGB, GOAL_EDGE_RGB = (20, 20, 20), (0, 0, 0), (0, 230, 255)


def _upscale(mask: np.ndarray, size) -> np.ndarray:
    """bool (H, W) with row 0 at the bottom -> bool image pixels of size (w, h), row 0 at the top."""
    from PIL import Image
    img = Image.fromarray(np.ascontiguousarray(mask[::-1]).astype(np.uint8) * 255)
    return np.asarray(img.resize(size, Image.NEAREST)) > 0


def _edge(mask: np.ndarray, size, width=2) -> np.ndarray:
    from scipy import ndimage
    up = _upscale(mask, size)
    return up & ~ndimage.binary_erosion(up, iterations=width, border_value=1)


def _panel(rgb, size, seen=None, route=None, goal_cells=None):
    """One panel: colours, the edge of the seen area, the goal's true outline, the robot's path."""
    from PIL import Image, ImageDraw
    img = np.asarray(Image.fromarray(np.ascontiguousarray(rgb[::-1])).resize(size, Image.NEAREST)).copy()
    if seen is not None and not seen.all():
        img[_edge(seen, size)] = EDGE_RGB
    if goal_cells is not None and goal_cells.any():
        img[_edge(goal_cells, size, 3)] = GOAL_EDGE_RGB
    img = Image.fromarray(img)
    if route is not None and len(route) > 1:
        h = rgb.shape[0]
        sy, sx = size[1] / rgb.shape[0], size[0] / rgb.shape[1]
        points = [((x + 0.5) * sx, (h - y - 0.5) * sy) for y, x in route]
        draw = ImageDraw.Draw(img)
        draw.line(points, fill=PATH_RGB, width=3)
        for (x, y), fill in ((points[0], (255, 255, 255)), (points[-1], PATH_RGB)):
            draw.ellipse([x - 6, y - 6, x + 6, y + 6], fill=fill, outline=PATH_RGB, width=2)
    return img


def completion_agreement(partial, completed, truth) -> float:
    """Share of the cells the robot did not see, inside the home (labelled in the truth or in the
    completion), that the completion labels as the truth does."""
    cells = (partial < 0) & ((truth > 0) | (completed > 0))
    return float((completed[cells] == truth[cells]).mean()) if cells.any() else float('nan')


class _Legend:
    """Swatches and text laid out left to right, wrapping at the canvas' width."""

    def __init__(self, draw, font, x0, y, right):
        self.draw, self.font, self.x0, self.x, self.y, self.right = draw, font, x0, x0, y, right

    def item(self, text, fill=None, outline='black', width=1, line=False):
        step = 18 + int(self.draw.textlength(text, font=self.font)) + 18
        if self.x + step > self.right:
            self.newline()
        x, y = self.x, self.y
        if line:
            self.draw.line([x, y + 10, x + 13, y + 10], fill=outline, width=3)
        else:
            self.draw.rectangle([x, y + 3, x + 13, y + 16], fill=fill, outline=outline, width=width)
        self.draw.text((x + 18, y), text, fill='black', font=self.font)
        self.x += step

    def newline(self, gap=24):
        self.x, self.y = self.x0, self.y + gap


def render(partial, completed, likelihood, layer_names, goal='', path='demo.png', scale=None,
           truth=None, route=None):
    """Write partial | completed | ground truth (when given) | goal likelihood, row 0 (the map
    origin) at the bottom, with titles, a legend and a caption; -> path. route: (N, 2) cells
    (y, x) the robot drove through, drawn on the partial map."""
    from PIL import Image, ImageDraw, ImageFont
    h, w = partial.shape
    scale = scale or 440 / max(h, w)
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    seen = partial >= 0
    first_goal = goal.split(',')[0].strip()
    goal_layer = next((k for k, name in enumerate(layer_names) if first_goal and name == first_goal), None)
    goal_cells = None if truth is None or goal_layer is None else truth == goal_layer + 1
    panels = [(_panel(labels_to_rgb(partial), size, route=route), '1  partial map: what the robot saw'),
              (_panel(labels_to_rgb(completed), size, seen), '2  completed by FastMap')]
    if truth is not None:
        panels.append((_panel(labels_to_rgb(truth), size, seen), '3  ground truth'))
    panels.append((_panel(percent_to_rgb(likelihood), size, seen, goal_cells=goal_cells),
                   f'{len(panels) + 1}  goal likelihood: {goal or "no goal"}'))
    pad, top = 12, 32
    pw, ph = size
    canvas = Image.new('RGB', (max(len(panels) * (pw + pad) + pad, 900), top + ph + 200), 'white')
    draw = ImageDraw.Draw(canvas)
    font, bold = ImageFont.load_default(size=15), ImageFont.load_default(size=18)
    for k, (img, title) in enumerate(panels):
        x = pad + k * (pw + pad)
        canvas.paste(img, (x, top))
        draw.text((x, 7), title, fill='black', font=bold)
    present = set(np.unique(completed).tolist()) | set(np.unique(partial).tolist())
    present |= set(np.unique(truth).tolist()) if truth is not None else set()
    legend = _Legend(draw, font, pad, top + ph + pad, canvas.width - pad)
    if -1 in present:
        legend.item('not seen', UNKNOWN_RGB)
    legend.item('no layer (walls, outside)', EMPTY_RGB)
    for v in sorted(present):
        if 1 <= v <= len(layer_names):
            legend.item(layer_names[v - 1], tuple(LAYER_RGB[v - 1]))
    legend.newline(28)
    if route is not None:
        legend.item('robot path (start: white dot)', outline=PATH_RGB, line=True)
    legend.item('edge of what the robot saw', outline=EDGE_RGB, width=2)
    if goal_cells is not None and goal_cells.any():
        legend.item(f'where the {first_goal} really is', outline=GOAL_EDGE_RGB, width=3)
    legend.item('goal likelihood 0%', (0, 0, 0))
    legend.item('100%', (255, 255, 255))
    legend.newline(30)
    caption = 'Dark grey in 1 is what the robot has not seen; the model fills it in (2).'
    if truth is not None:
        caption = caption[:-2] + '), to be compared with the ground truth (3).'
        share = 100 * completion_agreement(partial, completed, truth)
        caption += f' Of the unseen cells inside the home, {share:.0f}% are completed with their true label.'
    y = legend.y
    for line in _wrap(draw, caption, font, canvas.width - 2 * pad):
        draw.text((pad, y), line, fill='black', font=font)
        y += 22
    canvas.crop((0, 0, canvas.width, y + pad)).save(path)
    return path


def _wrap(draw, text, font, width) -> list:
    lines, line = [], ''
    for word in text.split():
        if line and draw.textlength(f'{line} {word}', font=font) > width:
            lines.append(line)
            line = word
        else:
            line = f'{line} {word}'.strip()
    return lines + [line]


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


def bag_inputs(bag: Path) -> tuple:
    """-> (rows to replay, truth labels or None, path cells (N, 2) or None) of a bag."""
    from nav_msgs.msg import OccupancyGrid, Path as PathMsg
    from rclpy.serialization import deserialize_message
    from msg_adapters import grid_info, grid_values
    rows = read_rows(bag)
    truth = [r for r in rows if r[0] == TRUTH_TOPIC and r[1] == GRID_TYPE]
    paths = [r for r in rows if r[0] == ROBOT_PATH_TOPIC and r[1] == PATH_TYPE]
    rows = [r for r in rows if r[0] not in (TRUTH_TOPIC, ROBOT_PATH_TOPIC)]
    labels = route = None
    if truth:
        msg = deserialize_message(truth[-1][3], OccupancyGrid)
        labels, info = grid_values(msg).copy(), grid_info(msg)
        if paths:  # poses in metres -> cells of the (unrotated) grid
            poses = deserialize_message(paths[-1][3], PathMsg).poses
            route = np.array([[(p.pose.position.y - info.origin[1]) / info.resolution - 0.5,
                               (p.pose.position.x - info.origin[0]) / info.resolution - 0.5] for p in poses])
    return rows, labels, route


def floor_inputs(npz: str, name: str, steps: int = 4, seed: int = 0) -> tuple:
    """A floor of a 16-layer map archive (such as Gibson's train_maps.npz) explored along a path:
    -> (rows: a goal and partial label grids on MAP_TOPIC, truth labels, path cells)."""
    from nav_msgs.msg import OccupancyGrid
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String
    from msg_adapters import fill_grid, GridInfo, layers_to_labels
    from fastmap_ros.worlds.homes import explore_home, goal_to_find
    from fastmap_ros.model.layers import RESOLUTION_M
    with np.load(npz) as archive:
        if name not in archive.files:
            floors = ', '.join(k for k in archive.files if k != '__meta__')
            raise SystemExit(f'{npz} has no floor {name!r} (it has {floors})')
        layers = archive[name].astype(bool)
    truth = layers_to_labels(layers, threshold=0.5)
    masks, path = explore_home(layers, None, seed=seed, steps=steps)
    h, w = truth.shape
    origin = (-w * RESOLUTION_M / 2, -h * RESOLUTION_M / 2, 0.0, 0.0, 0.0, 0.0, 1.0)
    goal = String(data=goal_to_find(layers, masks[-1]))
    rows = [(GOAL_TOPIC, STRING_TYPE, T0_NS, serialize_message(goal))]
    for k, seen in enumerate(masks):
        ns = T0_NS + (k + 1) * 10**9
        info = GridInfo(w, h, RESOLUTION_M, origin, 'map', (ns // 10**9, ns % 10**9))
        rows.append((MAP_TOPIC, GRID_TYPE, ns,
                     serialize_message(fill_grid(OccupancyGrid(), info, np.where(seen, truth, -1)))))
    return rows, truth, path


def main(argv=None):
    ap = argparse.ArgumentParser(prog='python -m fastmap_ros demo', description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    source = ap.add_mutually_exclusive_group()
    source.add_argument('--bag', default=None, help=f'rosbag2 bag (default: bundled {DEFAULT_BAG})')
    source.add_argument('--floor', nargs=2, metavar=('NPZ', 'NAME'), default=None,
                        help='a floor of a 16-layer map archive, explored along a path, e.g. '
                             '../shared/data/gibson/train_maps.npz Merom_0')
    ap.add_argument('--output', default='demo.png', help='PNG to write (default: demo.png)')
    ap.add_argument('--goal', default=None, help='goal to use instead of the bag\'s goal messages')
    ap.add_argument('--model', default='', help='model .safetensors (default: the shipped one)')
    ap.add_argument('--threads', type=int, default=2)
    ap.add_argument('--backend', default='torch',
                    help='node backend (default torch: a short demo does not wait for an ONNX export)')
    ap.add_argument('--domain-id', type=int, default=None,
                    help='ROS_DOMAIN_ID for the demo (default: 100 + pid %% 100)')
    args = ap.parse_args(argv)
    domain = args.domain_id if args.domain_id is not None else 100 + os.getpid() % 100
    # the domain goes to the demo's own context, not to the environment of the calling process; the
    # discovery range is read from the environment only, so it is set for the run and put back
    localhost = 'ROS_AUTOMATIC_DISCOVERY_RANGE' not in os.environ
    if localhost:
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    try:
        return _run(args, domain)
    finally:
        if localhost:
            os.environ.pop('ROS_AUTOMATIC_DISCOVERY_RANGE', None)


def _run(args, domain: int) -> int:
    import torch
    threads = torch.get_num_threads()  # the node sets torch's (process-wide) thread count
    if args.floor:
        source = f'{args.floor[1]} of {args.floor[0]}'
        rows, truth, route = floor_inputs(*args.floor)
    else:
        bag = Path(args.bag) if args.bag else default_bag()
        source = str(bag)
        rows, truth, route = bag_inputs(bag)
    topics = {r[0] for r in rows if r[1] == GRID_TYPE}
    if not topics:
        raise SystemExit(f'{source} has no nav_msgs/msg/OccupancyGrid messages')
    layers = MAP_TOPIC not in topics
    if args.goal is not None:
        rows = [r for r in rows if r[0] != GOAL_TOPIC]

    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from msg_adapters import grid_values
    from fastmap_ros.ros.completer_node import CompleterNode, make_executor

    context = Context()
    rclpy.init(args=['fastmap_demo'], context=context, domain_id=domain)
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
        print(f'replaying {source} ({len(rows)} messages, {"layer" if layers else "label"} grids)')
        done = player.play(rows, on_map=lambda msgs, outs, goal: print(
            f'  map {stamp_of(next(iter(msgs.values())))}: completed, goal {goal or "none"}'))
        if not done:
            raise SystemExit(f'{source}: no map was completed')
        msgs, outs, goal = done[-1]
        partial = input_labels(msgs, node.layer_names)
        if truth is not None and truth.shape != partial.shape:
            truth = route = None
        path = render(partial, grid_values(outs['completed_map']), grid_values(outs['goal_likelihood']),
                      node.layer_names, goal, args.output, truth=truth, route=route)
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=2.0)
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown(context=context)
        if thread is not None:
            thread.join(timeout=5.0)
        torch.set_num_threads(threads)
    print(os.path.abspath(path))
    return 0

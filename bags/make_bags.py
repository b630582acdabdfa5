#!/usr/bin/env python3
"""Regenerate the small recordings in bags/ from procedural maps (fastmap_ros.worlds.synthetic_maps).

    python bags/make_bags.py [--out bags] [--only NAME ...]

- explore_labels.mcap: 6 partial label grids (224 x 224, 5 cm) of an exploring robot on
  /fastmap/semantic_map, goals on /fastmap/goal ('chair', then 'Potted Plant' mid-bag).
- explore_layers.mcap: the same maps as 16 layer grids (0..100 percent, -1 unknown) on
  /fastmap/semantic_map/<layer>, and the same goals.
- large_odd.mcap: 451 x 317 partial label grids at 7 cm in frame 'map' with a rotated, offset
  origin, plus an unrelated /chatter (std_msgs/String) topic.
- explore_labels_sqlite3/: explore_labels as a rosbag2 sqlite3 directory.
- demo_home.mcap (the default demo's bag): a generated home (fastmap_ros.worlds.homes, 224 x 288 at
  5 cm) explored along a path through its doorways: 4 partial label grids on /fastmap/semantic_map,
  a goal on /fastmap/goal (the object the robot has seen least of), the ground truth label grid
  on /fastmap/ground_truth and the robot's path on /fastmap/robot_path (nav_msgs/Path) for the
  picture. `--only demo_home.mcap` writes just this bag.

The .mcap files are single-file rosbag2 recordings (zstd-compressed chunks); rosbags' Reader and
`ros2 bag play` open them directly. Existing outputs are replaced.
"""
import argparse
import math
import os
import shutil
import sys
import tempfile
from pathlib import Path

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.typesys import get_typestore, Stores

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from fastmap_ros.model.layers import LAYER_NAMES  # noqa: E402
from fastmap_ros.completion.topics import layer_topics  # noqa: E402
from fastmap_ros.worlds.homes import explore_home, goal_to_find, synthetic_home  # noqa: E402
from fastmap_ros.worlds.synthetic_maps import (explore_sequence, house_labels, partial_labels,  # noqa: E402
                                               partial_layer_percent)
from fastmap_ros.offline.bag_io import empty_grid, empty_message  # noqa: E402
from msg_adapters import fill_grid, GridInfo  # noqa: E402

TS = get_typestore(Stores.ROS2_JAZZY)
GRID_TYPE = 'nav_msgs/msg/OccupancyGrid'
STRING_TYPE = 'std_msgs/msg/String'
MAP_TOPIC = '/fastmap/semantic_map'
GOAL_TOPIC = '/fastmap/goal'
T0_NS = 1_700_000_000 * 10**9
STEP_NS = 10**9  # one map per second
GOALS = [(0.5, 'chair'), (3.5, 'Potted Plant')]  # (seconds after start, goal string)
PATH_TYPE = 'nav_msgs/msg/Path'
TRUTH_TOPIC = '/fastmap/ground_truth'
ROBOT_PATH_TOPIC = '/fastmap/robot_path'
DEMO_HOME = dict(seed=3, size=(224, 288), steps=4)


def qos(durability=QosDurability.VOLATILE, depth=1) -> Qos:
    zero = QosTime(0, 0)
    return Qos(QosHistory.KEEP_LAST, depth, QosReliability.RELIABLE, durability, zero, zero,
               QosLiveliness.AUTOMATIC, zero, False)


def grid_cdr(info: GridInfo, values) -> bytes:
    return bytes(TS.serialize_cdr(fill_grid(empty_grid(), info, values), GRID_TYPE))


def string_cdr(text: str) -> bytes:
    return bytes(TS.serialize_cdr(TS.types[STRING_TYPE](data=text), STRING_TYPE))


def stamp_of(ns: int) -> tuple:
    return (ns // 10**9, ns % 10**9)


def write_bag(dest: Path, messages, plugin=StoragePlugin.MCAP):
    """messages: (topic, msgtype, timestamp ns, cdr bytes), any order. MCAP bags become one
    .mcap file at dest; sqlite3 bags a rosbag2 directory at dest."""
    messages = sorted(messages, key=lambda m: m[2])
    if dest.is_dir():
        shutil.rmtree(dest)
    elif dest.exists():
        dest.unlink()
    with tempfile.TemporaryDirectory(dir=dest.parent) as tmp:
        bag_dir = Path(tmp) / dest.stem
        writer = Writer(bag_dir, version=9, storage_plugin=plugin)
        if plugin == StoragePlugin.MCAP:
            writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        connections = {}
        with writer:
            for topic, msgtype, ns, data in messages:
                if topic not in connections:
                    connections[topic] = writer.add_connection(
                        topic, msgtype, typestore=TS, offered_qos_profiles=[qos()])
                writer.write(connections[topic], ns, data)
        if plugin == StoragePlugin.MCAP:
            (mcap,) = bag_dir.glob('*.mcap')
            os.replace(mcap, dest)
        else:
            os.replace(bag_dir, dest)


def goal_messages():
    return [(GOAL_TOPIC, STRING_TYPE, T0_NS + int(t * 1e9), string_cdr(text)) for t, text in GOALS]


def explore_messages(seed=0, size=224, resolution=0.05, steps=6, as_layers=False,
                     frame_id='map', origin=(-5.6, -5.6, 0.0, 0.0, 0.0, 0.0, 1.0)):
    layers, labels, masks = explore_sequence(seed, size[0], size[1], resolution, steps)
    out = []
    for k, observed in enumerate(masks):
        ns = T0_NS + (k + 1) * STEP_NS
        info = GridInfo(size[1], size[0], resolution, origin, frame_id, stamp_of(ns))
        if as_layers:
            percent = partial_layer_percent(layers, observed)
            for topic, values in zip(layer_topics(MAP_TOPIC, LAYER_NAMES), percent):
                out.append((topic, GRID_TYPE, ns, grid_cdr(info, values)))
        else:
            out.append((MAP_TOPIC, GRID_TYPE, ns, grid_cdr(info, partial_labels(labels, observed))))
    return out


def path_cdr(info: GridInfo, cells) -> bytes:
    """nav_msgs/Path through the centres of cells (y, x) of a grid with an unrotated origin."""
    msg = empty_message(PATH_TYPE, TS)
    msg.header.frame_id = info.frame_id
    msg.header.stamp.sec, msg.header.stamp.nanosec = info.stamp
    for y, x in cells:
        pose = empty_message('geometry_msgs/msg/PoseStamped', TS)
        pose.header = msg.header
        pose.pose.position.x = info.origin[0] + (float(x) + 0.5) * info.resolution
        pose.pose.position.y = info.origin[1] + (float(y) + 0.5) * info.resolution
        pose.pose.orientation.w = 1.0
        msg.poses.append(pose)
    return bytes(TS.serialize_cdr(msg, PATH_TYPE))


def home_messages(seed=3, size=(224, 288), steps=4, resolution=0.05, frame_id='map'):
    """A generated home explored along a path: partial label grids, a goal, the ground truth and
    the path (thinned to one pose in four)."""
    layers, rooms = synthetic_home(seed, size[0], size[1], resolution)
    masks, path = explore_home(layers, rooms, seed=seed, steps=steps, resolution=resolution)
    labels = house_labels(layers)
    origin = (-size[1] * resolution / 2, -size[0] * resolution / 2, 0.0, 0.0, 0.0, 0.0, 1.0)

    def info(ns):
        return GridInfo(size[1], size[0], resolution, origin, frame_id, stamp_of(ns))
    out = [(MAP_TOPIC, GRID_TYPE, T0_NS + (k + 1) * STEP_NS,
            grid_cdr(info(T0_NS + (k + 1) * STEP_NS), partial_labels(labels, observed)))
           for k, observed in enumerate(masks)]
    out.append((GOAL_TOPIC, STRING_TYPE, T0_NS + STEP_NS // 2, string_cdr(goal_to_find(layers, masks[-1]))))
    out.append((TRUTH_TOPIC, GRID_TYPE, T0_NS, grid_cdr(info(T0_NS), labels)))
    end = T0_NS + steps * STEP_NS
    out.append((ROBOT_PATH_TOPIC, PATH_TYPE, end, path_cdr(info(end), path[::4].tolist() + path[-1:].tolist())))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--out', default=str(Path(__file__).resolve().parent))
    ap.add_argument('--only', nargs='+', default=None, metavar='NAME',
                    help='write only these bags (e.g. demo_home.mcap); the others stay as they are')
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.only is None or 'demo_home.mcap' in args.only:
        write_bag(out / 'demo_home.mcap', home_messages(**DEMO_HOME))
    if args.only is None:
        write_older_bags(out)
    for path in sorted(out.iterdir()):
        if path.suffix == '.mcap' or path.name.endswith('_sqlite3'):
            size = sum(f.stat().st_size for f in path.rglob('*')) if path.is_dir() else path.stat().st_size
            print(f'{path}: {size / 1e3:.0f} kB')


def write_older_bags(out: Path):
    labels = explore_messages(size=(224, 224)) + goal_messages()
    write_bag(out / 'explore_labels.mcap', labels)
    write_bag(out / 'explore_labels_sqlite3', labels, StoragePlugin.SQLITE3)
    write_bag(out / 'explore_layers.mcap',
              explore_messages(size=(224, 224), as_layers=True) + goal_messages())
    yaw = 0.3
    large = explore_messages(seed=5, size=(317, 451), resolution=0.07, steps=3, frame_id='map',
                             origin=(-12.3, -4.1, 0.0, 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)))
    chatter = [('/chatter', STRING_TYPE, T0_NS + k * 5 * 10**8, string_cdr(f'hello world {k}'))
               for k in range(8)]
    write_bag(out / 'large_odd.mcap', large + chatter + goal_messages()[:1])


if __name__ == '__main__':
    main()

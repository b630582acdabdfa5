#!/usr/bin/env python3
"""Regenerate the small recordings in bags/ from procedural maps (fastmap_ros.model.synthetic_maps).

    python bags/make_bags.py [--out bags]

- explore_labels.mcap: 6 partial label grids (224 x 224, 5 cm) of an exploring robot on
  /fastmap/semantic_map, goals on /fastmap/goal ('chair', then 'Potted Plant' mid-bag).
- explore_layers.mcap: the same maps as 16 layer grids (0..100 percent, -1 unknown) on
  /fastmap/semantic_map/<layer>, and the same goals.
- large_odd.mcap: 451 x 317 partial label grids at 7 cm in frame 'map' with a rotated, offset
  origin, plus an unrelated /chatter (std_msgs/String) topic.
- explore_labels_sqlite3/: explore_labels as a rosbag2 sqlite3 directory.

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
from fastmap_ros.model.synthetic_maps import (explore_sequence, partial_labels,  # noqa: E402
                                              partial_layer_percent)
from fastmap_ros.offline.bag_io import empty_grid  # noqa: E402
from msg_adapters import fill_grid, GridInfo  # noqa: E402

TS = get_typestore(Stores.ROS2_JAZZY)
GRID_TYPE = 'nav_msgs/msg/OccupancyGrid'
STRING_TYPE = 'std_msgs/msg/String'
MAP_TOPIC = '/fastmap/semantic_map'
GOAL_TOPIC = '/fastmap/goal'
T0_NS = 1_700_000_000 * 10**9
STEP_NS = 10**9  # one map per second
GOALS = [(0.5, 'chair'), (3.5, 'Potted Plant')]  # (seconds after start, goal string)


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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--out', default=str(Path(__file__).resolve().parent))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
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
    for path in sorted(out.iterdir()):
        if path.suffix == '.mcap' or path.name.endswith('_sqlite3'):
            size = sum(f.stat().st_size for f in path.rglob('*')) if path.is_dir() else path.stat().st_size
            print(f'{path}: {size / 1e3:.0f} kB')


if __name__ == '__main__':
    main()

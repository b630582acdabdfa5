#!/usr/bin/env python3
"""Offline bag completion throughput: maps per second of `python -m fastmap_ros bag` against
single-map MapCompleter calls in this process and the live completer node, on the same bag, and
how the tool scales with --batch.

    python benchmarks/bench_bag.py [--bag IN] [--maps 24] [--size 224] [--batches 1,2,4,8]
                                   [--threads 1] [--model PATH] [--backend torch] [--no-node]

Without --bag, a bag of --maps partial label grids (--size cells square, 5 cm) of one exploring
robot is generated with bags/make_bags.py into a temporary folder. Rows:
- reference: MapCompleter.complete_label_msg() on each decoded map, one at a time (model only:
  no bag reading, writing or serialization).
- node: the bag replayed into an in-process completer node over DDS, one map at a time (each
  published once the previous outputs arrived), so it is the node's sustained rate.
- bag --batch N: the whole tool, reading IN and writing OUT included.
Figures are the best of --repeat runs. Not a test: nothing is asserted.
"""
import argparse
import importlib.util
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / 'test'))
sys.path.insert(0, str(ROOT))

from fastmap_ros.offline import bag_complete  # noqa: E402
from fastmap_ros.offline.bag_io import deserialize, GRID_TYPE, InputBag  # noqa: E402
from fastmap_ros.runtime.inference import FastMap  # noqa: E402
from fastmap_ros.completion.completer import MapCompleter  # noqa: E402
from node_replay import replay_through_node  # noqa: E402


def load_make_bags():
    spec = importlib.util.spec_from_file_location('make_bags', ROOT / 'bags' / 'make_bags.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def make_bag(folder: Path, maps: int, size: int) -> Path:
    mb = load_make_bags()
    path = folder / 'bench.mcap'
    mb.write_bag(path, mb.explore_messages(seed=0, size=(size, size), steps=maps)
                 + mb.goal_messages())
    return path


def decoded_maps(path: Path, topic: str, goal_topic: str, layer_names):
    """[(msg, goals)] of every label grid of the bag, goals as the tool gives them."""
    report = bag_complete.Report()
    with InputBag(path) as bag:
        timeline = bag_complete.read_goals(bag, goal_topic, layer_names, (), report)
        conns = [c for c in bag.connections if c.topic == topic]
        return [(deserialize(raw, GRID_TYPE), timeline.at(t))
                for _, t, raw in bag.messages(conns)]


def best_of(repeat: int, fn) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def bench_reference(completer, maps, repeat):
    return best_of(repeat, lambda: [completer.complete_label_msg(m, g) for m, g in maps])


def bench_tool(model, bag: Path, out_dir: Path, batch: int, threads, repeat: int) -> float:
    def once():
        args = bag_complete.build_parser().parse_args(
            [str(bag), str(out_dir / f'out_b{batch}.mcap'), '--batch', str(batch), '--force',
             '--no-progress'] + (['--threads', str(threads)] if threads else []))
        summary = bag_complete.complete_bag(args, model=model, log=lambda text: None)
        assert summary.get('maps'), summary
    return best_of(repeat, once)


def bench_node(model, bag: Path, threads) -> tuple:
    """(seconds, maps) for the node to complete every map of the bag, fed one map at a time."""
    from fastmap_ros.tools.bag_player import read_rows
    played, seconds = replay_through_node(model, read_rows(bag), '/benchbag',
                                          threads or 2, 120.0, warmup=2)
    return seconds, len(played)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--bag', default=None, help='label-grid bag (default: a generated one)')
    ap.add_argument('--maps', type=int, default=24, help='maps in the generated bag')
    ap.add_argument('--size', type=int, default=224, help='cells per side of generated maps')
    ap.add_argument('--batches', default='1,2,4,8')
    ap.add_argument('--threads', type=int, default=1, help='torch threads (default: 1)')
    ap.add_argument('--model', default=None)
    ap.add_argument('--backend', default=None)
    ap.add_argument('--repeat', type=int, default=2)
    ap.add_argument('--no-node', action='store_true', help='skip the live node')
    args = ap.parse_args(argv)
    batches = [int(b) for b in args.batches.split(',')]
    model = FastMap(args.model, threads=args.threads, backend=args.backend)
    completer = MapCompleter(model)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        bag = Path(args.bag) if args.bag else make_bag(tmp, args.maps, args.size)
        maps = decoded_maps(bag, '/fastmap/semantic_map', '/fastmap/goal', completer.layer_names)
        n = len(maps)
        if not n:
            raise SystemExit(f'{bag}: no label grids on /fastmap/semantic_map')
        completer.complete_label_msg(*maps[0])  # warm-up
        print(f'bag {bag.name if args.bag else "generated"}: {n} maps of '
              f'{maps[0][0].info.width} x {maps[0][0].info.height}; model {model.name}, '
              f'backend {model.backend}, {args.threads} thread(s); best of {args.repeat}')
        rows = [('reference (MapCompleter, 1 map/call)',
                 bench_reference(completer, maps, args.repeat))]
        if not args.no_node:
            try:
                seconds, played = bench_node(model, bag, args.threads)
                rows.append((f'node (DDS, paced, {played} maps)', seconds * n / max(played, 1)))
            except Exception as e:  # no rclpy here, or DDS trouble: say so, go on
                print(f'node: skipped ({type(e).__name__}: {e})')
        for batch in batches:
            rows.append((f'bag --batch {batch}', bench_tool(model, bag, tmp, batch, args.threads,
                                                            args.repeat)))
    ref = rows[0][1]
    print(f'{"":40s} {"maps/s":>8s} {"ms/map":>8s} {"vs ref":>7s}')
    for name, seconds in rows:
        print(f'{name:40s} {n / seconds:8.2f} {1e3 * seconds / n:8.1f} {ref / seconds:6.2f}x')


if __name__ == '__main__':
    main()

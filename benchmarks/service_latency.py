#!/usr/bin/env python3
"""What a /fastmap/complete call costs, against the installed completer (issue 12).

    python benchmarks/service_latency.py [--calls 30] [--size 224] [--params threads:=2 ...]

Starts <venv>/lib/fastmap_ros/completer as a child process (defaults plus --params, a ROS domain of
its own on this machine) and, from this process, publishes a label grid of size x size cells and
waits for its completed map, then times, from call_async to the response:
- idle: calls while the node has nothing to do (each call completes the latest map again);
- busy: calls made right after publishing a new map, so a completion is running or about to;
and, as the reference in the same run, a map's publish -> completed-map latency.
Prints medians and p95 in ms. Not a test: nothing is asserted.
"""
import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / 'test'))
sys.path.insert(0, str(ROOT))

from node_process import Client, result_of, start_completer  # noqa: E402
from test_node_process import label_grid  # noqa: E402

from fastmap_ros.worlds.synthetic_maps import explore_sequence, partial_labels  # noqa: E402


def _row(name, values):
    values = sorted(values)
    p95 = values[min(len(values) - 1, int(round(0.95 * (len(values) - 1))))]
    return f'| {name} | {len(values)} | {statistics.median(values):.1f} | {p95:.1f} |'


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--calls', type=int, default=30)
    ap.add_argument('--size', type=int, default=224)
    ap.add_argument('--params', nargs='*', default=[], help='node parameters, e.g. threads:=2')
    args = ap.parse_args(argv)
    _, labels, masks = explore_sequence(5, args.size, args.size)
    grids = [partial_labels(labels, m) for m in masks]
    with tempfile.TemporaryDirectory() as tmp:
        node = start_completer(Path(tmp), *args.params)
        client = Client(node.domain)
        try:
            stamp, maps, idle, busy = 1, [], [], []
            client.publish_map(label_grid(grids[0], (stamp, 0)))  # warm-up
            for i in range(args.calls):
                stamp += 1
                t0 = time.perf_counter()
                client.publish_map(label_grid(grids[i % len(grids)], (stamp, 0)))
                maps.append((time.perf_counter() - t0) * 1e3)
                t0 = time.perf_counter()
                client.call()
                idle.append((time.perf_counter() - t0) * 1e3)
            for i in range(args.calls):
                stamp += 1
                marks = client.marks()
                client.maps.publish(label_grid(grids[i % len(grids)], (stamp, 0)))
                t0 = time.perf_counter()
                result_of(client.call_async())
                busy.append((time.perf_counter() - t0) * 1e3)
                client.outputs_for((stamp, 0), marks)
        finally:
            client.close()
            node.stop()
    print(f'{args.size} x {args.size} label grids, node parameters: {" ".join(args.params) or "defaults"}')
    print('| what | n | median ms | p95 ms |\n|---|---|---|---|')
    print(_row('map: publish -> completed map (reference)', maps))
    print(_row('service call, node idle: call -> response', idle))
    print(_row('service call right after a new map: call -> response', busy))
    return 0


if __name__ == '__main__':
    sys.exit(main())

#!/usr/bin/env python3
"""What the house-scale goal prior costs per completion: the same maps completed with a goal by
MapCompleter with goal_likelihood prior (the default) and marginal (no prior), alternating in one
process, best of --repeats each, for a few map sizes. Prints the CPU and the ratio.

    .venv/bin/python benchmarks/prior_cost.py --threads 2 --repeats 7
"""
import argparse
import os
import sys
import time


sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from fastmap_ros.completion.completer import MapCompleter  # noqa: E402
from fastmap_ros.runtime.inference import FastMap  # noqa: E402
from fastmap_ros.tools.bench import _cpu_name  # noqa: E402
from fastmap_ros.worlds.synthetic_maps import explore_sequence, partial_labels  # noqa: E402
from msg_adapters import GridInfo  # noqa: E402

BED = 4


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--threads', type=int, default=2)
    ap.add_argument('--repeats', type=int, default=7)
    ap.add_argument('--backend', default='torch')
    args = ap.parse_args(argv)
    model = FastMap(threads=args.threads, backend=args.backend)
    if model.prior is None:
        raise SystemExit('the shipped model has no goal prior')
    runs = {name: MapCompleter(model, likelihood=name, reuse_windows=False) for name in ('prior', 'marginal')}
    print(f'{_cpu_name()}, {args.threads} threads, backend {model.backend}')
    print('| map cells | marginal ms | prior ms | ratio |')
    print('|---|---|---|---|')
    for size in (224, 448):
        _, house, states = explore_sequence(0, size, size, steps=3)
        # two maps in turn, as a robot's map changes between calls: the prior's kept result
        # (HousePrior) never answers, every call runs the network
        maps = [partial_labels(house, states[-1]), partial_labels(house, states[-2])]
        info = GridInfo(size, size, 0.05, (0, 0, 0, 0, 0, 0, 1), 'map', (0, 0))
        best = {name: float('inf') for name in runs}
        for r in range(args.repeats):
            for name, c in runs.items():  # taking turns: a passing load weighs on both alike
                t0 = time.perf_counter()
                c.complete_labels(maps[r % 2], info, (BED,))
                best[name] = min(best[name], (time.perf_counter() - t0) * 1e3)
        print(f'| {size} x {size} | {best["marginal"]:.1f} | {best["prior"]:.1f} | '
              f'{best["prior"] / best["marginal"]:.2f} |')
    return 0


if __name__ == '__main__':
    sys.exit(main())

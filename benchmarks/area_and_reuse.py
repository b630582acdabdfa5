#!/usr/bin/env python3
"""The default completion path by map size, and on a growing map with window reuse (issue 13).

    python benchmarks/area_and_reuse.py [--sizes 224 448 896 1792] [--repeats 3] [--stream 896 --steps 8]

In this process, with the shipped model and the settings home's defaults (backend auto, context
decoder), MapCompleter.complete_labels on synthetic explored maps of size x size cells at 5 cm:
1. per size: ms per map (median of --repeats, reuse off so every window runs) and ms per million cells;
2. an exploration-style stream of a --stream map: each map adds what the robot saw in one more
   part of the map (explore_sequence), completed with window reuse on and, as the reference in the
   same run, with reuse off; ms per map and windows recomputed per map.
Not a test: nothing is asserted.
"""
import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fastmap_ros import settings  # noqa: E402
from fastmap_ros.completion.completer import MapCompleter  # noqa: E402
from fastmap_ros.worlds.synthetic_maps import explore_sequence, partial_labels  # noqa: E402
from msg_adapters import GridInfo  # noqa: E402

ORIGIN = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)


def timed(completer, grid, goals=(2,)):
    h, w = grid.shape
    t0 = time.perf_counter()
    completer.complete_labels(grid, GridInfo(w, h, 0.05, ORIGIN, 'map', (0, 0)), goals)
    return (time.perf_counter() - t0) * 1e3


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--sizes', type=int, nargs='*', default=[224, 448, 896, 1792])
    ap.add_argument('--repeats', type=int, default=3)
    ap.add_argument('--stream', type=int, default=896)
    ap.add_argument('--steps', type=int, default=8)
    args = ap.parse_args(argv)
    # max_cells raised for the 1792 x 1792 row (3.2 M cells; the default refuses more than 2 M)
    full = MapCompleter(threads=settings.default('threads'), backend=settings.default('backend'),
                        reuse_windows=False, max_cells=4_000_000)
    model = full.model
    print(f'model {model.name}, backend {model.backend}, decoder {"context" if model.context_active else "patch"}, '
          f'threads {settings.default("threads")}, goal couch\n')
    print('| map | ms per map | ms per million cells |\n|---|---|---|')
    for size in args.sizes:
        _, labels, masks = explore_sequence(1, size, size)
        grid = partial_labels(labels, masks[len(masks) // 2])
        timed(full, grid)  # warm-up
        ms = statistics.median(timed(full, grid) for _ in range(args.repeats))
        print(f'| {size} x {size} | {ms:.0f} | {ms / (size * size / 1e6):.0f} |')
    _, labels, masks = explore_sequence(2, args.stream, args.stream, steps=args.steps)
    grids = [partial_labels(labels, m) for m in masks]
    streaming = MapCompleter(model, reuse_windows=True)
    reuse, recompute, windows = [], [], []
    for grid in grids:
        reuse.append(timed(streaming, grid))
        windows.append(streaming.window_cache.computed)
        recompute.append(timed(full, grid))
    print(f'\nexploration stream, {args.stream} x {args.stream}, {len(grids)} maps (the first computes every window):')
    print('| path | ms per map (mean of maps 2..n) | windows computed per map |\n|---|---|---|')
    print(f'| every window every time | {statistics.fmean(recompute[1:]):.0f} | all |')
    print(f'| window reuse (default) | {statistics.fmean(reuse[1:]):.0f} | {" ".join(map(str, windows))} |')
    return 0


if __name__ == '__main__':
    sys.exit(main())

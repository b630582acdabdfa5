#!/usr/bin/env python3
"""Time one 224 x 224 window through a model file's parts on CPU (torch, batch 1): the token step
and patch decode, nearest fill (scipy), the context decoder alone, and complete_windows end to
end; median and p90 over --repeats, after warm-up. Run it on an otherwise idle machine.

    .venv/bin/python scripts/time_decoder.py fastmap_ros/models/fastmap_default.safetensors --threads 2
"""
import argparse
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from fastmap_ros.training.baselines import nearest_fill  # noqa: E402
from fastmap_ros.training.data import cases_to_arrays, objmask50_cases  # noqa: E402
from fastmap_ros.runtime.inference import FastMap  # noqa: E402
from fastmap_ros.training.splits import split_floors  # noqa: E402
from fastmap_ros.tools.bench import _timed  # noqa: E402


def timed(fn, repeats):
    out = _timed(fn, repeats, warmup=5)
    return np.median(out), np.percentile(out, 90)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('models', nargs='+')
    ap.add_argument('--threads', type=int, default=2)
    ap.add_argument('--repeats', type=int, default=50)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    case = cases_to_arrays(objmask50_cases(split_floors('gibson', 'val'), 1, seed=1))
    layers = torch.from_numpy(case['layers'].astype(np.float32))
    obs = torch.from_numpy(case['observed'])
    goals = torch.from_numpy(case['goal'].astype(np.int64))
    print('| model | patch decode | nearest fill | decoder | complete_windows (ms, median / p90) |')
    print('|---|---|---|---|---|')
    for path in args.models:
        fm = FastMap(path, threads=args.threads)
        with torch.no_grad():
            dec, gl = fm.patch_decode(layers, obs, goals)
            near, dist = nearest_fill(layers.numpy(), obs.numpy(), return_distance=True)
            near, dist = torch.from_numpy(near), torch.from_numpy(dist)
            extra = (dist,) if getattr(fm.context, 'needs_distance', False) else ()
            row = [timed(lambda: fm.patch_decode(layers, obs, goals), args.repeats),
                   timed(lambda: nearest_fill(layers.numpy(), obs.numpy(), return_distance=True), args.repeats),
                   timed(lambda: fm.context(dec, layers, obs, near, gl, goals, *extra), args.repeats)
                   if fm.context is not None else (float('nan'),) * 2,
                   timed(lambda: fm.complete_windows(layers, obs, goals), args.repeats)]
        print(f'| {os.path.basename(path)} | ' + ' | '.join(f'{m:.1f} / {p:.1f}' for m, p in row) + ' |')


if __name__ == '__main__':
    sys.exit(main())

"""`python -m fastmap_ros states`: exploration states of a split's floors, cached under runs/.

    python -m fastmap_ros states --dataset gibson --split train --trajectories 16
    python -m fastmap_ros states --dataset procthor --split train --trajectories 1

One file per floor, OUT/<dataset>/<split>/<floor>.npz: `observed` (states, ceil(H * W / 8)) uint8,
the packed observed masks (np.packbits of the (H, W) mask), `coverage` (states,) float32, `shape`
(H, W). A floor whose file exists is skipped, so an interrupted run resumes where it stopped. The
states of floor k, trajectory t come from numpy's default_rng([seed, crc32(floor), t]): the same
seed gives the same files; another seed writes <floor>.seed<N>.npz beside them (more states of the
same floors, which training reads too). Trajectories alternate between the two policies of
fastmap_ros.worlds.exploration, 'nearest' first.
"""
import argparse
import os
import zlib

import numpy as np

from fastmap_ros.training.splits import split_floors
from fastmap_ros.worlds.exploration import coverage, explore, ExploreSettings, POLICIES
from fastmap_ros.worlds.robot import World

OUT = 'runs/explore_states'
MAX_COVERAGE = 0.97  # states past this share of the floor seen add little: not kept


def floor_states(world: World, trajectories: int, seed: int, s: ExploreSettings = ExploreSettings()) -> dict:
    """The arrays of one floor's file."""
    masks, cover = [], []
    for t in range(trajectories):
        rng = np.random.default_rng([seed, zlib.crc32(world.name.encode()), t])
        for observed in explore(world, rng, POLICIES[t % len(POLICIES)], s):
            c = coverage(observed, world)
            if c <= MAX_COVERAGE:
                masks.append(np.packbits(observed.ravel()))
                cover.append(c)
    H, W = world.shape
    observed = np.stack(masks) if masks else np.zeros((0, (H * W + 7) // 8), np.uint8)
    return {'observed': observed, 'coverage': np.asarray(cover, np.float32), 'shape': np.array([H, W])}


def load_floor_states(path: str):
    """-> (observed bool (states, H, W), coverage (states,)) of one floor's file."""
    with np.load(path) as z:
        H, W = (int(v) for v in z['shape'])
        bits = np.unpackbits(z['observed'], axis=1, count=H * W).astype(bool)
        return bits.reshape(-1, H, W), z['coverage'].copy()


def state_path(out: str, dataset: str, split: str, floor: str, seed: int = 0) -> str:
    """A floor's file; another seed's states go to a file of their own beside it (<floor>.seed<N>.npz)."""
    return os.path.join(out, dataset, split, f'{floor}.npz' if seed == 0 else f'{floor}.seed{seed}.npz')


def floor_state_paths(out: str, dataset: str, split: str, floor: str) -> list:
    """Every file of a floor's states that exists: seed 0's, then the other seeds' in order."""
    first = state_path(out, dataset, split, floor)
    folder = os.path.dirname(first)
    more = sorted((f for f in os.listdir(folder) if f.startswith(f'{floor}.seed') and f.endswith('.npz')
                   and f[len(floor) + 5:-4].isdigit()), key=lambda f: int(f[len(floor) + 5:-4])) \
        if os.path.isdir(folder) else []
    return ([first] if os.path.exists(first) else []) + [os.path.join(folder, f) for f in more]


def main(argv=None):
    ap = argparse.ArgumentParser(prog='python -m fastmap_ros states', description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--dataset', choices=('gibson', 'procthor'), default='gibson')
    ap.add_argument('--split', choices=('train', 'val', 'test'), default='train')
    ap.add_argument('--trajectories', type=int, default=16, help='trajectories per floor (default 16)')
    ap.add_argument('--budget-m', type=float, default=ExploreSettings.budget_m)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--out', default=OUT, help=f'output folder (default {OUT})')
    ap.add_argument('--data', default=None, help='maps .npz (default: params/splits.yaml)')
    args = ap.parse_args(argv)
    from tqdm import tqdm
    floors = split_floors(args.dataset, args.split, maps=args.data)
    os.makedirs(os.path.join(args.out, args.dataset, args.split), exist_ok=True)
    s = ExploreSettings(budget_m=args.budget_m)
    made = 0
    for name, layers in tqdm(floors.items(), desc=f'{args.dataset} {args.split}', unit='floor'):
        path = state_path(args.out, args.dataset, args.split, name, args.seed)
        if os.path.exists(path):
            continue
        arrays = floor_states(World(name, layers), args.trajectories, args.seed, s)
        tmp = path + '.tmp.npz'
        np.savez_compressed(tmp, **arrays)
        os.replace(tmp, path)  # a file is there whole or not at all
        made += 1
    print(f'{made} floors written, {len(floors) - made} already there, under {args.out}')
    return 0

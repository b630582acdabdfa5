#!/usr/bin/env python3
"""Does the goal likelihood point at the goal where navbench's robot is? At states along each
episode's path (the start, then every --every-m metres), the completion of the robot's map is
asked how well its goal likelihood ranks the cells near the true goal (within 0.5 m) among all
unobserved navigable and goal cells: the AUC (0.5 = no better than chance), grouped by the observed
share of the floor's navigable cells.

    .venv/bin/python scripts/likelihood_auc.py --dataset gibson --split val --episodes 60
    .venv/bin/python scripts/likelihood_auc.py --dataset procthor --split val --episodes 40

The paths are those of navbench's `--policy` (default fbe: no model in the loop, so the states do
not depend on the model under test). Tune on val only; test is for reporting.
"""
import argparse
import os
import sys

import numpy as np
from scipy import ndimage
from scipy.stats import rankdata

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from fastmap_ros.completion.completer import MapCompleter  # noqa: E402
from fastmap_ros.tools import navbench  # noqa: E402
from msg_adapters import GridInfo  # noqa: E402

NEAR_GOAL_M = 0.5
BATCH = 16


def auc(positive: np.ndarray, score: np.ndarray) -> float:
    """Area under the ROC curve of score for the positive cells (ties count half)."""
    ranks = rankdata(score)
    n1 = int(positive.sum())
    n0 = len(positive) - n1
    return float((ranks[positive].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))


def states(agent, every_m: float):
    """(observed mask, position) at the start of an episode's path and every every_m metres on it."""
    replay = navbench.Agent(agent.world, agent.episode)
    out, since = [(replay.observed.copy(), replay.pos)], 0.0
    for a, b in zip(agent.path, agent.path[1:]):
        since += navbench.RES * (navbench.SQRT2 if a[0] != b[0] and a[1] != b[1] else 1.0)
        replay.pos = b
        replay.observe()
        if since >= every_m and not replay.success:
            out.append((replay.observed.copy(), b))
            since = 0.0
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--dataset', choices=('gibson', 'procthor'), default='gibson')
    ap.add_argument('--split', choices=('val', 'test'), default='val')
    ap.add_argument('--episodes', type=int, default=60)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--policy', choices=navbench.POLICIES, default='fbe')
    ap.add_argument('--every-m', type=float, default=navbench.REPLAN_M)
    ap.add_argument('--model', default=None, help='model .safetensors (default: the shipped one)')
    ap.add_argument('--threads', type=int, default=2)
    args = ap.parse_args(argv)
    worlds = navbench.load_worlds(args.dataset, args.split)
    episodes = navbench.make_episodes(worlds, args.episodes, args.seed)
    completer = MapCompleter(model_path=args.model, threads=args.threads, publish_layers=True)
    agents = navbench.run_policy(args.policy, worlds, episodes, completer)
    todo = [(a, obs) for a in agents for obs, _ in states(a, args.every_m)]
    rows = {}
    for k in range(0, len(todo), BATCH):
        chunk = todo[k:k + BATCH]
        inputs = []
        for a, obs in chunk:
            labels = np.where(obs, a.world.labels, -1).astype(np.int8)
            info = GridInfo(labels.shape[1], labels.shape[0], navbench.RES, (0, 0, 0, 0, 0, 0, 1), 'map', (0, 0))
            inputs.append((labels, info, (a.episode.goal,)))
        for (a, obs), result in zip(chunk, completer.complete_labels_many(inputs)):
            goal = a.world.goal_cells(a.episode.goal)
            unseen = ~obs & (a.world.navigable | goal)
            near = (ndimage.distance_transform_edt(~goal) * navbench.RES <= NEAR_GOAL_M)[unseen]
            if near.all() or not near.any():
                continue
            share = float(obs[a.world.navigable].mean())
            likelihood = result.goal_percent[unseen].astype(np.float32)
            decoder = result.layer_percent[a.episode.goal][unseen].astype(np.float32)
            rows.setdefault(min(int(share * 5), 4), []).append((auc(near, likelihood), auc(near, decoder)))
    print(f'{args.dataset} {args.split}: {len(agents)} episodes ({args.policy} paths), {len(todo)} states, '
          f'model {args.model or "shipped"}')
    print('| observed share of the floor | states | AUC goal likelihood | AUC decoder goal layer |')
    print('|---|---|---|---|')
    for k in sorted(rows):
        v = np.array(rows[k])
        print(f'| {k / 5:.1f}-{(k + 1) / 5:.1f} | {len(v)} | {v[:, 0].mean():.3f} | {v[:, 1].mean():.3f} |')
    every = np.array([r for v in rows.values() for r in v])
    if len(every):
        print(f'| all | {len(every)} | {every[:, 0].mean():.3f} | {every[:, 1].mean():.3f} |')
    return 0


if __name__ == '__main__':
    sys.exit(main())

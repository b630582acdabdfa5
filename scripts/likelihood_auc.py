#!/usr/bin/env python3
"""Does the goal likelihood point at the goal where navbench's robot is? At states along each
episode's path (the start, then every --every-m metres), each goal likelihood is asked how well it
ranks the cells near the true goal (within 0.5 m) among all unobserved navigable and goal cells:
the AUC (0.5 = no better than chance; fastmap_ros.training.goal_auc), grouped by the observed share
of the floor's navigable cells, with a row for all states below 60%.

    .venv/bin/python scripts/likelihood_auc.py --dataset gibson --split val --episodes 60
    .venv/bin/python scripts/likelihood_auc.py --dataset procthor --split val --episodes 40
    .venv/bin/python scripts/likelihood_auc.py --dataset gibson --split val --episodes 20 --noise medium

Columns (--columns): `shipped`: the goal likelihood the installed node publishes with its defaults
(MapCompleter, before rounding to percent); `marginal`, `fused`: MapCompleter with that
goal_likelihood (FastMap's own per-window marginal; its geometric mean with the prior); `prior`: the
model file's house-scale goal prior alone (runtime/house_prior.py); `near_seen`: unseen cells nearer
the seen region first; `cooccurrence`: counted on the train floors (training/cooccurrence.py).
--categories all: every goal category with 10 or more cells on the floor, at every state (else
the episode's goal only). The paths are those of navbench's `--policy` (default fbe: no model in the
loop, so the states do not depend on the model under test). Tune on val only; test is for reporting.
"""
import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from fastmap_ros.completion.completer import MapCompleter  # noqa: E402
from fastmap_ros.runtime.house_prior import prior_probabilities  # noqa: E402
from fastmap_ros.tools import navbench  # noqa: E402
from fastmap_ros.training.cooccurrence import CooccurrencePrior, near_seen_score  # noqa: E402
from fastmap_ros.training.goal_auc import auc, near_goal_auc  # noqa: E402,F401 (auc: tested from here)
from fastmap_ros.training.splits import split_floors  # noqa: E402
from fastmap_ros.worlds.robot import World  # noqa: E402
from msg_adapters import GridInfo  # noqa: E402

BATCH = 16
COLUMNS = ('shipped', 'marginal', 'fused', 'prior', 'near_seen', 'cooccurrence')
COOCCURRENCE = 'runs/cooccurrence_{dataset}.npz'
LOW = 0.6
MIN_GOAL_CELLS = 10


def states(agent, every_m: float):
    """(observed mask, position) at the start of an episode's path and every every_m metres on it."""
    return [(obs, pos) for obs, pos, _ in perceived_states(agent, every_m)]


def perceived_states(agent, every_m: float):
    """states() with the label grid the robot has at each (its perception noise, agent.perceived, and
    the drift of each cell by the state it was first seen at; the true labels where perfect)."""
    replay = navbench.Agent(agent.world, agent.episode, perceived=agent.perceived)
    out, since = [(replay.observed.copy(), replay.pos, replay.partial_labels())], 0.0
    for a, b in zip(agent.path, agent.path[1:]):
        since += navbench.RES * (navbench.SQRT2 if a[0] != b[0] and a[1] != b[1] else 1.0)
        replay.pos = b
        replay.observe()
        if since >= every_m and not replay.success:
            out.append((replay.observed.copy(), b, replay.partial_labels()))
            replay.plans += 1  # what it sees from here on was first seen at the next state
            since = 0.0
    return out


def cooccurrence_prior(dataset: str) -> CooccurrencePrior:
    """Counted once on the train floors of the dataset, cached under runs/."""
    path = COOCCURRENCE.format(dataset=dataset)
    if os.path.exists(path):
        return CooccurrencePrior.load(path)
    prior = CooccurrencePrior()
    for name, layers in split_floors(dataset, 'train').items():
        prior.count(World(name, layers).labels)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    prior.save(path)
    return prior


def _info(shape):
    return GridInfo(shape[1], shape[0], navbench.RES, (0, 0, 0, 0, 0, 0, 1), 'map', (0, 0))


def score_states(todo, columns, completers, cooc):
    """todo: [(world, observed, goal, the robot's label grid or None: the truth on observed)] ->
    {column: [AUC or None]} in order."""
    out = {c: [] for c in columns}
    for k in range(0, len(todo), BATCH):
        chunk = [t[:3] for t in todo[k:k + BATCH]]
        labels = [np.where(obs, w.labels, -1).astype(np.int8) if seen is None else seen
                  for w, obs, _, seen in todo[k:k + BATCH]]
        scores = {}
        for name in ('shipped', 'marginal', 'fused'):
            if name in columns:
                results = completers[name].complete_labels_many(
                    [(lab, _info(lab.shape), (g,)) for lab, (_, _, g) in zip(labels, chunk)])
                scores[name] = [r.goal_probability for r in results]
        if 'prior' in columns:
            scores['prior'] = [prior_probabilities(completers['prior'].model.prior, lab, (g,), navbench.RES)
                               for lab, (_, _, g) in zip(labels, chunk)]
        if 'near_seen' in columns:
            scores['near_seen'] = [near_seen_score(obs) for _, obs, _ in chunk]
        if 'cooccurrence' in columns:
            scores['cooccurrence'] = [cooc.score(lab, g) for lab, (_, _, g) in zip(labels, chunk)]
        for name in columns:
            for (w, obs, g), s in zip(chunk, scores[name]):
                out[name].append(near_goal_auc(w.goal_cells(g), obs, w.navigable, s))
    return out


def table(rows, shares, columns) -> str:
    """Markdown: one row per coverage bin, then below LOW and all."""
    shares = np.asarray(shares)
    groups = [(f'{k / 5:.1f}-{(k + 1) / 5:.1f}', np.minimum((shares * 5).astype(int), 4) == k) for k in range(5)]
    groups += [(f'below {LOW:.0%}', shares < LOW), ('all', np.ones(len(shares), bool))]
    lines = ['| observed share of the floor | goal-states | ' + ' | '.join(f'AUC {c}' for c in columns) + ' |',
             '|---|---|' + '---|' * len(columns)]
    for label, sel in groups:
        ok = sel & np.array([all(rows[c][i] is not None for c in columns) for i in range(len(shares))], bool)
        if not ok.any():
            continue
        vals = ' | '.join(f'{np.mean([rows[c][i] for i in np.nonzero(ok)[0]]):.3f}' for c in columns)
        lines.append(f'| {label} | {int(ok.sum())} | {vals} |')
    return '\n'.join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--dataset', choices=('gibson', 'procthor'), default='gibson')
    ap.add_argument('--split', choices=('val', 'test', 'guidance_val'), default='val')
    ap.add_argument('--episodes', type=int, default=60)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--policy', choices=navbench.POLICIES, default='fbe')
    ap.add_argument('--every-m', type=float, default=navbench.REPLAN_M)
    ap.add_argument('--categories', choices=('episode', 'all'), default='all')
    ap.add_argument('--columns', default=','.join(COLUMNS))
    ap.add_argument('--noise', choices=navbench.NOISE_LEVELS, default='clean',
                    help="the robot's perception noise (navbench --noise): its paths and the maps scored; the "
                         'AUC is against the true goal cells')
    ap.add_argument('--model', default=None, help='model .safetensors (default: the shipped one)')
    ap.add_argument('--threads', type=int, default=2)
    args = ap.parse_args(argv)
    columns = [c.strip() for c in args.columns.split(',') if c.strip()]
    if set(columns) - set(COLUMNS):
        ap.error(f'--columns: some of {", ".join(COLUMNS)}')
    worlds = navbench.load_worlds(args.dataset, args.split)
    episodes = navbench.make_episodes(worlds, args.episodes, args.seed)
    shipped = MapCompleter(model_path=args.model, threads=args.threads)
    completers = {'shipped': shipped, 'prior': shipped,
                  'marginal': MapCompleter(shipped.model, likelihood='marginal'),
                  'fused': MapCompleter(shipped.model, likelihood='fused')}
    if 'prior' in columns and shipped.model.prior is None:
        ap.error(f'--columns prior: model {args.model or "shipped"} has no goal prior')
    agents = navbench.run_policy(args.policy, worlds, episodes, completers['shipped'] if args.policy == 'fastmap'
                                 else None, noise=args.noise, seed=args.seed)
    todo, shares = [], []
    for a in agents:
        goals = [a.episode.goal] if args.categories == 'episode' else \
            [g for g in range(1, 16) if a.world.goal_cells(g).sum() >= MIN_GOAL_CELLS]
        for obs, _, seen in perceived_states(a, args.every_m):
            share = float(obs[a.world.navigable].mean())
            for g in goals:
                todo.append((a.world, obs, g, seen))
                shares.append(share)
    cooc = cooccurrence_prior(args.dataset) if 'cooccurrence' in columns else None
    rows = score_states(todo, columns, completers, cooc)
    print(f'{args.dataset} {args.split}, noise {args.noise}: {len(agents)} episodes ({args.policy} paths), '
          f'{len(todo)} goal-states '
          f'({args.categories} categories), model {args.model or "shipped"}')
    print(table(rows, shares, columns))
    return 0


if __name__ == '__main__':
    sys.exit(main())

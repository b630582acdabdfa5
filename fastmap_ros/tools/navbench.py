"""`python -m fastmap_ros navbench`: a 2D object-goal navigation benchmark on held-out floors.

The agent starts on a floor's navigable space and looks for a goal category: perception (perfect,
or with --noise a robot's errors) within 2.5 m along unobstructed rays (floor cells let rays
through; walls and objects stop them and are seen), success once it stands within 1 m of any goal
cell, a 50 m path budget, a new plan every 2 m (or sooner when its path turns out blocked). A seen
goal the agent reaches without success (a false positive) is dropped and it explores on, with every
policy. Policies, on the same episodes:

- fbe: nearest frontier (path over known free cells);
- fastmap: fastmap_ros.completion.goal_pose.plan_goal (the node's goal pose) on
  MapCompleter's completion of the agent's map (path over known and predicted free cells), model calls batched
  across episodes;
- oracle: the same plan_goal on the true map and the true goal cells, with weights of its own
  (ORACLE_WEIGHTS), so that the reference does not move when the score settings are tuned.

Success: standing within 1 m of any cell of the goal category. Metrics as in Habitat: SR (success
rate), SPL (success weighted by shortest-path length over the path taken), DTS (geodesic distance
to the success region at the end, metres).

Splits: params/splits.yaml (fastmap_ros/training/splits.py), the ones the decoder was trained, tuned
and reported on: gibson test = Merom_0, Onaga_0, val = Forkland_0 (floors the shipped model never
trained on); procthor's seeded val and test houses (never trained on).
"""
import argparse
import math
import time
from dataclasses import replace

import numpy as np
from scipy import ndimage

from fastmap_ros import settings
from fastmap_ros.completion.colors import labels_to_rgb
from fastmap_ros.completion.goal_pose import plan_goal, ScoreWeights, SETTING_FIELDS
from fastmap_ros.training.splits import split_floors
from fastmap_ros.worlds.perception_noise import NOISE_LEVELS, PerceivedFloor
# the robot and its constants, part of navbench's interface (scripts and tests use them from here)
from fastmap_ros.worlds.robot import (Agent, BUDGET_M, Episode, REPLAN_M, RES, SENSE_M, SQRT2,  # noqa: F401
                                      World)
from msg_adapters import GridInfo

MIN_START_M, MAX_START_M = 2.0, 30.0
NEAR_START_M = 6.0  # near_starts: the goal this near, where a detour the likelihood asks for costs most
ARRIVED_M = settings.default('goal_pose_min_change_m')  # reached the pose sent last, as the node judges it
GOAL_LAYERS = (1, 2, 3, 4, 5, 6)  # chair, couch, potted plant, bed, toilet, tv (Habitat ObjectNav's six)
CATEGORIES = {'habitat': GOAL_LAYERS, 'all': tuple(range(1, 16))}
# navbench's own choices varied, so that settings chosen on val do not fit one simulator:
# name -> (categories, min start m, max start m, sensor range m)
VARIATIONS = {'default': ('habitat', MIN_START_M, MAX_START_M, SENSE_M),
              'all_categories': ('all', MIN_START_M, MAX_START_M, SENSE_M),
              'far_starts': ('habitat', MAX_START_M, 1e9, SENSE_M),
              'near_starts': ('all', MIN_START_M, NEAR_START_M, SENSE_M),
              'sensor_1.5m': ('habitat', MIN_START_M, MAX_START_M, 1.5),
              'sensor_4m': ('habitat', MIN_START_M, MAX_START_M, 4.0)}
MIN_GOAL_CELLS = 10
MAX_STUCK = 3  # plans in a row that do not move the agent end its episode
POLICIES = ('fbe', 'fastmap', 'oracle')
# the oracle's score: the path on to the true goal counted in full, the gain as before the score tuning
ORACLE_WEIGHTS = ScoreWeights(gain_m=5.0, radius_m=1.5, goal_dist=1.0, gain_stat='max')
DATA = '../shared/data/{dataset}/train_maps.npz'
PATH_RGB = {'fbe': (30, 90, 255), 'fastmap': (230, 20, 20), 'oracle': (0, 160, 0)}


def load_worlds(dataset: str, split: str, path: str = None) -> list:
    """[World] of a split: gibson test/val floors, or procthor's seeded split of sorted keys."""
    floors = split_floors(dataset, split, maps=path or DATA.format(dataset=dataset))
    return [World(n, f) for n, f in floors.items()]


def make_episodes(worlds, count: int, seed: int = 0, goal_layers=GOAL_LAYERS, min_start_m: float = MIN_START_M,
                  max_start_m: float = MAX_START_M) -> list:
    """count episodes, round-robin over the worlds: a goal category of goal_layers present and
    reachable, a start on the main navigable component min_start_m..max_start_m (geodesic) from
    success (fewer episodes where the floors have no such start)."""
    rng = np.random.default_rng(seed)
    episodes = []
    for i in range(count * 20):
        if len(episodes) == count:
            break
        w = i % len(worlds)
        world = worlds[w]
        goals = [g for g in goal_layers if world.goal_cells(g).sum() >= MIN_GOAL_CELLS]
        if not goals:
            continue
        goal = int(rng.choice(goals))
        d = world.success_field(goal)
        ok = world.main & (d >= min_start_m) & (d <= max_start_m)
        ys, xs = np.nonzero(ok)
        if not len(ys):
            continue
        k = int(rng.integers(len(ys)))
        episodes.append(Episode(w, goal, (int(ys[k]), int(xs[k])), float(d[ys[k], xs[k]])))
    return episodes


def _plans(policy, agents, completer, weights, context):
    """One plan per agent (GoalPlan), model calls in one batch for fastmap."""
    if policy == 'fastmap':
        inputs = []
        for a in agents:
            labels, box = a.partial_labels(), _window(a, context)
            crop = labels[box]
            info = GridInfo(crop.shape[1], crop.shape[0], RES, (0, 0, 0, 0, 0, 0, 1), 'map', (0, 0))
            inputs.append((crop, info, (a.episode.goal,)))
        results = completer.complete_labels_many(inputs)
        out = []
        for a, r in zip(agents, results):
            box = _window(a, context)
            labels = a.partial_labels()
            observed = labels >= 0  # what it has a label for (a wall that returned nothing: not)
            likelihood = np.zeros(labels.shape, np.float32)
            labels[box] = r.labels
            likelihood[box] = r.goal_probability
            out.append(plan_goal(observed, labels, likelihood, (a.episode.goal,), RES, a.pos, weights, a.target,
                                 a.stood, a.spent + a.blocked, a.refuted))
        return out
    out = []
    for a in agents:
        if policy == 'fbe':
            labels, likelihood, w = a.partial_labels(), np.zeros(a.world.shape, np.float32), \
                replace(weights, gain_m=0.0, goal_dist=0.0)
            observed = labels >= 0
        else:  # oracle: the exact path on to the goal is worth taking into account
            labels, w = a.world.labels, ORACLE_WEIGHTS
            likelihood = a.world.goal_cells(a.episode.goal).astype(np.float32)
            observed = a.observed
        # every policy drops a seen goal it reached without success (a false positive of its perception)
        # and, as explore_lite blacklists frontiers, a pose a plan did not move it towards (blocked)
        out.append(plan_goal(observed, labels, likelihood, (a.episode.goal,), RES, a.pos, w, spent=a.blocked,
                             refuted=a.refuted))
    return out


def _window(agent, context):
    """The part of the map given to the model: all of it, or a context x context square around the agent."""
    if context <= 0:
        return np.s_[:, :]
    H, W = agent.world.shape
    y0 = min(max(0, agent.pos[0] - context // 2), max(0, H - context))
    x0 = min(max(0, agent.pos[1] - context // 2), max(0, W - context))
    return np.s_[y0:y0 + context, x0:x0 + context]


def remember(agent):
    """Before a plan, as the node remembers at each completion: where the robot stands, the
    exploring pose it was sent to last once it stands within ARRIVED_M of it (spent), and likewise
    the seen-goal pose, which a robot still looking did not find the goal at (refuted)."""
    agent.stood.append(agent.pos)
    if agent.target is not None and math.dist(agent.pos, agent.target) * RES <= ARRIVED_M:
        agent.spent.append(agent.target)
    if agent.seen_target is not None and math.dist(agent.pos, agent.seen_target) * RES <= ARRIVED_M and \
            agent.seen_target not in agent.refuted:
        agent.refuted.append(agent.seen_target)


def run_policy(policy, worlds, episodes, completer=None, weights=ScoreWeights(), context=0, progress=None,
               sense_m: float = SENSE_M, noise: str = 'clean', seed: int = 0):
    """-> [Agent] after every episode ended, in episode order (agents advance in lockstep). noise: a
    perception-noise level (worlds/perception_noise.py); episode k perceives its floor with noise seed
    (seed, k), the same for every policy."""
    agents = [Agent(worlds[e.world], e, sense_m=sense_m, perceived=perceived(worlds[e.world], noise, (seed, k)))
              for k, e in enumerate(episodes)]
    while True:
        active = [a for a in agents if not a.done]
        if not active:
            return agents
        for a in active:
            remember(a)
        for a, plan in zip(active, _plans(policy, active, completer, weights, context)):
            a.plans += 1
            a.target = (plan.pose.row, plan.pose.col) if plan.pose is not None and not plan.goal_seen else None
            a.seen_target = (plan.pose.row, plan.pose.col) if plan.pose is not None and plan.goal_seen else None
            if plan.pose is not None and not plan.goal_seen and (plan.pose.row, plan.pose.col) == a.pos:
                a.own_cell_poses += 1
            moved = a.move_to((plan.pose.row, plan.pose.col)) if plan.pose is not None else 0.0
            a.stuck = a.stuck + 1 if moved == 0.0 else 0
            if moved == 0.0 and plan.pose is not None and not plan.goal_seen:
                a.blocked.append((plan.pose.row, plan.pose.col))
            if plan.pose is None or a.stuck >= MAX_STUCK and not a.done:
                a.done = True  # nowhere to go, or stuck (the plans that follow a pose it stands at are spent)
            if a.done and progress is not None:
                progress.update(1)


def perceived(world, noise: str, seed):
    """The PerceivedFloor of a world at a noise level, or None for clean (perfect perception)."""
    return None if noise == 'clean' else PerceivedFloor(world.labels, noise, seed)


def metrics(agents) -> dict:
    """SR and SPL in percent, DTS in metres, as in Habitat."""
    sr, spl, dts = [], [], []
    for a in agents:
        opt = a.episode.optimal_m
        sr.append(float(a.success))
        spl.append(float(a.success) * opt / max(a.travelled, opt))
        d = a.world.success_field(a.episode.goal)[a.pos]
        dts.append(0.0 if a.success else float(d) if np.isfinite(d) else opt)
    return {'SR': 100 * np.mean(sr), 'SPL': 100 * np.mean(spl), 'DTS': float(np.mean(dts)),
            'episodes': len(agents), 'path_m': float(np.mean([a.travelled for a in agents])),
            'own_cell_poses': int(sum(a.own_cell_poses for a in agents))}


def table(results: dict) -> str:
    lines = ['| policy | SR | SPL | DTS m | mean path m | episodes |', '|---|---|---|---|---|---|']
    for name, m in results.items():
        lines.append(f"| {name} | {m['SR']:.1f} | {m['SPL']:.1f} | {m['DTS']:.2f} | {m['path_m']:.1f} | "
                     f"{m['episodes']} |")
    return '\n'.join(lines)


def picture(runs: dict, worlds, episodes, path: str, count: int = 4, scale: int = 3):
    """The first `count` episodes side by side: each policy's path over the true map, the start as
    a black square, the goal cells outlined in black; -> path."""
    from PIL import Image, ImageDraw
    tiles = []
    for i, e in enumerate(episodes[:count]):
        world = worlds[e.world]
        rgb = labels_to_rgb(world.labels).copy()
        goal = world.goal_cells(e.goal)
        rgb[goal & ~ndimage.binary_erosion(goal)] = (0, 0, 0)
        img = Image.fromarray(np.ascontiguousarray(rgb[::-1])).resize(
            (world.shape[1] * scale, world.shape[0] * scale), Image.NEAREST)
        draw = ImageDraw.Draw(img)
        H = world.shape[0]
        for policy, agents in runs.items():
            pts = [((c + 0.5) * scale, (H - r - 0.5) * scale) for r, c in agents[i].path]
            if len(pts) > 1:
                draw.line(pts, fill=PATH_RGB.get(policy, (0, 0, 0)), width=2)
        sy, sx = e.start
        draw.rectangle([sx * scale - 4, (H - sy) * scale - 4, sx * scale + 4, (H - sy) * scale + 4], fill='black')
        draw.text((4, 4), f'{world.name} goal {e.goal} ' + ' '.join(
            f'{p}:{"ok" if a[i].success else "fail"}' for p, a in runs.items()), fill='black')
        tiles.append(img)
    if not tiles:
        return None
    width = sum(t.width for t in tiles) + 8 * (len(tiles) + 1)
    canvas = Image.new('RGB', (width, max(t.height for t in tiles) + 16), 'white')
    x = 8
    for t in tiles:
        canvas.paste(t, (x, 8))
        x += t.width + 8
    canvas.save(path)
    return path


def benchmark(worlds, episodes, policies, completer=None, weights=ScoreWeights(), context=0, progress=True,
              sense_m: float = SENSE_M, noise: str = 'clean', seed: int = 0):
    """-> ({policy: metrics}, {policy: [Agent]}, {policy: seconds})."""
    from tqdm import tqdm
    results, runs, seconds = {}, {}, {}
    for policy in policies:
        t0 = time.perf_counter()
        with tqdm(total=len(episodes), desc=policy, disable=not progress, leave=False) as bar:
            runs[policy] = run_policy(policy, worlds, episodes, completer, weights, context, bar, sense_m,
                                      noise, seed)
        seconds[policy] = time.perf_counter() - t0
        results[policy] = metrics(runs[policy])
    return results, runs, seconds


def main(argv=None):
    ap = argparse.ArgumentParser(prog='python -m fastmap_ros navbench', description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--dataset', choices=('gibson', 'procthor'), default='gibson')
    ap.add_argument('--split', choices=('test', 'val', 'guidance_val'), default='test',
                    help='params/splits.yaml part: test reports; val and guidance_val (Gibson floors held '
                         'out from the goal prior only) choose')
    ap.add_argument('--data', default=None, help=f'maps .npz (default: {DATA})')
    ap.add_argument('--episodes', type=int, default=50)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--policies', default=','.join(POLICIES))
    ap.add_argument('--variation', choices=tuple(VARIATIONS), default='default',
                    help='navbench\'s own choices: ' + '; '.join(
                        f'{k}: {v[0]} categories, starts {v[1]:g}-{v[2]:g} m, sensor {v[3]:g} m'
                        for k, v in VARIATIONS.items()).replace('1e+09', 'any'))
    ap.add_argument('--noise', choices=NOISE_LEVELS, default='clean',
                    help='perception noise of every policy but the oracle (worlds/perception_noise.py); '
                         'success is scored on the true floor (default: clean)')
    ap.add_argument('--context-cells', type=int, default=0,
                    help='cells of the square around the agent given to the model; 0 = the whole map (default)')
    ap.add_argument('--picture', default='navbench.png', help='PNG of the first episodes (default navbench.png)')
    ap.add_argument('--no-progress', action='store_true')
    score = list(SETTING_FIELDS)  # the goal pose's score settings, as the node reads them
    settings.add_options(ap, ['model_path', 'threads', 'backend', 'context_decoder', 'window_overlap',
                              'likelihood_smoothing', 'goal_likelihood', 'house_completion'] + score,
                         model_path={'help': 'model .safetensors (default: the shipped one)'})
    args = ap.parse_args(argv)
    settings.check_args(ap, args, ['threads', 'window_overlap', 'likelihood_smoothing'] + score)
    policies = [p.strip() for p in args.policies.split(',') if p.strip()]
    if set(policies) - set(POLICIES):
        ap.error(f'--policies: one or more of {", ".join(POLICIES)}')
    weights = goal_weights(args)
    worlds = load_worlds(args.dataset, args.split, args.data)
    categories, min_start, max_start, sense_m = VARIATIONS[args.variation]
    episodes = make_episodes(worlds, args.episodes, args.seed, CATEGORIES[categories], min_start, max_start)
    completer = None
    if 'fastmap' in policies:
        from fastmap_ros.completion.completer import MapCompleter
        completer = MapCompleter(model_path=args.model_path or None, threads=args.threads, backend=args.backend,
                                 use_context=args.context_decoder, overlap=args.window_overlap,
                                 smoothing=args.likelihood_smoothing, likelihood=args.goal_likelihood,
                                 house_completion=args.house_completion)
    t0 = time.perf_counter()
    results, runs, seconds = benchmark(worlds, episodes, policies, completer, weights, args.context_cells,
                                       not args.no_progress, sense_m, args.noise, args.seed)
    print(f'{args.dataset} {args.split} ({args.variation}, noise {args.noise}): {len(episodes)} episodes on '
          f'{len(worlds)} maps, seed {args.seed}; '
          f'gain_m={weights.gain_m} radius_m={weights.radius_m} gain_stat={weights.gain_stat} '
          f'goal_dist={weights.goal_dist} commit_m={weights.commit_m} '
          f'smoothing={args.likelihood_smoothing} likelihood={args.goal_likelihood} '
          f'context={args.context_cells or "whole map"}')
    print(table(results))
    print("exploring poses on the agent's own cell: " + ', '.join(f"{p} {m['own_cell_poses']}"
                                                                  for p, m in results.items()))
    print('seconds: ' + ', '.join(f'{p} {s:.0f}' for p, s in seconds.items())
          + f'; total {time.perf_counter() - t0:.0f}')
    if args.picture:
        print(picture(runs, worlds, episodes, args.picture))
    return 0


def goal_weights(args) -> ScoreWeights:
    return ScoreWeights().with_settings(vars(args))

"""`python -m fastmap_ros eval --protocol robot`: completion where a robot stands. Exploration states
of a split's floors or houses (`python -m fastmap_ros states`), each the whole floor as the robot has
seen it (optionally through perception noise, worlds/perception_noise.py), completed through
MapCompleter (the node's path: resampling, tiling, paste-back, the house-scale completion) with no
goal, scored on the unseen cells against the clean truth (training/robot_metrics.py), overall and
by observed share.

Rows: the default; the windows alone (house_completion off); nearest fill; the goal prior's argmax
(the most likely category where it is at least 0.5, floor elsewhere); floor everywhere."""
import numpy as np

from msg_adapters import GridInfo
from msg_adapters.labels import UNKNOWN

from fastmap_ros.completion.completer import MapCompleter
from fastmap_ros.model.layers import RESOLUTION_M
from fastmap_ros.runtime.house_prior import house_prior_of
from fastmap_ros.training.explore_states import OUT as STATES
from fastmap_ros.training.house_train import nearest_labels
from fastmap_ros.training.noisy_states import NoisyStates
from fastmap_ros.training.prior_train import StateSet
from fastmap_ros.training.robot_metrics import RobotStateMetrics

COLUMNS = ('mIoU', 'free_IoU', 'floor_outside', 'instance_recall', 'instance_precision')


def picked(states: NoisyStates, count: int) -> list:
    """`count` evenly spaced state indices (all where there are fewer)."""
    n = len(states)
    return list(np.unique(np.linspace(0, n - 1, min(count, n)).round().astype(int))) if n else []


def completer_fn(completer: MapCompleter):
    def run(labels):
        info = GridInfo(labels.shape[1], labels.shape[0], RESOLUTION_M, (0, 0, 0, 0, 0, 0, 1), 'map', (0, 0))
        return completer.complete_labels(labels, info).labels
    return run


def prior_argmax_fn(model):
    prior = house_prior_of(model)

    def run(labels):
        p = prior.category_probabilities(labels, RESOLUTION_M)
        out = np.where(p.max(0) >= 0.5, 2 + p.argmax(0), 1).astype(np.int8)
        return np.where(labels != UNKNOWN, labels, out)
    return run


def floor_everywhere(labels):
    return np.where(labels != UNKNOWN, labels, 1).astype(np.int8)


def evaluate_rows(rows: dict, states: NoisyStates, indices, noise: str, seed: int = 0) -> dict:
    """{row: metrics summary} of each completion function (label grid -> completed label grid) on
    the states, all seeing the same noisy inputs."""
    metrics = {name: RobotStateMetrics() for name in rows}
    for j in indices:
        k, _ = states.s.index[j]
        truth = states.s.worlds[k].labels
        labels, observed = states.labels(j, noise, seed)
        for name, fn in rows.items():
            metrics[name].add(truth, observed, fn(labels), float(states.s.cover[j]))
    return {name: m.summary() for name, m in metrics.items()}


def format_rows(results: dict) -> str:
    bins = list(next(iter(results.values()))['bins'])
    head = ['method'] + list(COLUMNS) + [f'mIoU {b}' for b in bins]
    lines = ['| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]
    f = (lambda v: '-' if v is None else f'{v:.2f}')
    for name, r in results.items():
        cells = [f(r[k]) for k in COLUMNS] + [f(r['bins'][b]['mIoU']) for b in bins]
        lines.append('| ' + ' | '.join([name] + cells) + ' |')
    n = next(iter(results.values()))['states']
    counts = ', '.join(f'{b} {r["states"]}' for b, r in next(iter(results.values()))['bins'].items())
    return '\n'.join(lines) + f'\n({n} states; by observed share: {counts})'


def run_protocol(model, dataset: str, split: str, count: int, noise: str, quick: bool = False,
                 states_dir: str = STATES, **completer_kw) -> dict:
    states = NoisyStates(StateSet(dataset, split, states_dir))
    if not len(states):
        raise SystemExit(f'no exploration states of {dataset} {split} under {states_dir}: run '
                         f'python -m fastmap_ros states --dataset {dataset} --split {split} first')
    rows = {'FastMap (default)': completer_fn(MapCompleter(model, **completer_kw))}
    if model.house is not None:
        rows['FastMap, windows only'] = completer_fn(MapCompleter(model, house_completion=False, **completer_kw))
    rows['nearest fill'] = nearest_labels
    if not quick:
        if model.prior is not None:
            rows["goal prior's argmax"] = prior_argmax_fn(model)
        rows['floor everywhere'] = floor_everywhere
    return evaluate_rows(rows, states, picked(states, count), noise)

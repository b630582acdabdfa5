"""The default goal likelihood (the house-scale goal prior, through MapCompleter with its defaults)
ranks the unseen cells near a hidden goal above the other unseen cells of generated homes explored
by a robot: AUC (training/goal_auc.py) over (state, goal) pairs. The controls, the same path with the
prior's output replaced, must fail: flat (0.5 everywhere), flat per category, the prior's own output
shuffled in space, and the prior's network re-initialised."""
import numpy as np
import pytest
import torch

from fastmap_ros.completion.completer import MapCompleter
from fastmap_ros.model.layers import RESOLUTION_M
from fastmap_ros.runtime.inference import FastMap
from fastmap_ros.training.goal_auc import near_goal_auc
from fastmap_ros.worlds.homes import explore_home, synthetic_home
from msg_adapters import GridInfo, layers_to_labels

HOMES = (0, 1, 2)
GOALS_PER_STATE = 4  # the categories with the most unseen cells
# measured when written: the model of 2026-12-19 0.633 on these pairs; flat, flat per category and
# shuffled 0.500, a re-initialised prior 0.472; the noisy-input prior shipped 2026-12-20: 0.610
MIN_AUC = 0.6


def pairs():
    """[(goal cells, observed, navigable, partial label grid, goal layer)] on robots' first two states
    of exploring generated homes of 16 x 20 m."""
    out = []
    for seed in HOMES:
        layers, rooms = synthetic_home(seed, 320, 400)
        labels = layers_to_labels(layers)
        masks, _ = explore_home(layers, rooms, seed, steps=4, coverage=0.7)
        for observed in masks[:2]:
            hidden = (layers[1:] & ~observed[None]).reshape(15, -1).sum(1)
            goals = [g for g in 1 + np.argsort(-hidden, kind='stable')[:GOALS_PER_STATE] if hidden[g - 1] >= 10]
            partial = np.where(observed, labels, -1).astype(np.int8)
            out += [(layers[g], observed, layers[0], partial, int(g)) for g in goals]
    return out


def mean_auc(completer, cases) -> float:
    info = lambda a: GridInfo(a.shape[1], a.shape[0], RESOLUTION_M, (0, 0, 0, 0, 0, 0, 1), 'map', (0, 0))  # noqa: E731
    results = completer.complete_labels_many([(p, info(p), (g,)) for _, _, _, p, g in cases])
    aucs = [near_goal_auc(goal, obs, nav, r.goal_probability) for (goal, obs, nav, _, _), r in zip(cases, results)]
    aucs = [a for a in aucs if a is not None]
    assert len(aucs) >= 0.8 * len(cases)
    return float(np.mean(aucs))


@pytest.fixture(scope='module')
def cases():
    return pairs()


def test_the_default_likelihood_ranks_the_cells_near_a_hidden_goal_first(model, cases):
    completer = MapCompleter(model)
    assert completer.likelihood == 'prior' and model.prior is not None  # the default path
    score = mean_auc(completer, cases)
    print(f'mean AUC over {len(cases)} (state, goal) pairs: {score:.3f}')
    assert score >= MIN_AUC


CONTROLS = {
    'flat': lambda p, goals: np.full_like(p, 0.5),
    'flat per category': lambda p, goals: np.full_like(p, 0.05 + 0.06 * goals[0]),
    'shuffled in space': lambda p, goals: p[np.random.default_rng(0).permutation(p.shape[0])][
        :, np.random.default_rng(1).permutation(p.shape[1])],
}


@pytest.mark.parametrize('control', list(CONTROLS))
def test_a_broken_prior_output_fails_it(model, cases, control):
    completer = MapCompleter(model)
    own, broken = completer.house_prior.probabilities, CONTROLS[control]
    completer.house_prior.probabilities = lambda labels, goals, res: broken(own(labels, goals, res), goals)
    score = mean_auc(completer, cases)
    print(f'mean AUC, {control}: {score:.3f}')
    assert score < MIN_AUC


def test_a_reinitialised_prior_fails_it(cases):
    broken = FastMap(threads=1)
    torch.manual_seed(0)
    for m in broken.prior.modules():
        if hasattr(m, 'reset_parameters'):
            m.reset_parameters()
    score = mean_auc(MapCompleter(broken), cases)
    print(f'mean AUC, re-initialised prior: {score:.3f}')
    assert score < MIN_AUC

"""scripts/likelihood_auc.py: its AUC and the states it replays along a path."""
import importlib.util
import os

import numpy as np

from test_navbench import CHAIR, dead_end_corridor
from fastmap_ros.tools import navbench

_path = os.path.join(os.path.dirname(__file__), '..', 'scripts', 'likelihood_auc.py')
_spec = importlib.util.spec_from_file_location('likelihood_auc', _path)
likelihood_auc = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(likelihood_auc)


def test_auc_of_a_perfect_a_reversed_and_a_flat_ranking():
    positive = np.array([True, True, False, False, False])
    score = np.array([0.9, 0.8, 0.1, 0.2, 0.3])
    assert likelihood_auc.auc(positive, score) == 1.0
    assert likelihood_auc.auc(positive, -score) == 0.0
    assert likelihood_auc.auc(positive, np.zeros(5)) == 0.5


def test_states_replay_the_path_every_two_metres():
    world = navbench.World('dead_end', dead_end_corridor())
    start = (30, 100)
    episode = navbench.Episode(0, CHAIR, start, float(world.success_field(CHAIR)[start]))
    agent = navbench.run_policy('fbe', [world], [episode])[0]
    states = likelihood_auc.states(agent, 2.0)
    assert states[0][1] == start and np.array_equal(states[0][0], navbench.Agent(world, episode).observed)
    # one state per 2 m of path at most, each seeing at least what the one before saw (the path may
    # come back over seen ground)
    assert 2 <= len(states) <= 1 + agent.travelled / 2.0
    for (a, _), (b, _) in zip(states, states[1:]):
        assert (b >= a).all()
    final = navbench.Agent(world, episode)
    for cell in agent.path[1:]:
        final.pos = cell
        final.observe()
    assert (final.observed >= states[-1][0]).all()


def test_noisy_states_carry_the_robots_own_labels():
    """--noise: each state's label grid is what the robot perceived (here a false chair on the floor),
    unknown where it has not seen; without noise, the truth on the observed cells."""
    from test_navbench import FalseChair
    world = navbench.World('dead_end', dead_end_corridor())
    start = (30, 100)
    episode = navbench.Episode(0, CHAIR, start, float(world.success_field(CHAIR)[start]))
    agent = navbench.run_policy('fbe', [world], [episode])[0]
    clean = likelihood_auc.perceived_states(agent, 2.0)
    assert all((seen == np.where(obs, world.labels, -1)).all() for obs, _, seen in clean)
    agent.perceived = FalseChair(world)
    noisy = likelihood_auc.perceived_states(agent, 2.0)
    assert [pos for _, pos, _ in noisy] == [pos for _, pos, _ in clean]
    assert any(((seen == 1 + CHAIR) & (world.labels == 1)).any() for _, _, seen in noisy)
    assert all((seen[~obs] == -1).all() for obs, _, seen in noisy)

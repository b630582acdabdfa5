"""Exploration states (fastmap_ros.worlds.exploration, `python -m fastmap_ros states`): robots that
explore with no goal, on a small generated floor."""
import numpy as np

from fastmap_ros.training import explore_states
from fastmap_ros.worlds.exploration import coverage, explore, ExploreSettings
from fastmap_ros.worlds.paths import frontier_cells
from fastmap_ros.worlds.robot import World


def two_rooms() -> np.ndarray:
    """Two 3 x 3 m rooms joined by a 1 m door, a bed in the far one."""
    layers = np.zeros((16, 70, 140), bool)
    layers[0, 5:65, 5:65] = True
    layers[0, 5:65, 75:135] = True
    layers[0, 30:50, 65:75] = True  # the door
    layers[4, 40:60, 110:130] = True  # bed
    layers[0] &= ~layers[1:].any(0)
    return layers


def test_frontiers_are_seen_free_cells_next_to_unseen_ones():
    observed = np.zeros((5, 5), bool)
    observed[:, :3] = True
    free = np.ones((5, 5), bool)
    free[0, 2] = False
    assert frontier_cells(observed, free)[:, 2].tolist() == [False, True, True, True, True]
    assert not frontier_cells(observed, free)[:, :2].any()


def test_nearest_frontier_robot_explores_the_whole_floor_and_states_only_grow():
    world = World('two_rooms', two_rooms())
    states = explore(world, np.random.default_rng(0), 'nearest', ExploreSettings(budget_m=60.0, max_states=100))
    assert len(states) >= 3
    for a, b in zip(states, states[1:]):
        assert (b >= a).all()
    shares = [coverage(s, world) for s in states]
    assert shares[0] < 0.5 < 0.95 <= shares[-1]
    assert states[-1][world.goal_cells(4)].any()  # it saw the bed on its way


def test_trajectories_come_from_the_seed(tmp_path, monkeypatch):
    world = World('two_rooms', two_rooms())
    a = explore_states.floor_states(world, 2, seed=3, s=ExploreSettings(budget_m=20.0))
    b = explore_states.floor_states(world, 2, seed=3, s=ExploreSettings(budget_m=20.0))
    c = explore_states.floor_states(world, 2, seed=4, s=ExploreSettings(budget_m=20.0))
    assert np.array_equal(a['observed'], b['observed']) and not np.array_equal(a['observed'], c['observed'])
    assert (a['coverage'] <= explore_states.MAX_COVERAGE).all()
    path = tmp_path / 'floor.npz'
    np.savez_compressed(path, **a)
    observed, cover = explore_states.load_floor_states(str(path))
    assert observed.shape == (len(a['coverage']),) + world.shape
    assert np.allclose([coverage(o, world) for o in observed], cover)


def test_states_command_writes_each_floor_once(tmp_path, monkeypatch, capsys):
    floors = {'two_rooms': two_rooms()}
    monkeypatch.setattr(explore_states, 'split_floors', lambda *a, **k: floors)
    argv = ['--dataset', 'gibson', '--split', 'train', '--trajectories', '1', '--budget-m', '10',
            '--out', str(tmp_path)]
    assert explore_states.main(argv) == 0
    path = tmp_path / 'gibson' / 'train' / 'two_rooms.npz'
    assert path.exists() and '1 floors written' in capsys.readouterr().out
    stamp = path.stat().st_mtime_ns
    assert explore_states.main(argv) == 0
    assert '0 floors written, 1 already there' in capsys.readouterr().out and path.stat().st_mtime_ns == stamp
    # another seed: a file of its own beside the first, and both are the floor's states
    assert explore_states.main(argv + ['--seed', '2']) == 0
    more = tmp_path / 'gibson' / 'train' / 'two_rooms.seed2.npz'
    assert more.exists() and path.stat().st_mtime_ns == stamp
    (tmp_path / 'gibson' / 'train' / 'two_rooms_x.seed1.npz').write_bytes(b'')  # another floor's name
    assert explore_states.floor_state_paths(str(tmp_path), 'gibson', 'train', 'two_rooms') == [str(path), str(more)]

"""`navbench` on a tiny generated floor built so that knowing the goal must win: a corridor whose
nearest frontier (just behind a couch, to the left) leads into a dead end, with the chair at the far
right end."""
import numpy as np
import pytest

from fastmap_ros.completion.completer import MapCompleter
from fastmap_ros.tools import navbench

CHAIR, COUCH = 1, 2


def dead_end_corridor() -> np.ndarray:
    layers = np.zeros((16, 60, 400), bool)
    layers[0, 20:40, 10:390] = True  # a 1 m wide, 19 m long corridor
    layers[COUCH, 20:37, 80:85] = True  # leaves a 15 cm gap to the left
    layers[CHAIR, 25:35, 380:390] = True
    layers[0] &= ~layers[1:].any(0)
    return layers


@pytest.fixture(scope='module')
def run():
    world = navbench.World('dead_end', dead_end_corridor())
    starts = [(30, 95), (24, 100)]
    episodes = [navbench.Episode(0, CHAIR, s, float(world.success_field(CHAIR)[s])) for s in starts]
    # the corridor was built for FastMap's per-window marginal, which draws the chair at its far end;
    # the house-scale prior (the default) has no such cue in a bare corridor (see the test below)
    completer = MapCompleter(threads=1, backend='torch', use_context=False, likelihood='marginal')
    return navbench.benchmark([world], episodes, navbench.POLICIES, completer, progress=False)


def test_default_guidance_is_no_worse_than_nearest_frontier_in_the_corridor(run):
    world = navbench.World('dead_end', dead_end_corridor())
    starts = [(30, 95), (24, 100)]
    episodes = [navbench.Episode(0, CHAIR, s, float(world.success_field(CHAIR)[s])) for s in starts]
    completer = MapCompleter(threads=1, backend='torch', use_context=False)
    assert completer.likelihood_in_use == 'prior'
    results, _, _ = navbench.benchmark([world], episodes, ('fastmap',), completer, progress=False)
    assert results['fastmap']['SR'] == 100.0
    assert results['fastmap']['SPL'] >= run[0]['fbe']['SPL'] - 1.0


def test_table_lists_every_policy_with_habitat_metrics(run):
    results, runs, seconds = run
    assert list(results) == list(navbench.POLICIES) == list(seconds)
    lines = navbench.table(results).splitlines()
    assert lines[0] == '| policy | SR | SPL | DTS m | mean path m | episodes |'
    assert [line.split('|')[1].strip() for line in lines[2:]] == list(navbench.POLICIES)
    for m in results.values():
        assert m['episodes'] == 2 and 0 <= m['SR'] <= 100 and 0 <= m['SPL'] <= m['SR'] and m['DTS'] >= 0
    assert results['fastmap']['own_cell_poses'] == 0  # never sent to where it stands
    for agents in runs.values():
        for a in agents:  # every step is to a neighbouring navigable cell, within the budget
            steps = np.abs(np.diff(np.array(a.path), axis=0)).max(1)
            assert steps.max() == 1 and all(a.world.navigable[c] for c in a.path)
            assert a.travelled <= navbench.BUDGET_M + 0.1


def test_oracle_beats_nearest_frontier_where_it_must(run):
    results, runs, _ = run
    fbe, oracle = results['fbe'], results['oracle']
    assert oracle['SR'] == fbe['SR'] == 100.0
    assert oracle['SPL'] > 90.0  # straight to the chair
    assert fbe['SPL'] < oracle['SPL'] - 15.0  # first into the dead end behind the couch
    assert min(c[1] for c in runs['fbe'][0].path) < 80 <= min(c[1] for c in runs['oracle'][0].path)


def test_guided_policy_beats_nearest_frontier_where_it_must(run):
    """The corridor is built for the goal likelihood to pay off: the guided policy passes the nearest
    frontier's dead end by (FBE walks to column 40 of it) and is shorter on every episode."""
    results, runs, _ = run
    fbe, guided = results['fbe'], results['fastmap']
    assert guided['SR'] == 100.0
    assert guided['SPL'] > fbe['SPL'] + 10.0  # 86.6 against 68.2 when written
    for a, b in zip(runs['fastmap'], runs['fbe']):
        assert a.travelled < b.travelled
        assert min(c[1] for c in a.path) > 70 > min(c[1] for c in b.path)  # the dead end ends at 80


def test_picture_is_written(run, tmp_path):
    results, runs, _ = run
    from PIL import Image
    world = runs['fbe'][0].world
    path = navbench.picture(runs, [world], [a.episode for a in runs['fbe']], str(tmp_path / 'nb.png'))
    with Image.open(path) as img:
        assert img.width > world.shape[1] and img.height > world.shape[0]


def test_score_options_default_to_the_settings():
    import argparse
    from fastmap_ros import settings
    from fastmap_ros.completion.goal_pose import ScoreWeights
    ap = argparse.ArgumentParser()
    settings.add_options(ap, ['goal_gain_m', 'goal_gain_radius_m', 'goal_gain_stat', 'goal_path_weight'])
    assert navbench.goal_weights(ap.parse_args([])) == ScoreWeights()
    assert navbench.goal_weights(ap.parse_args(['--goal-gain-stat', 'max'])).gain_stat == 'max'
    with pytest.raises(SystemExit):
        navbench.main(['--goal-gain-stat', 'median'])


class FalseChair:
    """Perception that sees a chair on the floor 2 m right of the start, where there is none."""

    def __init__(self, world):
        self.world = world

    def noisy_labels_first_seen(self, first_seen):
        labels = np.where(first_seen >= 0, self.world.labels, -1).astype(np.int8)
        fake = np.zeros(labels.shape, bool)
        fake[28:32, 140:144] = True
        labels[fake & (labels == 1)] = 1 + CHAIR
        return labels


@pytest.mark.parametrize('policy', ['fbe', 'fastmap'])
def test_a_false_positive_goal_is_dropped_and_the_search_goes_on(policy, monkeypatch):
    """Every policy drives to a seen chair; at the false one it finds nothing (no success), drops it
    and explores on to the true chair at the far end. The control without the memory of refuted
    poses stops at the false chair (nowhere new to go) and fails."""
    world = navbench.World('dead_end', dead_end_corridor())
    start = (30, 100)
    episodes = [navbench.Episode(0, CHAIR, start, float(world.success_field(CHAIR)[start]))]
    monkeypatch.setattr(navbench, 'perceived', lambda w, noise, seed: FalseChair(w))
    completer = MapCompleter(threads=1, backend='torch', use_context=False) if policy == 'fastmap' else None
    (agent,) = navbench.run_policy(policy, [world], episodes, completer, noise='medium')
    assert agent.success and agent.refuted, (agent.success, agent.refuted, agent.travelled)
    assert all(abs(c - 142) * navbench.RES < 1.0 for _, c in agent.refuted)
    real_remember = navbench.remember

    def forgetful(a):
        real_remember(a)
        a.refuted.clear()
    monkeypatch.setattr(navbench, 'remember', forgetful)
    (control,) = navbench.run_policy(policy, [world], episodes, completer, noise='medium')
    assert not control.success


def test_variations_set_the_sensor_and_the_starts(monkeypatch, capsys):
    """navbench --variation: sensor_1.5m and sensor_4m run the agent with that sensor range (the 4 m
    one sees more of the corridor at its start), far_starts asks for starts beyond 30 m, near_starts
    for starts within 6 m of the goal, of any of the 15 categories."""
    world = navbench.World('dead_end', dead_end_corridor())
    monkeypatch.setattr(navbench, 'load_worlds', lambda *a, **k: [world])
    seen, asked = {}, []
    real_run, real_episodes = navbench.run_policy, navbench.make_episodes

    def run_policy(policy, worlds, episodes, *args, **kwargs):
        agents = real_run(policy, worlds, episodes, *args, **kwargs)
        if agents:  # the 19 m corridor has no start beyond 30 m
            seen[args[4]] = agents[0].observed.sum()  # benchmark passes sense_m fifth
        return agents

    def make_episodes(worlds, count, seed, goals, min_start, max_start):
        asked.append((min_start, max_start, tuple(goals)))
        return real_episodes(worlds, count, seed, goals, min_start, max_start)
    monkeypatch.setattr(navbench, 'run_policy', run_policy)
    monkeypatch.setattr(navbench, 'make_episodes', make_episodes)
    for variation in ('sensor_1.5m', 'sensor_4m', 'far_starts', 'near_starts'):
        assert navbench.main(['--variation', variation, '--policies', 'fbe', '--episodes', '2', '--picture', '',
                              '--no-progress']) == 0
        assert f'({variation}, noise clean)' in capsys.readouterr().out
    assert set(seen) == {1.5, 4.0, navbench.SENSE_M} and seen[4.0] > seen[1.5]
    far, near = asked[2], asked[3]
    assert far[0] == navbench.MAX_START_M and far[1] > 1e6 and far[2] == navbench.GOAL_LAYERS
    assert near == (navbench.MIN_START_M, 6.0, navbench.CATEGORIES['all'])


def corridor_with_a_closet() -> np.ndarray:
    """A 7 m corridor with a small closet off its near (left) end and a big furnished room at its far
    (right) end, the bed in that room's far corner: the nearest frontier is the closet's."""
    layers = np.zeros((16, 240, 400), bool)
    layers[0, 110:130, 60:200] = True
    layers[0, 95:110, 60:75] = True
    layers[0, 40:200, 200:380] = True
    for y in range(60, 190, 40):
        for x in range(220, 370, 50):
            layers[COUCH if (x + y) % 3 else CHAIR, y:y + 10, x:x + 12] = True
    layers[BED, 170:195, 330:370] = True
    layers[0] &= ~layers[1:].any(0)
    return layers


BED = 4


def test_the_default_guidance_needs_its_likelihood():
    """The default path (the shipped goal prior, the region gain) takes the robot past the closet
    towards the room, where the unseen space and the likelihood lie; with the likelihood zeroed it
    explores as nearest frontier does, closet first, and its path is far longer."""
    world = navbench.World('closet', corridor_with_a_closet())
    start = (120, 90)
    episodes = [navbench.Episode(0, BED, start, float(world.success_field(BED)[start]))]
    completer = MapCompleter(threads=1, backend='torch')
    (guided,) = navbench.run_policy('fastmap', [world], episodes, completer)
    (fbe,) = navbench.run_policy('fbe', [world], episodes)
    real = completer.complete_labels_many

    def zeroed(maps):
        results = real(maps)
        for r in results:
            r.goal_probability = np.zeros_like(r.goal_probability)
        return results
    completer.complete_labels_many = zeroed
    (blind,) = navbench.run_policy('fastmap', [world], episodes, completer)
    assert guided.success and blind.success and fbe.success
    assert guided.travelled < 0.8 * blind.travelled, (guided.travelled, blind.travelled)
    assert guided.travelled < 0.8 * fbe.travelled


def test_an_exploring_pose_on_the_agents_own_cell_is_counted(monkeypatch):
    """The count the tables print: a planner that sends the agent to where it stands is counted at
    every such plan (3: the episode ends when it is stuck), a seen-goal pose there is not."""
    from fastmap_ros.completion.goal_pose import Candidate, GoalPlan
    world = navbench.World('dead_end', dead_end_corridor())
    start = (30, 95)
    episodes = [navbench.Episode(0, CHAIR, start, float(world.success_field(CHAIR)[start]))]
    for goal_seen, expected in ((False, navbench.MAX_STUCK), (True, 0)):
        monkeypatch.setattr(navbench, 'plan_goal', lambda *args, seen=goal_seen, **kw: GoalPlan(
            Candidate(*args[5], 0.0, 0.0, 0.0, 0.0), goal_seen=seen))
        results, _, _ = navbench.benchmark([world], episodes, ('fbe',), progress=False)
        assert results['fbe']['own_cell_poses'] == expected

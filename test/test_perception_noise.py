"""fastmap_ros.worlds.perception_noise on generated homes: clean is the truth, each error kind shows at
its level, decisions hold over an episode, drift shifts what is seen later."""
import numpy as np
import pytest

from fastmap_ros.worlds.homes import synthetic_home
from fastmap_ros.worlds.perception_noise import LEVELS, NoiseLevel, PerceivedFloor, trajectory_starts
from fastmap_ros.worlds.robot import World


@pytest.fixture(scope='module')
def world():
    return World('home', synthetic_home(7)[0])


def _growing_masks(shape, steps=6):
    """Observed masks that grow column band by column band (each contains the one before)."""
    H, W = shape
    return [np.broadcast_to(np.arange(W) < (k + 1) * W // steps, (H, W)).copy() for k in range(steps)]


def test_clean_is_the_truth_on_the_seen_cells(world):
    masks = _growing_masks(world.shape)
    p = PerceivedFloor(world.labels, 'clean', seed=3)
    assert np.array_equal(p.noisy_labels(masks), np.where(masks[-1], world.labels, -1))


def test_each_level_errs_more_than_the_one_below(world):
    full = np.ones(world.shape, bool)
    wrong = []
    for name in ('low', 'medium', 'high'):
        shares = [float((PerceivedFloor(world.labels, name, seed=s).noisy_labels([full]) != world.labels).mean())
                  for s in range(4)]
        wrong.append(np.mean(shares))
    assert 0 < wrong[0] < wrong[1] < wrong[2]


def test_misses_confusions_and_false_positives_are_object_wide_and_hold_over_an_episode(world):
    masks = _growing_masks(world.shape)
    lv = NoiseLevel(miss=(1.0, 1.0, 1.0))
    missed = PerceivedFloor(world.labels, lv, seed=1).noisy_labels(masks)
    assert not (missed[masks[-1]] > 1).any()  # every object missed: obstacles with no layer
    assert ((missed == 0) & (world.labels > 1) & masks[-1]).sum() == ((world.labels > 1) & masks[-1]).sum()
    p = PerceivedFloor(world.labels, 'high', seed=5)
    early, late = p.noisy_labels(masks[:3]), p.noisy_labels(masks)
    assert np.array_equal(early[masks[2]], late[masks[2]])  # what was seen stays as it was seen
    again = PerceivedFloor(world.labels, 'high', seed=5).noisy_labels(masks)
    assert np.array_equal(late, again)  # the same seed, the same noise
    other = PerceivedFloor(world.labels, 'high', seed=6).noisy_labels(masks)
    assert not np.array_equal(late, other)
    fp = PerceivedFloor(world.labels, NoiseLevel(false_per_10m2=5.0), seed=2).perceived
    assert ((fp > 1) & (world.labels == 1)).any()  # blobs on the floor


def test_drift_shifts_what_is_seen_later_and_not_what_was_seen_first(world):
    masks = _growing_masks(world.shape)
    p = PerceivedFloor(world.labels, NoiseLevel(drift=0.05, drift_deg=0.5), seed=4)
    out = p.noisy_labels(masks)
    first = masks[0]
    assert np.array_equal(out[first], world.labels[first])
    later = masks[-1] & ~masks[-2]
    assert (out[later] != world.labels[later]).mean() > 0.05
    errors = p.pose_errors(len(masks))
    assert np.all(errors[0] == 0) and np.abs(errors[-1]).sum() > 0
    bounded = PerceivedFloor(world.labels, NoiseLevel(drift=0.05, drift_bound_m=0.1), seed=4).pose_errors(40)
    assert np.hypot(bounded[:, 0], bounded[:, 1]).max() * 0.05 <= 0.1 + 1e-9


def test_trajectory_starts_split_a_states_file_where_a_state_does_not_contain_the_one_before():
    a = _growing_masks((4, 12), 3)
    b = [m[:, ::-1].copy() for m in _growing_masks((4, 12), 2)]
    assert trajectory_starts(np.stack(a + b)).tolist() == [0, 0, 0, 3, 3]


def test_levels_are_the_documented_ones():
    assert list(LEVELS) == ['clean', 'low', 'medium', 'high']
    with pytest.raises(ValueError, match='noise level'):
        PerceivedFloor(np.zeros((4, 4), np.int8), 'loud')


def test_objmask50_under_noise_feeds_the_noisy_view_and_scores_the_clean_truth():
    """eval --noise on objmask50: the predictor gets the perceived layers of the observed cells (a
    wall that returned nothing unobserved), the same for a seed; the metrics get the clean truth."""
    from fastmap_ros.training import evaluate as ev
    from fastmap_ros.training.data import Case, noisy_cases
    rng = np.random.default_rng(0)
    truth = np.zeros((16, 224, 224), bool)
    truth[0, 20:200, 20:200] = True
    for k in range(12):  # chairs and couches on the floor
        y, x = rng.integers(30, 180, 2)
        truth[1 + k % 2, y:y + 8, x:x + 8] = True
        truth[0, y:y + 8, x:x + 8] = False
    observed = np.zeros((224, 224), bool)
    observed[:, :112] = True
    cases = [Case(truth, observed, 1)] * 4
    assert noisy_cases(cases, 'clean') == cases
    noisy = noisy_cases(cases, 'high', seed=3)
    again = noisy_cases(cases, 'high', seed=3)
    assert all((a.input_layers == b.input_layers).all() for a, b in zip(noisy, again))
    assert any((n.input_layers != c.layers).any() for n, c in zip(noisy, cases))
    assert all(not n.input_layers[:, ~observed].any() and (n.truth == truth).all() and
               (n.observed == observed).all() for n in noisy)
    seen = []

    def predictor(layers, obs, goal):
        seen.append((layers.copy(), obs.copy()))
        return layers, layers[goal]
    ev.evaluate(predictor, noisy[:1])
    assert (seen[0][0] == noisy[0].input_layers).all() and (seen[0][1] == noisy[0].input_observed).all()

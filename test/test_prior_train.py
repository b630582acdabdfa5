"""The goal prior's training inputs (fastmap_ros.training.prior_train): a robot's states and
half-observed windows, on generated homes; the guidance floors stay out of training."""
import os

import numpy as np
import pytest

from fastmap_ros.training import explore_states, prior_train, splits
from fastmap_ros.training.noisy_states import NoisyStates
from fastmap_ros.training.train import _prior_options
from fastmap_ros.worlds.exploration import ExploreSettings
from fastmap_ros.worlds.homes import synthetic_home
from fastmap_ros.worlds.robot import World


@pytest.fixture(scope='module')
def homes():
    return {f'home_{i}': synthetic_home(seed=i, height=256, width=288)[0] for i in range(3)}


@pytest.fixture(scope='module')
def state_files(tmp_path_factory, homes):
    """States of home_0 and home_1 under train/, and a split table that holds home_1 out of the prior."""
    root = tmp_path_factory.mktemp('states')
    np.savez(root / 'g.npz', **homes)
    table = {'gibson': {'maps': str(root / 'g.npz'), 'val': ['home_2'], 'test': [], 'guidance_val': ['home_1']},
             'procthor': {'maps': str(root / 'g.npz'), 'seed': 0, 'val': 0, 'test': 0}}
    for name in ('home_0', 'home_1'):
        found = explore_states.floor_states(World(name, homes[name]), 1, seed=0, s=ExploreSettings(budget_m=15.0))
        path = explore_states.state_path(str(root), 'gibson', 'train', name)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        np.savez_compressed(path, **found)
    return str(root), table


@pytest.fixture
def states_dir(state_files, monkeypatch):
    root, table = state_files
    monkeypatch.setattr(splits, 'load_splits', lambda *a, **k: table)
    return root


def test_the_guidance_floor_is_a_val_set_and_not_trained_on(states_dir):
    train = prior_train.StateSet('gibson', 'prior_train', states_dir)
    guidance = prior_train.StateSet('gibson', 'guidance_val', states_dir)
    assert [w.name for w in train.worlds] == ['home_0'] and len(train) > 0
    assert [w.name for w in guidance.worlds] == ['home_1'] and len(guidance) > 0


def test_a_window_hides_one_goal_category_and_half_its_patches(states_dir):
    s = prior_train.StateSet('gibson', 'prior_train', states_dir)
    rng = np.random.default_rng(1)
    side = prior_train.WINDOW // 4  # prior cells a side
    for _ in range(10):
        x, y, m = s.window_inputs(rng, 0.5, 0.1)
        assert x.shape[1:] == y.shape[1:] == m.shape == (side, side)
        observed = x[0]
        assert 0.3 < observed.mean() < 0.7  # about half the patches hidden (plus the goal's)
        assert (m[observed >= 0.5] == 0).all() and (m[observed < 0.5] > 0).any()
        # a goal category present in the window's truth is hidden entirely: some category with
        # targets under the hidden cells has no observed share at all
        present = [c for c in range(1, 16) if y[c - 1].any()]
        assert any(x[1 + c].sum() == 0 and y[c - 1][observed < 0.5].any() for c in present)
        # the targets lie where the features do: a cell seen holding category c is near c
        for c in range(1, 16):
            assert y[c - 1][x[1 + c] > 0].all()


def test_a_batch_of_windows_only_when_window_share_is_one(states_dir):
    s = NoisyStates(prior_train.StateSet('gibson', 'prior_train', states_dir))
    rng = np.random.default_rng(0)
    tc = prior_train.PriorTrainConfig(batch=4, crop=64, window_share=1.0)
    x, y, m = prior_train.batch([s], rng, tc)
    assert x.shape == (4, 34, 64, 64) and y.shape == (4, 15, 64, 64) and m.shape == (4, 1, 64, 64)
    # a window is 56 prior cells a side: the crop's far rows are padding with no weight
    assert (m[:, :, 56:] == 0).all() and (m[:, :, :, 56:] == 0).all()
    tc = prior_train.PriorTrainConfig(batch=4, crop=64, window_share=0.0)
    x, y, m = prior_train.batch([s], rng, tc)
    assert (m[:, :, 56:] > 0).any() or (m[:, :, :, 56:] > 0).any()  # states span the whole home


def test_noisy_inputs_keep_the_clean_targets(states_dir):
    """noise_mix: the features are those of the perceived map, the targets and the home those of the
    clean truth; a clean-only mix draws no noise (its batches are those of a run before the option)."""
    s = NoisyStates(prior_train.StateSet('gibson', 'prior_train', states_dir))
    j = len(s) - 1  # the last state has seen the most
    x, y, m = s.inputs(j, 'clean', 0, 0.1)
    xn, yn, mn = s.inputs(j, 'high', 0, 0.1)
    assert np.array_equal(y, yn) and not np.allclose(x, xn)
    assert all(set(np.unique(w).astype(float).round(6).tolist()) <= {0.0, 0.1, 1.0} for w in (m, mn))
    # clean: the truth on the observed cells, as the batches were made before noise_mix
    k, i = s.s.index[j]
    truth_x = prior_train.prior_features(np.where(s.s.observed[k][i], s.s.worlds[k].labels, -1), distances=True)
    truth_m = ((truth_x[0] < 0.5) * np.where(s.s.home[k], 1.0, 0.1)).astype(np.float32)
    assert all(np.array_equal(a, b) for a, b in zip((x, y, m), (truth_x, s.s.targets[k], truth_m)))
    tc = prior_train.PriorTrainConfig(batch=3, crop=32)
    noisy = prior_train.PriorTrainConfig(batch=3, crop=32, noise_mix=(0.0, 0.0, 1.0, 0.0))
    a = prior_train.batch([s], np.random.default_rng(5), tc)
    b = prior_train.batch([s], np.random.default_rng(5), tc)
    c = prior_train.batch([s], np.random.default_rng(5), noisy)
    assert all(np.array_equal(u, v) for u, v in zip(a, b))
    assert not all(np.array_equal(u, v) for u, v in zip(a, c))


def test_the_val_curve_has_a_column_per_noise_level(states_dir, tmp_path):
    import json
    tc = prior_train.PriorTrainConfig(steps=2, batch=2, crop=32, val_every=2, val_states=2,
                                      noise_mix=(0.5, 0.0, 0.5, 0.0), val_noise=('clean', 'medium'))
    _run(tmp_path / 'noisy', tc, states_dir)
    with open(tmp_path / 'noisy' / 'train_log.jsonl') as f:
        record = [json.loads(line) for line in f][-1]
    assert {'gibson_guidance_auc_low', 'gibson_guidance_medium_auc_low',
            'gibson_guidance_medium_pairs_all'} <= set(record)


def test_prior_options_take_the_type_of_each_field():
    assert _prior_options(['window_share=0.3', 'steps=40', 'window_ratio=0.2,0.6', 'val_noise=clean,medium']) == {
        'window_share': 0.3, 'steps': 40, 'window_ratio': (0.2, 0.6), 'val_noise': ('clean', 'medium')}
    with pytest.raises(SystemExit, match='PriorTrainConfig field'):
        _prior_options(['no_such_field=1'])
    with pytest.raises(SystemExit):
        _prior_options(['window_share'])


def _run(run_dir, tc, states_dir):
    from fastmap_ros.training.train import _load_state, _log, _save_state, _steps
    os.makedirs(run_dir, exist_ok=True)
    return prior_train.train_prior(str(run_dir), _log, lambda *a: _steps(*a, show=False), _save_state, _load_state,
                                   tc, states_dir=states_dir)


def test_with_ema_the_snapshot_is_the_moving_average_not_the_last_weights(states_dir, tmp_path):
    import torch
    from safetensors.torch import load_file
    tc = prior_train.PriorTrainConfig(steps=3, batch=2, crop=32, val_every=3, val_states=2, ema_decay=0.5)
    _, snapshot = _run(tmp_path / 'ema', tc, states_dir)
    state = torch.load(tmp_path / 'ema' / 'prior_state.pt', weights_only=True)
    written = {k[len('prior.'):]: v for k, v in load_file(snapshot).items()}
    assert all(torch.equal(written[k], v) for k, v in state['prior_ema'].items())
    assert any(not torch.equal(written[k], v) for k, v in state['prior'].items())
    # without it, the snapshot is the trained weights
    _, snapshot = _run(tmp_path / 'raw', prior_train.PriorTrainConfig(steps=3, batch=2, crop=32, val_every=3,
                                                                      val_states=2), states_dir)
    state = torch.load(tmp_path / 'raw' / 'prior_state.pt', weights_only=True)
    written = {k[len('prior.'):]: v for k, v in load_file(snapshot).items()}
    assert 'prior_ema' not in state and all(torch.equal(written[k], v) for k, v in state['prior'].items())


def test_a_fusion_head_trains_alone_on_the_frozen_house_completion(states_dir, tmp_path):
    """train --stage house --fusion-width: the snapshot's U-Net is the --init model's house completion
    bit for bit, its head has left zero, and the written part loads as a house completion."""
    import json
    import torch
    from fastmap_ros.model.checkpoint import DEFAULT_MODEL, load_house_completion, read_metadata
    from fastmap_ros.training import house_train
    from fastmap_ros.training.train import _load_state, _log, _save_state, _steps
    tc = house_train.HouseTrainConfig(steps=3, batch=2, crop=32, val_every=3, val_states=1, window_share=0.5,
                                      fusion_width=8)
    run_dir = tmp_path / 'fusion'
    os.makedirs(run_dir)
    snapshot = house_train.train_house(str(run_dir), _log, lambda *a: _steps(*a, show=False), _save_state,
                                       _load_state, tc, states_dir=states_dir, init=DEFAULT_MODEL)
    trained = load_house_completion(snapshot, json.loads(read_metadata(snapshot)['config']))
    base = load_house_completion(DEFAULT_MODEL, json.loads(read_metadata(DEFAULT_MODEL)['config']))
    assert trained.cfg.fusion_width == 8 and trained.input_channels == base.input_channels + 16
    for k, v in base.state_dict().items():
        assert torch.equal(trained.state_dict()[k], v), k
    assert trained.fusion[-1].weight.abs().sum() > 0


def test_the_prior_stage_keeps_the_init_models_other_parts(states_dir, tmp_path, monkeypatch):
    """train --stage prior writes --init's model with the new prior: the house completion (and the
    rest) as --init has them."""
    from safetensors import safe_open
    from fastmap_ros.model.checkpoint import DEFAULT_MODEL
    from fastmap_ros.training import train
    real = prior_train.train_prior
    monkeypatch.setattr(prior_train, 'train_prior', lambda *a, **k: real(*a, states_dir=states_dir))
    out = tmp_path / 'model.safetensors'
    train.main(['--stage', 'prior', '--init', DEFAULT_MODEL, '--run-dir', str(tmp_path / 'run'), '--steps', '2',
                '--threads', '1', '--output', str(out)] +
               [f'--prior-option={o}' for o in ('val_every=2', 'batch=2', 'crop=32', 'val_states=2')])
    with safe_open(DEFAULT_MODEL, 'pt') as a, safe_open(str(out), 'pt') as b:
        kept = [k for k in a.keys() if not k.startswith('prior.')]
        assert any(k.startswith('house.') for k in kept) and set(kept) <= set(b.keys())
        assert all(a.get_tensor(k).equal(b.get_tensor(k)) for k in kept)
        assert any(not a.get_tensor(k).equal(b.get_tensor(k)) for k in a.keys() if k.startswith('prior.'))

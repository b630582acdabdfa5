"""The house-scale goal prior: its inputs and targets, the model file part, and how the completion
uses it (unobserved cells only; the goal drawn only where it is likely)."""
import numpy as np
import pytest
import torch

from fastmap_ros.completion.completer import MapCompleter
from fastmap_ros.model.checkpoint import (DEFAULT_MODEL, load_context_decoder, load_goal_prior, load_model,
                                          save_model)
from fastmap_ros.model.goal_prior import (build_goal_prior, GoalPriorConfig, prior_features,
                                          prior_shape, prior_targets, upsample)
from fastmap_ros.runtime.house_prior import HousePrior, prior_probabilities
from fastmap_ros.runtime.inference import FastMap
from model_fixtures import make_tiny_model
from msg_adapters import GridInfo

BED = 4


def _info(shape, res=0.05):
    return GridInfo(shape[1], shape[0], res, (0, 0, 0, 0, 0, 0, 1), 'map', (0, 0))


def test_features_are_the_observed_and_label_shares_of_each_block():
    labels = np.full((8, 9), -1, np.int8)  # 2 x 3 prior cells (the last column padded)
    labels[:4, :4] = 1  # floor
    labels[0, 0] = 1 + BED
    x = prior_features(labels)
    assert x.shape == (17, 2, 3) and prior_shape(labels.shape) == (2, 3)
    assert x[0, 0, 0] == 1.0 and x[0, 1, 0] == 0.0  # observed share
    assert x[1, 0, 0] == pytest.approx(15 / 16) and x[1 + BED, 0, 0] == pytest.approx(1 / 16)
    assert x[0, 0, 2] == 0.0  # padding is unknown


def test_features_equal_a_block_by_block_count_on_any_grid():
    """The shares of each prior cell counted one block at a time, against prior_features' single
    bincount: equal to the bit, on grids of sizes that are and are not multiples of the block,
    with labels past the layers (observed, no layer) and below -1 (unknown)."""
    rng = np.random.default_rng(0)
    for shape in ((8, 8), (9, 13), (1, 1), (37, 5)):
        labels = rng.integers(-3, 20, size=shape).astype(np.int8)
        x = prior_features(labels)
        h, w = prior_shape(shape)
        want = np.zeros((17, h, w), np.float32)
        for r in range(h):
            for c in range(w):
                block = labels[4 * r:4 * r + 4, 4 * c:4 * c + 4]  # cells past the edge: unknown
                want[0, r, c] = (block >= 0).sum() / 16
                for i in range(16):
                    want[1 + i, r, c] = (block == 1 + i).sum() / 16
        assert np.array_equal(x, want), shape


def test_targets_mark_prior_cells_within_half_a_metre_of_the_goal():
    labels = np.ones((40, 40), np.int8)
    labels[20, 20] = 1 + BED
    t = prior_targets(labels)
    assert t.shape == (15, 10, 10)
    assert t[BED - 1, 5, 5] and not t[BED - 1, 0, 0] and not t[0].any()
    # 0.5 m = 10 cells: the block 8 cells away holds near cells, the one 12 + away does not
    assert t[BED - 1, 5, 7] and not t[BED - 1, 5, 9]


def test_network_maps_any_size_to_its_prior_cells():
    torch.manual_seed(0)
    module = build_goal_prior(GoalPriorConfig(widths=(8, 8, 16)).to_dict()).eval()
    with torch.no_grad():
        out = module(torch.rand(2, 34, 13, 22))
    assert out.shape == (2, 15, 13, 22)
    assert upsample(np.ones((15, 13, 22)), (50, 87)).shape == (15, 50, 87)


@pytest.fixture(scope='module')
def prior_model(tmp_path_factory):
    """The shipped model with a small, fixed goal prior whose bed output follows the unseen share
    (so its answer is known): a model file like the shipped one."""
    cfg, tok, tr, info = load_model()
    context = load_context_decoder(str(DEFAULT_MODEL), cfg)
    torch.manual_seed(0)
    prior_cfg = GoalPriorConfig(widths=(8, 8, 8)).to_dict()
    prior = build_goal_prior(prior_cfg)
    with torch.no_grad():
        for p in prior.parameters():
            p.zero_()
        prior.head.bias.fill_(-4.0)
        prior.head.bias[BED - 1] = 3.0  # bed likely everywhere
    path = tmp_path_factory.mktemp('prior') / 'with_prior.safetensors'
    cfg = {k: v for k, v in cfg.items() if k != 'house_completion'}  # the prior alone: no house completion
    save_model(str(path), {**cfg, 'goal_prior': prior_cfg}, tok, tr, info, context=context, prior=prior)
    return str(path)


def test_model_file_carries_the_prior(prior_model):
    cfg = load_model(prior_model)[0]
    module = load_goal_prior(prior_model, cfg)
    assert module is not None and not module.training
    assert load_goal_prior(prior_model, {k: v for k, v in cfg.items() if k != 'goal_prior'}) is None


def test_prior_probabilities_keep_the_input_geometry(prior_model):
    fm = FastMap(prior_model, threads=1, backend='torch')
    labels = np.full((30, 47), -1, np.int8)
    labels[:10, :10] = 1
    for res in (0.05, 0.1, 0.03):
        p = prior_probabilities(fm.prior, labels, (BED,), res)
        assert p.shape == labels.shape and p.dtype == np.float32
        assert np.allclose(p, 1 / (1 + np.exp(-3.0)), atol=1e-5)
    chair = prior_probabilities(fm.prior, labels, (1,), 0.05)
    assert np.allclose(chair, 1 / (1 + np.exp(4.0)), atol=1e-5)


def test_house_prior_runs_the_network_once_per_map(prior_model, monkeypatch):
    """A map sent again, or the same map with another goal, reuses the kept result; a changed map
    (or resolution) runs the network again and gives what prior_probabilities gives."""
    fm = FastMap(prior_model, threads=1, backend='torch')
    calls = []
    module = fm.prior
    hp = HousePrior(module)
    forward = module.forward
    monkeypatch.setattr(module, 'forward', lambda x: calls.append(1) or forward(x))
    labels = np.full((40, 40), -1, np.int8)
    labels[:10, :10] = 1
    a = hp.probabilities(labels, (BED,), 0.05)
    hp.probabilities(labels.copy(), (1,), 0.05)
    assert len(calls) == 1
    changed = labels.copy()
    changed[20, 20] = 1
    b = hp.probabilities(changed, (BED,), 0.05)
    hp.probabilities(changed, (BED,), 0.1)
    assert len(calls) == 3
    assert np.array_equal(a, prior_probabilities(module, labels, (BED,), 0.05))
    assert np.array_equal(b, prior_probabilities(module, changed, (BED,), 0.05))


def test_completion_takes_the_prior_in_unobserved_cells_only(prior_model):
    fm = FastMap(prior_model, threads=1, backend='torch')
    labels = np.full((120, 120), -1, np.int8)
    labels[40:80, 40:80] = 1
    labels[50:54, 50:54] = 1 + 1  # a seen chair
    info = _info(labels.shape)
    prior = MapCompleter(fm, likelihood='prior', reuse_windows=False).complete_labels(labels, info, (BED,))
    marginal = MapCompleter(fm, likelihood='marginal', reuse_windows=False).complete_labels(labels, info, (BED,))
    seen = labels >= 0
    assert np.array_equal(prior.goal_probability[seen], marginal.goal_probability[seen])
    assert np.allclose(prior.goal_probability[~seen], 1 / (1 + np.exp(-3.0)), atol=1e-5)
    assert not np.allclose(marginal.goal_probability[~seen], prior.goal_probability[~seen])
    assert np.array_equal(prior.labels[seen], labels[seen])


def test_goal_is_drawn_only_where_the_prior_finds_it_likely(prior_model):
    fm = FastMap(prior_model, threads=1, backend='torch')
    labels = np.full((120, 120), -1, np.int8)
    labels[40:80, 40:80] = 1
    info = _info(labels.shape)
    c = MapCompleter(fm, likelihood='prior', reuse_windows=False, threshold=0.5)
    # the bed prior is 0.95 everywhere: the goal may be drawn; the chair prior is 0.018: never
    chair = c.complete_labels(labels, info, (1,))
    assert not (chair.labels[labels < 0] == 1 + 1).any()
    c.likelihood = 'marginal'
    with pytest.raises(ValueError, match='goal_likelihood must be one of'):
        c.likelihood = 'everything'


def test_the_goal_is_drawn_as_object_sized_blobs_where_the_prior_allows():
    """goal_where_likely: in unseen cells a goal blob larger than GOAL_DRAW_MAX_BLOB_M2 is cleared
    (at any resolution: the limit is in m^2), a smaller one kept unless the likelihood there is
    below GOAL_DRAW_MIN_LIKELIHOOD; observed cells and the other layers are left as they are."""
    from fastmap_ros.completion.completer import GOAL_DRAW_MAX_BLOB_M2, GOAL_DRAW_MIN_LIKELIHOOD, goal_where_likely
    observed = np.zeros((100, 100), bool)
    observed[:, :10] = True
    probs = np.zeros((16, 100, 100), np.float32)
    probs[1] = 0.7
    probs[BED][:, :10] = 1.0  # a seen bed
    probs[BED][5:25, 20:40] = 0.9  # 20 x 20 cells
    probs[BED][40:100, 30:100] = 0.9  # 60 x 70 cells
    probs[BED][5:15, 60:70] = 0.9  # 10 x 10 cells where the prior says no
    likelihood = np.full((100, 100), 0.3, np.float32)
    likelihood[5:15, 60:70] = GOAL_DRAW_MIN_LIKELIHOOD / 2
    for res in (0.05, 0.1):
        small, large = 400 * res * res, 4200 * res * res
        assert small <= GOAL_DRAW_MAX_BLOB_M2 < large
        out = goal_where_likely(probs, likelihood, observed, (BED,), res)
        assert (out[BED][5:25, 20:40] == 0.9).all()  # object-sized: kept
        assert not out[BED][40:, 30:].any() and not out[BED][5:15, 60:70].any()
        assert (out[BED][:, :10] == 1.0).all() and np.array_equal(out[1], probs[1])
    # at 0.2 m cells the 20 x 20 blob is 16 m^2: a smear, cleared
    assert not goal_where_likely(probs, likelihood, observed, (BED,), 0.2)[BED][5:25, 20:40].any()


def test_model_without_prior_uses_the_marginal(tmp_path, prior_model):
    bare = FastMap(make_tiny_model(tmp_path / 'tiny.safetensors'), threads=1, backend='torch')
    assert bare.prior is None
    assert MapCompleter(bare, likelihood='prior').likelihood_in_use == 'marginal'
    with_prior = FastMap(prior_model, threads=1, backend='torch')
    assert MapCompleter(with_prior, likelihood='prior').likelihood_in_use == 'prior'


def test_distance_features_fall_off_from_the_nearest_observed_cell_of_each_layer():
    labels = np.full((80, 80), -1, np.int8)
    labels[:8, :8] = 1
    labels[0, 0] = 1 + BED
    x = prior_features(labels, distances=True)
    assert x.shape == (34, 20, 20)
    bed = x[17 + BED]
    assert bed[0, 0] == 1.0 and bed[0, 10] == pytest.approx(np.exp(-2.0 / 3.0), rel=1e-5)
    assert not x[17 + 1].any()  # no chair seen
    assert x[33, 1, 1] == 1.0 and x[33, 19, 19] < x[33, 5, 5] < 1.0  # the observed region

"""The goal prior's U-Net on ONNX Runtime (runtime/prior_onnx.py, backends.select_prior): equal to
torch to float rounding on any map size, cached in the user cache, exported again when the cache
is corrupt, never exported by a serving model, torch where anything fails.

One model file for the module: the shipped model with a small random prior (so exports are quick and
its answer varies from cell to cell), its prior graph exported once into the module's cache."""
import logging
import os

import numpy as np
import pytest
import torch

from fastmap_ros.model.checkpoint import DEFAULT_MODEL, load_context_decoder, load_model, save_model
from fastmap_ros.model.goal_prior import build_goal_prior, GoalPriorConfig
from fastmap_ros.runtime import backends, prior_onnx
from fastmap_ros.runtime.house_prior import category_probabilities
from fastmap_ros.runtime.inference import FastMap
from model_fixtures import make_tiny_model


@pytest.fixture(scope='module')
def prior_model(tmp_path_factory):
    cfg, tok, tr, info = load_model()
    context = load_context_decoder(str(DEFAULT_MODEL), cfg)
    torch.manual_seed(0)
    prior_cfg = GoalPriorConfig(widths=(8, 16, 16)).to_dict()
    prior = build_goal_prior(prior_cfg)
    path = tmp_path_factory.mktemp('prior_onnx') / 'random_prior.safetensors'
    cfg = {k: v for k, v in cfg.items() if k != 'house_completion'}  # the prior alone: no house completion
    save_model(str(path), {**cfg, 'goal_prior': prior_cfg}, tok, tr, info, context=context, prior=prior)
    return str(path)


@pytest.fixture(scope='module')
def exported(prior_model, tmp_path_factory):
    """-> (torch FastMap, the cache folder holding the prior graph, the graph's bytes)."""
    cache = tmp_path_factory.mktemp('prior_cache')
    with pytest.MonkeyPatch.context() as env:
        env.setenv('FASTMAP_CACHE', str(cache))
        fm = FastMap(prior_model, threads=1, backend='torch')
        name, runner = backends.select_prior(fm, 'onnx', 1)
    assert name == 'onnx' and isinstance(runner, prior_onnx.PriorRunner)
    with open(runner.path, 'rb') as f:
        return fm, str(cache), f.read()


def _labels(shape, seed):
    rng = np.random.default_rng(seed)
    labels = rng.integers(0, 17, size=shape).astype(np.int8)
    labels[rng.random(shape) < 0.6] = -1
    return labels


def _seed_cache(exported, monkeypatch):
    """This test's cache with the module's prior graph in it; -> its paths."""
    fm, _, graph = exported
    paths = backends.cache_paths(fm.path, backends.file_sha256(fm.path))
    with open(paths['prior'], 'wb') as f:
        f.write(graph)
    return paths


def test_prior_on_onnx_runtime_equals_torch_on_any_map(exported, monkeypatch):
    fm, cache, _ = exported
    monkeypatch.setenv('FASTMAP_CACHE', cache)
    name, runner = backends.select_prior(fm, 'onnx', 1)
    assert name == 'onnx'
    sha = backends.file_sha256(fm.path)
    assert os.path.basename(runner.path) == f'random_prior.{sha[:16]}.p{prior_onnx.PRIOR_GRAPH_VERSION}.prior.onnx'
    for seed, (shape, res) in enumerate((((224, 224), 0.05), ((97, 301), 0.05), ((3, 5), 0.05), ((150, 90), 0.1))):
        labels = _labels(shape, seed)
        ref = category_probabilities(fm.prior, labels, res)
        got = category_probabilities(fm.prior, labels, res, runner)
        assert got.shape == ref.shape == (15,) + shape
        assert np.abs(got - ref).max() < 1e-5, (shape, np.abs(got - ref).max())
        assert ref.std() > 1e-3  # the random prior's answer varies: the comparison means something


def test_ort_backends_run_the_prior_on_onnx_and_the_torch_ones_on_torch(exported, monkeypatch):
    fm, cache, _ = exported
    monkeypatch.setenv('FASTMAP_CACHE', cache)
    assert fm.prior_backend == 'torch' and fm._prior_runner is None
    for backend in backends.TORCH_BACKENDS:
        assert backends.select_prior(fm, backend, 1) == ('torch', None)
    for backend in backends.ORT_BACKENDS:
        assert backends.select_prior(fm, backend, 1)[0] == 'onnx'
    no_prior = FastMap(str(DEFAULT_MODEL), threads=1, backend='torch')
    no_prior.prior = None
    assert backends.select_prior(no_prior, 'onnx', 1) == ('torch', None)


def test_prior_logits_follow_the_prior_backend(exported, monkeypatch):
    fm, cache, _ = exported
    monkeypatch.setenv('FASTMAP_CACHE', cache)
    x = np.random.default_rng(0).random((1, 34, 20, 31), dtype=np.float32)
    on_torch = fm.prior_logits(x)
    calls = []
    name, runner = backends.select_prior(fm, 'onnx', 1)
    monkeypatch.setattr(fm, '_prior_runner', lambda v: calls.append(v.shape) or runner(v))
    on_ort = fm.prior_logits(x)
    assert calls == [x.shape] and np.abs(on_ort - on_torch).max() < 1e-4


def test_a_corrupt_cached_prior_graph_is_exported_again(exported, monkeypatch, caplog):
    fm, _, _ = exported
    paths = backends.cache_paths(fm.path, backends.file_sha256(fm.path))
    with open(paths['prior'], 'wb') as f:
        f.write(b'not an onnx file')
    calls = []
    real = prior_onnx.export_prior
    monkeypatch.setattr(prior_onnx, 'export_prior', lambda *a, **k: calls.append(1) or real(*a, **k))
    with caplog.at_level(logging.WARNING, logger='fastmap_ros'):
        name, runner = backends.select_prior(fm, 'onnx', 1)
    assert name == 'onnx' and calls == [1] and 'exporting again' in caplog.text
    x = np.zeros((1, 34, 8, 8), np.float32)
    assert runner(x).shape == (1, 15, 8, 8)


def test_a_failed_prior_export_leaves_the_prior_on_torch(exported, monkeypatch, caplog):
    fm, _, _ = exported

    def broken(*args, **kwargs):
        raise RuntimeError('no exporter here')
    monkeypatch.setattr(prior_onnx, 'export_prior', broken)
    with caplog.at_level(logging.WARNING, logger='fastmap_ros'):
        assert backends.select_prior(fm, 'onnx', 1) == ('torch', None)
    assert 'the goal prior on ONNX Runtime failed' in caplog.text and 'no exporter here' in caplog.text


def test_a_serving_model_takes_only_a_cached_prior_graph(exported, monkeypatch, caplog):
    """export=False (the switch after a background preparation): nothing cached -> torch, with a
    warning, and no export; cached -> onnx."""
    fm, _, _ = exported
    monkeypatch.setattr(prior_onnx, 'export_prior', lambda *a, **k: pytest.fail('a serving model exported'))
    with caplog.at_level(logging.WARNING, logger='fastmap_ros'):
        assert backends.select_prior(fm, 'onnx', 1, export=False) == ('torch', None)
    assert 'no cached graph of the goal prior' in caplog.text
    _seed_cache(exported, monkeypatch)
    assert backends.select_prior(fm, 'onnx', 1, export=False)[0] == 'onnx'


def test_an_ort_backend_is_prepared_only_with_its_prior_graph(exported, monkeypatch, tmp_path):
    fm, _, _ = exported
    paths = backends.cache_paths(fm.path, backends.file_sha256(fm.path))
    open(paths['onnx'], 'wb').close()  # is_prepared looks for the files only
    assert backends.has_prior(fm.path) and not backends.is_prepared(fm.path, 'onnx', 1)
    assert backends.is_prepared(fm.path, 'torch-bf16', 1)
    _seed_cache(exported, monkeypatch)
    assert backends.is_prepared(fm.path, 'onnx', 1)
    tiny = make_tiny_model(tmp_path / 'tiny.safetensors')  # no prior: its token graph is enough
    open(backends.cache_paths(tiny, backends.file_sha256(tiny))['onnx'], 'wb').close()
    assert not backends.has_prior(tiny) and backends.is_prepared(tiny, 'onnx', 1)


def test_the_house_completion_runs_on_onnx_runtime_like_the_prior(model):
    """The shipped model's house completion, the same U-Net with 16 outputs, goes through the same
    export: its graph equals torch (logits within 1e-4, probabilities within 1e-5) on a map of any
    size, the ORT backends pick it (part "house"), the torch ones do not; its graph is cached beside
    the prior's."""
    import numpy as np
    from fastmap_ros.model.goal_prior import features_for
    from fastmap_ros.runtime.house_map import layer_probabilities
    from fastmap_ros.worlds.synthetic_maps import explore_sequence, partial_labels
    assert backends.select_prior(model, 'torch', 1, part='house') == ('torch', None)
    name, runner = backends.select_prior(model, 'onnx', 1, part='house')
    assert name == 'onnx'
    _, labels, masks = explore_sequence(5, 200, 264)
    partial = partial_labels(labels, masks[1])
    x = features_for(model.house, partial)[None]
    with torch.no_grad():
        expected = model.house(torch.from_numpy(x)).numpy()
    assert np.abs(runner(x) - expected).max() < 1e-4  # logits up to about 10: float32 rounding
    on_ort = layer_probabilities(model.house, partial, 0.05, logits=runner)
    assert np.abs(on_ort - layer_probabilities(model.house, partial, 0.05)).max() < 1e-5
    sha = backends.file_sha256(model.path)
    paths = backends.cache_paths(model.path, sha)
    assert os.path.isfile(paths['house']) and paths['house'] != paths['prior']

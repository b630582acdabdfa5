"""The context decoder: what it sees, loss on masked cells (and the goal layer), model files with
and without it, FastMap's paste-back through it, and `train --stage context` with resume."""
import json

import numpy as np
import pytest
import torch

from fastmap_ros.runtime.nearest import nearest_fill
from fastmap_ros.training.baselines import nearest_observed_fill
from fastmap_ros.model.checkpoint import load_context_decoder, load_model, read_metadata, save_model
from fastmap_ros.model.context_decoder import ContextDecoder, masked_loss, ResidualDecoder
from fastmap_ros.training.evaluate import token_ceiling
from fastmap_ros.runtime.inference import FastMap
from fastmap_ros.training.train import main as train_main
from fastmap_ros.training.splits import load_splits, PARTS, split_keys
from model_fixtures import TINY, make_tiny_model
from test_train_cli import _write_floors

CONTEXT = {**TINY, 'context_decoder': {'width': 8}}


def _inputs(seed=0, batch=2):
    g = torch.Generator().manual_seed(seed)
    decoded = torch.rand(batch, 16, 64, 64, generator=g)
    layers = (torch.rand(batch, 16, 64, 64, generator=g) > 0.8).float()
    observed = torch.rand(batch, 64, 64, generator=g) > 0.5
    nearest = torch.rand(batch, 16, 64, 64, generator=g)
    return decoded, layers, observed, nearest, torch.rand(batch, 64, 64, generator=g), torch.tensor([3, -1])


def test_untrained_context_decoder_is_nearest_fill_plus_the_goal_layers_patch_decode():
    decoded, layers, observed, nearest, likelihood, goals = _inputs()  # goals: 3 and none
    nearest = (nearest > 0.5).float()
    decoded = (decoded > 0.7).float()
    prob = torch.sigmoid(ContextDecoder(width=8)(decoded, layers, observed, nearest, likelihood, goals))
    assert prob.shape == decoded.shape
    expected = nearest > 0.5
    expected[0, 3] |= decoded[0, 3] > 0.5
    assert torch.equal(prob >= 0.5, expected)


def _trained_like(seed):
    """A context decoder whose last layer also reads the coarse features (as after training)."""
    torch.manual_seed(seed)
    module = ContextDecoder(width=8)
    torch.nn.init.normal_(module.mix.weight, std=0.5)
    return module


def test_output_depends_on_goal_and_observed_cells():
    module = _trained_like(0)
    decoded, layers, observed, nearest, likelihood, _ = _inputs()
    a = module(decoded, layers, observed, nearest, likelihood, torch.tensor([3, 3]))
    b = module(decoded, layers, observed, nearest, likelihood, torch.tensor([5, 3]))
    assert not torch.allclose(a[0], b[0]) and torch.allclose(a[1], b[1])
    other = layers.clone()
    other[0, 2, :8, :8] = 1 - other[0, 2, :8, :8]
    c = module(decoded, other, observed, nearest, likelihood, torch.tensor([3, 3]))
    assert not torch.allclose(a[0], c[0]) and torch.allclose(a[1], c[1])


def test_masked_loss_ignores_observed_cells():
    logits = torch.randn(2, 16, 32, 32)
    target = (torch.rand(2, 16, 32, 32) > 0.7).float()
    masked = torch.zeros(2, 32, 32, dtype=bool)
    masked[:, :16] = True
    changed = logits.clone()
    changed[:, :, 16:] = 50.0  # observed rows: anything goes
    goals = torch.tensor([2, -1])
    assert torch.allclose(masked_loss(logits, target, masked, goals)[0],
                          masked_loss(changed, target, masked, goals)[0])
    # a perfect prediction of the masked cells scores near zero, a wrong one high
    perfect = (target * 2 - 1) * 30
    assert masked_loss(perfect, target, masked, goals)[0] < 0.05 < masked_loss(-perfect, target, masked, goals)[0]


def test_goal_term_scores_the_goal_layer_and_weighs_misses_more():
    target = torch.zeros(2, 16, 8, 8)
    target[0, 4, :4] = 1
    masked = torch.ones(2, 8, 8, dtype=bool)
    logits = (target * 2 - 1) * 30
    wrong_goal = logits.clone()
    wrong_goal[0, 4] = -30  # case 0 misses its goal entirely
    assert masked_loss(logits, target, masked, torch.tensor([4, -1]))[3] < 0.01
    assert masked_loss(wrong_goal, target, masked, torch.tensor([4, -1]))[3] > 0.9
    # without goals there is no goal term
    assert masked_loss(wrong_goal, target, masked, torch.tensor([-1, -1]))[3] == 0
    # as many false alarms as misses cost less than the misses
    alarms = logits.clone()
    alarms[0, 4, 4:] = 30
    assert masked_loss(alarms, target, masked, torch.tensor([4, -1]))[3] < \
        masked_loss(wrong_goal, target, masked, torch.tensor([4, -1]))[3]


def test_nearest_fill_matches_the_baseline():
    rng = np.random.default_rng(0)
    layers = (rng.random((2, 16, 32, 32)) > 0.8).astype(np.float32)
    observed = rng.random((2, 32, 32)) > 0.6
    observed[1] = False  # nothing observed: stays empty
    out = nearest_fill(layers * observed[:, None], observed)
    assert np.array_equal(out[0], nearest_observed_fill(layers[0] * observed[0], observed[0], 1)[0])
    assert not out[1].any()


def test_model_file_round_trip_with_and_without_context_decoder(tmp_path):
    plain = make_tiny_model(tmp_path / 'plain.safetensors')
    cfg = load_model(plain)[0]
    assert load_context_decoder(plain, cfg) is None and FastMap(plain).context is None
    _, tok, tr, _ = load_model(plain)
    module = _trained_like(1)
    path = str(tmp_path / 'context.safetensors')
    save_model(path, CONTEXT, tok, tr, {'variant': 'test'}, context=module)
    assert json.loads(read_metadata(path)['config'])['context_decoder'] == {'width': 8}
    loaded = load_context_decoder(path, load_model(path)[0])
    for a, b in zip(module.state_dict().values(), loaded.state_dict().values()):
        assert torch.equal(a, b)
    with pytest.raises(ValueError, match='context_decoder'):
        save_model(str(tmp_path / 'bad.safetensors'), TINY, tok, tr, context=module)
    offsets = [0.25 * i for i in range(16)]
    fitted = {**CONTEXT, 'context_decoder': {'width': 8, 'offsets': offsets, 'goal_offsets': offsets[::-1]}}
    save_model(path, fitted, tok, tr, context=module)
    loaded = load_context_decoder(path, load_model(path)[0])
    assert loaded.offsets.tolist() == offsets and loaded.goal_offsets.tolist() == offsets[::-1]
    # an older file holds one goal offset for all layers
    save_model(path, {**CONTEXT, 'context_decoder': {'width': 8, 'goal_bias': 4.0}}, tok, tr, context=module)
    loaded = load_context_decoder(path, load_model(path)[0])
    assert loaded.goal_offsets.tolist() == [4.0] * 16 and loaded.offsets.tolist() == [0.0] * 16


def test_fastmap_with_context_decoder_keeps_observed_cells(tmp_path):
    plain = make_tiny_model(tmp_path / 'plain.safetensors')
    _, tok, tr, _ = load_model(plain)
    module = _trained_like(2)
    path = str(tmp_path / 'context.safetensors')
    save_model(path, CONTEXT, tok, tr, context=module)
    rng = np.random.default_rng(0)
    layers = (rng.random((2, 16, 224, 224)) > 0.9).astype(np.float32)
    observed = np.zeros((2, 224, 224), bool)
    observed[:, :112] = True
    layers *= observed[:, None]
    with_context, without = FastMap(path), FastMap(path, use_context=False)
    assert with_context.context_active and not without.context_active
    assert with_context.num_params > without.num_params
    for conditional in (True, False):
        probs, gl = with_context.complete_windows(layers, observed, [3, 5], conditional=conditional)
        assert probs.shape == (2, 16, 224, 224) and gl.shape == (2, 224, 224)
        assert np.array_equal(probs[:, :, observed[0]], layers[:, :, observed[0]])
        assert 0 <= probs.min() and probs.max() <= 1
    plain_probs, plain_gl = without.complete_windows(layers, observed, [3, 5])
    probs, gl = with_context.complete_windows(layers, observed, [3, 5])
    assert not np.allclose(probs, plain_probs)
    assert np.array_equal(gl, plain_gl)  # the goal likelihood stays the transformer's
    with_context.use_context = False  # switched off at run time: the patch decoder's output
    assert np.array_equal(with_context.complete_windows(layers, observed, [3, 5])[0], plain_probs)

    # context_logits are the logits complete_windows turns into probabilities before paste-back
    logits, _ = with_context.context_logits(torch.from_numpy(layers), torch.from_numpy(observed),
                                            torch.tensor([3, 5]))
    masked = ~observed[0]
    assert np.allclose(torch.sigmoid(logits).numpy()[:, :, masked], probs[:, :, masked], atol=1e-6)


def test_token_ceiling_through_the_context_decoder_keeps_observed_cells(tmp_path):
    plain = make_tiny_model(tmp_path / 'plain.safetensors')
    _, tok, tr, _ = load_model(plain)
    path = str(tmp_path / 'context.safetensors')
    save_model(path, CONTEXT, tok, tr, context=_trained_like(3))
    fm = FastMap(path)
    rng = np.random.default_rng(1)
    truth = (rng.random((16, 224, 224)) > 0.9).astype(np.float32)
    observed = np.zeros((224, 224), bool)
    observed[:, 96:] = True
    layers = truth * observed
    patch_probs, _ = token_ceiling(fm)(layers, observed, 4, truth)
    probs, gl = token_ceiling(fm, context=True)(layers, observed, 4, truth)
    assert np.array_equal(probs[:, observed], truth[:, observed])
    assert np.array_equal(gl, probs[4])
    assert not np.allclose(probs[:, ~observed], patch_probs[:, ~observed])


def test_train_context_stage_writes_snapshots_and_resumes(tmp_path):
    _write_floors(tmp_path)
    common = ['--maps', str(tmp_path / 'maps.npz'), '--threads', '1']
    start = make_tiny_model(tmp_path / 'start.safetensors')
    (tmp_path / 'ctx.yaml').write_text(
        'name: tiny-test\ntokenizer: {num_bits: 9, enc_width: 16, dec_width: 16}\n'
        'transformer: {dim: 32, depth: 1, heads: 2}\ncontext_decoder: {width: 8}\n'
        'train:\n  val_floors: [house_3]\n  context: {steps: 4, batch: 2, lr: 0.001, checkpoint_every: 2,\n'
        '    val_cases: 2, p_object_mask: 0.75, p_unconditional: 0.15}\n')
    args = ['--config', str(tmp_path / 'ctx.yaml'), '--run-dir', str(tmp_path / 'run'),
            '--stage', 'context', '--init', start] + common
    train_main(args)
    log = [json.loads(line) for line in open(tmp_path / 'run' / 'train_log.jsonl')]
    assert [r['step'] for r in log] == [2, 4] and 'mIoU_masked' in log[0]['val']
    out = str(tmp_path / 'run' / 'fastmap_context.safetensors')
    _, tok0, tr0, _ = load_model(start)
    cfg, tok1, tr1, info = load_model(out)
    assert info['context_from'] == 'start.safetensors'
    # tokenizer and transformer are frozen: the model file's own
    for a, b in zip(list(tok0.state_dict().values()) + list(tr0.state_dict().values()),
                    list(tok1.state_dict().values()) + list(tr1.state_dict().values())):
        assert torch.equal(a, b)
    trained = load_context_decoder(out, cfg)
    snap = load_context_decoder(str(tmp_path / 'run' / 'fastmap_context_step2.safetensors'), cfg)
    assert not torch.equal(snap.head.weight, trained.head.weight)
    train_main(args)  # resumes at step 4: nothing more is trained or logged
    assert len(open(tmp_path / 'run' / 'train_log.jsonl').readlines()) == 2
    with pytest.raises(SystemExit, match='--init'):
        train_main(['--config', str(tmp_path / 'ctx.yaml'), '--run-dir', str(tmp_path / 'x'),
                    '--stage', 'context'] + common)
    # fine-tuning: from the trained file's decoder
    tuning = 'lr: 0.000001, from_init: true'
    (tmp_path / 'ft.yaml').write_text((tmp_path / 'ctx.yaml').read_text().replace('lr: 0.001', tuning))
    ft = ['--config', str(tmp_path / 'ft.yaml'), '--stage', 'context'] + common
    train_main(ft + ['--run-dir', str(tmp_path / 'ft'), '--init', out])
    tuned = load_context_decoder(str(tmp_path / 'ft' / 'fastmap_context.safetensors'), cfg)
    assert torch.allclose(tuned.head.weight, trained.head.weight, atol=1e-4)  # 4 steps at lr 1e-6
    with pytest.raises(SystemExit, match='no context decoder'):
        train_main(ft + ['--run-dir', str(tmp_path / 'ft2'), '--init', start])


def test_offsets_move_their_layer_and_goal_offsets_the_goal_layer_of_cases_with_a_goal():
    module = _trained_like(3)
    inputs = _inputs()  # goals 3 and none
    base = module(*inputs)
    module.offsets[3] = 0.5
    module.offsets[5] = -2.0
    module.goal_offsets[3] = 1.5
    module.goal_offsets[5] = 4.0  # no case has goal 5: never applied
    diff = module(*inputs) - base
    expect = torch.zeros_like(diff)
    expect[:, 5] = -2.0
    expect[0, 3] = 1.5  # case 0's goal layer: the goal offset instead of the layer's offset
    expect[1, 3] = 0.5
    assert torch.allclose(diff, expect, atol=1e-5)


def test_offsets_need_one_value_per_layer():
    with pytest.raises(ValueError, match='16 values'):
        ContextDecoder(width=8, offsets=[0.0] * 15)


# ---------------------------------------------------------------- the residual decoder (kind: residual)

RESIDUAL = {**TINY, 'context_decoder': {'kind': 'residual', 'width': 8, 'deep': 8, 'blocks': 1}}


def _residual(seed=0, **kw):
    torch.manual_seed(seed)
    return ResidualDecoder(width=8, deep=8, blocks=1, **kw)


def _trained_residual(seed=0, **kw):
    module = _residual(seed, **kw)
    torch.nn.init.normal_(module.head.weight, std=0.5)  # as after training: delta is not zero
    return module


def test_untrained_residual_decoder_is_nearest_fill_plus_the_goal_layers_patch_decode():
    decoded, layers, observed, nearest, likelihood, goals = _inputs()  # goals: 3 and none
    nearest = (nearest > 0.5).float()
    decoded = (decoded > 0.7).float()
    dist = torch.rand(2, 64, 64) * 30
    logits = _residual()(decoded, layers, observed, nearest, likelihood, goals, dist)
    expected = nearest > 0.5
    expected[0, 3] |= decoded[0, 3] > 0.5
    assert logits.shape == decoded.shape and torch.equal(logits >= 0, expected)


def test_residual_decoder_reads_distance_goal_and_nearest_fill():
    module = _trained_residual(1)
    decoded, layers, observed, nearest, likelihood, goals = _inputs()
    dist = torch.rand(2, 64, 64) * 30
    a = module(decoded, layers, observed, nearest, likelihood, goals, dist)
    assert not torch.allclose(a, module(decoded, layers, observed, nearest, likelihood, goals, dist * 0))
    b = module(decoded, layers, observed, nearest, likelihood, torch.tensor([5, -1]), dist)
    assert not torch.allclose(a[0], b[0]) and torch.allclose(a[1], b[1])
    other = nearest.clone()
    other[0, 2, :8, :8] = 1 - other[0, 2, :8, :8]
    c = module(decoded, layers, observed, other, likelihood, goals, dist)
    assert not torch.allclose(a[0], c[0]) and torch.allclose(a[1], c[1])


def test_residual_offsets_and_nearest_layers():
    decoded, layers, observed, nearest, likelihood, goals = _inputs()  # goals 3 and none
    dist = torch.rand(2, 64, 64) * 30
    module = _trained_residual(2)
    base = module(decoded, layers, observed, nearest, likelihood, goals, dist)
    module.offsets[5] = -2.0
    module.offsets[3] = 0.5
    module.goal_offsets[3] = 1.5
    diff = module(decoded, layers, observed, nearest, likelihood, goals, dist) - base
    expect = torch.zeros_like(diff)
    expect[:, 5] = -2.0
    expect[0, 3], expect[1, 3] = 1.5, 0.5
    assert torch.allclose(diff, expect, atol=1e-5)
    module.nearest_layers[3] = True  # plain nearest fill on layer 3, except where 3 is the goal
    out = module(decoded, layers, observed, nearest, likelihood, goals, dist)
    assert torch.allclose(out[1, 3], 3.0 * (2 * nearest[1, 3] - 1))
    assert torch.allclose(out[0, 3], base[0, 3] + 1.5, atol=1e-5)
    with pytest.raises(ValueError, match='16 values'):
        ResidualDecoder(width=8, nearest_layers=[1.0] * 3)


def test_residual_decoder_model_file_and_fastmap(tmp_path):
    plain = make_tiny_model(tmp_path / 'plain.safetensors')
    _, tok, tr, _ = load_model(plain)
    module = _trained_residual(3)
    path = str(tmp_path / 'residual.safetensors')
    fitted = {**RESIDUAL, 'context_decoder': {**RESIDUAL['context_decoder'], 'offsets': [0.5] * 16,
                                              'nearest_layers': [0.0] * 15 + [1.0], 'goal_output': 'decoder'}}
    save_model(path, fitted, tok, tr, context=module)
    loaded = load_context_decoder(path, load_model(path)[0])
    assert isinstance(loaded, ResidualDecoder) and loaded.goal_output == 'decoder'
    assert loaded.offsets.tolist() == [0.5] * 16 and loaded.nearest_layers.tolist() == [False] * 15 + [True]
    for a, b in zip(module.state_dict().values(), loaded.state_dict().values()):
        assert torch.equal(a, b)
    rng = np.random.default_rng(0)
    layers = (rng.random((2, 16, 224, 224)) > 0.9).astype(np.float32)
    observed = np.zeros((2, 224, 224), bool)
    observed[:, :112] = True
    layers *= observed[:, None]
    fm = FastMap(path)
    probs, gl = fm.complete_windows(layers, observed, [3, 5])
    assert np.array_equal(probs[:, :, observed[0]], layers[:, :, observed[0]])
    masked = ~observed[0]
    # goal_output 'decoder': the goal likelihood is the decoder's goal layer on masked cells
    assert np.allclose(gl[0][masked], probs[0, 3][masked]) and np.allclose(gl[1][masked], probs[1, 5][masked])
    fm.context.goal_output = 'transformer'
    assert np.array_equal(fm.complete_windows(layers, observed, [3, 5])[1],
                          FastMap(path, use_context=False).complete_windows(layers, observed, [3, 5])[1])
    probs_t, _ = token_ceiling(fm, context=True)(layers[0], observed[0], 4, layers[0])
    assert np.array_equal(probs_t[:, observed[0]], layers[0][:, observed[0]])


def test_nearest_fill_distance():
    observed = np.zeros((1, 16, 16), bool)
    observed[0, :, :4] = True
    layers = np.zeros((1, 16, 16, 16), np.float32)
    _, dist = nearest_fill(layers, observed, return_distance=True)
    assert dist[0, 0, 3] == 0 and dist[0, 0, 4] == 1 and dist[0, 5, 15] == 12


def test_splits_are_disjoint_and_deterministic(tmp_path):
    np.savez(tmp_path / 'p.npz', **{f'h_{i:03d}': np.zeros((16, 8, 8), bool) for i in range(30)})
    np.savez(tmp_path / 'g.npz', **{f'f_{i}': np.zeros((16, 8, 8), bool) for i in range(6)})
    splits = {'procthor': {'maps': str(tmp_path / 'p.npz'), 'seed': 3, 'val': 4, 'test': 5},
              'gibson': {'maps': str(tmp_path / 'g.npz'), 'val': ['f_1'], 'test': ['f_2', 'f_4'],
                         'guidance_val': ['f_3']}}
    parts = {p: split_keys('procthor', p, splits) for p in ('train', 'val', 'test')}
    assert [len(parts[p]) for p in ('train', 'val', 'test')] == [21, 4, 5]
    assert len(set().union(*parts.values())) == 30
    assert parts == {p: split_keys('procthor', p, splits) for p in ('train', 'val', 'test')}
    # no guidance floors in ProcTHOR: the prior trains on all of train
    assert split_keys('procthor', 'guidance_val', splits) == []
    assert split_keys('procthor', 'prior_train', splits) == parts['train']
    assert split_keys('gibson', 'train', splits) == ['f_0', 'f_3', 'f_5']
    assert split_keys('gibson', 'test', splits) == ['f_2', 'f_4']
    # a guidance floor is in the decoder's train part and out of the prior's
    assert split_keys('gibson', 'guidance_val', splits) == ['f_3']
    assert split_keys('gibson', 'prior_train', splits) == ['f_0', 'f_5']
    assert set(PARTS) == {'train', 'val', 'test', 'guidance_val', 'prior_train'}
    # the shipped split: Forkland_0 tunes, Merom_0 and Onaga_0 report, Stockman_0 tunes the guidance
    shipped = load_splits()
    assert shipped['gibson']['val'] == ['Forkland_0'] and shipped['gibson']['test'] == ['Merom_0', 'Onaga_0']
    assert shipped['gibson']['guidance_val'] == ['Stockman_0']


def test_train_residual_stage_writes_snapshots_and_resumes(tmp_path):
    _write_floors(tmp_path)
    names = [f'house_{i}' for i in range(4)]
    np.savez(tmp_path / 'pro.npz', **{f'p_{i}': np.load(tmp_path / 'maps.npz')[names[i % 4]] for i in range(6)})
    (tmp_path / 'splits.yaml').write_text(
        f'gibson: {{maps: {tmp_path / "maps.npz"}, val: [house_3], test: [house_2]}}\n'
        f'procthor: {{maps: {tmp_path / "pro.npz"}, seed: 0, val: 2, test: 2}}\n')
    start = make_tiny_model(tmp_path / 'start.safetensors')
    (tmp_path / 'res.yaml').write_text(
        'name: tiny-test\ntokenizer: {num_bits: 9, enc_width: 16, dec_width: 16}\n'
        'transformer: {dim: 32, depth: 1, heads: 2}\n'
        'context_decoder: {kind: residual, width: 8, deep: 8, blocks: 1}\n'
        'train:\n  context: {steps: 4, batch: 2, lr: 0.001, checkpoint_every: 2, val_cases: 2,\n'
        '    p_object_mask: 0.75, p_unconditional: 0.15, pool: {gibson: 6, procthor: 4},\n'
        f'    procthor_share: 0.5, splits: {tmp_path / "splits.yaml"}}}\n')
    args = ['--config', str(tmp_path / 'res.yaml'), '--run-dir', str(tmp_path / 'run'), '--stage', 'context',
            '--init', start, '--maps', str(tmp_path / 'maps.npz'), '--threads', '1']
    train_main(args)
    log = [json.loads(line) for line in open(tmp_path / 'run' / 'train_log.jsonl')]
    assert [r['step'] for r in log] == [2, 4] and 'mIoU_masked' in log[0]['val_procthor']
    cfg = load_model(str(tmp_path / 'run' / 'fastmap_context.safetensors'))[0]
    trained = load_context_decoder(str(tmp_path / 'run' / 'fastmap_context.safetensors'), cfg)
    assert isinstance(trained, ResidualDecoder)
    assert (tmp_path / 'run' / 'fastmap_context_step2.safetensors').exists()
    train_main(args)  # resumes at step 4: nothing more is trained or logged
    assert len(open(tmp_path / 'run' / 'train_log.jsonl').readlines()) == 2


def test_residual_goal_source_likelihood_thresholds_the_goal_likelihood():
    decoded, layers, observed, nearest, likelihood, goals = _inputs()  # goals 3 and none
    dist = torch.rand(2, 64, 64) * 30
    module = _trained_residual(4, goal_source='likelihood')
    module.goal_offsets[3] = 1.0
    out = module(decoded, layers, observed, nearest, likelihood, goals, dist)
    like = likelihood[0].clamp(1e-4, 1 - 1e-4)
    assert torch.allclose(out[0, 3], torch.log(like / (1 - like)) + 1.0, atol=1e-4)
    module.goal_source = 'decoder'
    other = module(decoded, layers, observed, nearest, likelihood, goals, dist)
    assert torch.allclose(out[1], other[1]) and torch.allclose(out[0, :3], other[0, :3])

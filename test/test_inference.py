import numpy as np
import pytest
import torch

from fastmap_ros.model.checkpoint import DEFAULT_MODEL, ModelFileError, load_model, read_metadata
from fastmap_ros.runtime.inference import FastMap, merge_goals
from model_fixtures import TINY, make_tiny_model


@pytest.fixture(scope='module')
def tiny(tmp_path_factory):
    return FastMap(make_tiny_model(tmp_path_factory.mktemp('m') / 'tiny.safetensors'), threads=1)


def _inputs(n=2, seed=0):
    rng = np.random.default_rng(seed)
    layers = (rng.random((n, 16, 224, 224)) > 0.9).astype(np.float32)
    observed = np.ones((n, 224, 224), bool)
    observed[:, 64:160, 32:128] = False  # whole patches
    observed[:, 5, 200:210] = False       # a few cells inside an observed patch
    layers *= observed[:, None]
    return layers, observed


def test_output_shapes_and_ranges(tiny):
    layers, observed = _inputs()
    probs, gl = tiny.complete_windows(layers, observed, [3, 5])
    assert probs.shape == (2, 16, 224, 224) and gl.shape == (2, 224, 224)
    assert probs.dtype == np.float32 and gl.dtype == np.float32
    assert probs.min() >= 0 and probs.max() <= 1 and gl.min() >= 0 and gl.max() <= 1


def test_paste_back_keeps_observed_cells(tiny):
    layers, observed = _inputs()
    probs, gl = tiny.complete_windows(layers, observed, [3, 5])
    assert np.array_equal(probs[:, :, observed[0]], layers[:, :, observed[0]])
    assert np.array_equal(gl[0][observed[0]], layers[0, 3][observed[0]])


def test_masked_patches_get_the_mask_token(tiny):
    layers, observed = _inputs(1)
    tokens, masked = tiny.tokens_in(torch.from_numpy(layers), torch.from_numpy(observed))
    grid = masked.view(14, 14)
    assert grid[4:10, 2:8].all() and grid.sum() == 36  # the partly observed patch stays encoded
    assert (tokens[masked] == tiny.mask_index).all() and (tokens[~masked] < tiny.mask_index).all()


def test_unconditional_mode_ignores_goal_token(tiny):
    layers, observed = _inputs(1)
    a, _ = tiny.complete_windows(layers, observed, [3], conditional=False)
    b, _ = tiny.complete_windows(layers, observed, [9], conditional=False)
    assert np.array_equal(a, b)
    tokens, _ = tiny.tokens_in(torch.from_numpy(layers), torch.from_numpy(observed))
    uncond = tiny.token_probs(tokens, torch.tensor([9]), conditional=False)
    cond = tiny.token_probs(tokens, torch.tensor([9]), conditional=True)
    assert torch.equal(uncond, tiny.token_probs(tokens, torch.tensor([3]), conditional=False))
    assert not torch.allclose(uncond, cond)


def test_goal_minus_one_equals_omitting_the_token(tiny):
    tokens = torch.randint(0, 513, (2, 196))
    with torch.no_grad():
        mixed = tiny.transformer(tokens, torch.tensor([-1, 4]))
        none = tiny.transformer(tokens[:1], None)
        goal = tiny.transformer(tokens[1:], torch.tensor([4]))
    assert torch.allclose(mixed[0], none[0], atol=1e-5)
    assert torch.allclose(mixed[1], goal[0], atol=1e-5)


def test_merge_goals_per_cell_argmax():
    probs = np.zeros((2, 16, 2, 2), np.float32)
    probs[0, 1] = 0.9
    probs[1, 2] = 0.8
    gl = np.array([[[0.9, 0.1], [0.5, 0.0]], [[0.2, 0.7], [0.4, 0.3]]], np.float32)
    p, g = merge_goals(probs, gl)
    assert np.allclose(g, [[0.9, 0.7], [0.5, 0.3]])
    assert p[1, 0, 0] == 0.9 and p[2, 0, 1] == 0.8 and p[1, 1, 1] == 0 and p[2, 1, 1] == 0.8


def test_safetensors_round_trip(tmp_path):
    path = make_tiny_model(tmp_path / 'a.safetensors', seed=3)
    cfg, tok, tr, info = load_model(path)
    assert cfg['transformer'] == TINY['transformer'] and info == {'variant': 'test'}
    torch.manual_seed(3)
    from fastmap_ros.model.checkpoint import build_tokenizer
    fresh = build_tokenizer(TINY)
    for k, v in fresh.state_dict().items():
        assert torch.equal(v, tok.state_dict()[k])


def test_bad_model_files(tmp_path):
    with pytest.raises(ModelFileError, match='does not exist'):
        load_model(str(tmp_path / 'missing.safetensors'))
    good = make_tiny_model(tmp_path / 'good.safetensors')
    truncated = tmp_path / 'truncated.safetensors'
    truncated.write_bytes(open(good, 'rb').read()[:1000])
    with pytest.raises(ModelFileError, match='not a readable safetensors'):
        load_model(str(truncated))
    # a file whose tensors do not match its config
    from safetensors.torch import load_file, save_file
    tensors = load_file(good)
    meta = read_metadata(good)
    tensors['transformer.head.weight'] = torch.zeros(3, 3)
    bad = tmp_path / 'mismatch.safetensors'
    save_file(tensors, str(bad), metadata=meta)
    with pytest.raises(ModelFileError, match='does not match'):
        load_model(str(bad))


def test_shipped_default_model_loads():
    cfg, tok, tr, info = load_model(DEFAULT_MODEL)
    assert tok.num_bits == 9 and tr.vocab == 512


@pytest.mark.parametrize('mode', ['expected', 'argmax'])
def test_decode_modes(tiny, mode):
    from fastmap_ros.model.tokenizer import patches_to_map
    layers, observed = _inputs(1, seed=4)
    tiny.decode = mode
    try:
        out, gl = tiny.complete_windows(layers, observed, [3])
    finally:
        tiny.decode = 'argmax'
    x, obs = torch.from_numpy(layers), torch.from_numpy(observed)
    tokens, masked = tiny.tokens_in(x, obs)
    probs = tiny.token_probs(tokens, torch.tensor([3]))
    own = torch.nn.functional.one_hot(tokens.clamp_max(511), 512).float()
    p = torch.where(masked.unsqueeze(-1), probs, own)
    expected = torch.where(obs.unsqueeze(1), x, patches_to_map((p @ tiny.table).view(1, 14, 14, 16, 16, 16)))
    hard = torch.nn.functional.one_hot(p.argmax(-1), 512).float()
    argmax = torch.where(obs.unsqueeze(1), x, patches_to_map((hard @ tiny.table).view(1, 14, 14, 16, 16, 16)))
    ref = expected if mode == 'expected' else argmax
    assert np.allclose(out, ref.numpy(), atol=1e-6)
    assert not np.allclose(expected.numpy(), argmax.numpy(), atol=1e-3)  # the two modes differ
    # the goal likelihood is the expectation in both modes
    assert np.allclose(gl[0][~observed[0]], expected[0, 3].numpy()[~observed[0]], atol=1e-6)

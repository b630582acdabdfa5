"""The residual decoder's fused inference path (runtime/fused_residual.py) gives the reference
path's numbers (ResidualDecoder.forward on the full patch decode, then sigmoid and paste-back), for
every goal source, plain-nearest layers, mixed goals, unconditional calls and odd windows; and the
bfloat16 token step (backend torch-bf16) agrees with float32 to bfloat16's precision and keeps a
window's result independent of its batch."""
import numpy as np
import pytest
import torch

from fastmap_ros.model.checkpoint import load_model, save_model
from fastmap_ros.model.context_decoder import ResidualDecoder
from fastmap_ros.runtime import backends
from fastmap_ros.runtime.inference import FastMap
from fastmap_ros.runtime.nearest import nearest_fill
from model_fixtures import make_tiny_model, TINY

RESIDUAL = {**TINY, 'context_decoder': {'kind': 'residual', 'width': 8, 'deep': 8, 'blocks': 1}}


@pytest.fixture(scope='module')
def model_path(tmp_path_factory):
    folder = tmp_path_factory.mktemp('fused')
    plain = make_tiny_model(folder / 'plain.safetensors')
    _, tok, tr, _ = load_model(plain)
    torch.manual_seed(4)
    decoder = ResidualDecoder(width=8, deep=8, blocks=1)
    for p in decoder.parameters():  # as after training: every weight, the correction included, nonzero
        torch.nn.init.normal_(p, std=0.3)
    path = str(folder / 'residual.safetensors')
    save_model(path, RESIDUAL, tok, tr, context=decoder)
    return path


def _windows(n=4, seed=0):
    rng = np.random.default_rng(seed)
    layers = (rng.random((n, 16, 224, 224)) > 0.85).astype(np.float32)
    observed = rng.random((n, 224, 224)) < 0.4
    observed[0] = False  # nothing observed
    observed[1, :, :100] = True  # a half-explored window
    if n > 3:
        observed[3] = True  # everything observed
    return layers * observed[:, None], observed


def _both(fm, layers, observed, goals, conditional=True):
    fm.fused = False
    ref = fm.complete_windows(layers, observed, goals, conditional)
    fm.fused = True
    return ref, fm.complete_windows(layers, observed, goals, conditional)


@pytest.mark.parametrize('source', ResidualDecoder.GOAL_SOURCES)
@pytest.mark.parametrize('output', ResidualDecoder.GOAL_OUTPUTS)
def test_fused_path_equals_the_reference(model_path, source, output):
    fm = FastMap(model_path, threads=1)
    assert fm._fused is not None
    fm.context.goal_source, fm.context.goal_output = source, output
    fm.context.nearest_layers[[3, 8]] = True  # a goal layer among them
    fm.context.offsets[5], fm.context.goal_offsets[3] = -1.0, 2.0
    layers, observed = _windows()
    for goals, conditional in (([3, -1, 5, 8], True), ([-1] * 4, True), ([3, 4, 5, 6], False)):
        (p_ref, g_ref), (p, g) = _both(fm, layers, observed, goals, conditional)
        # float32 sums in another order: equal to rounding (the weights here are large, std 0.3)
        assert np.abs(p - p_ref).max() < 2e-4 and np.abs(g - g_ref).max() < 2e-4
        assert np.array_equal(p[:, :, observed[1]][1], layers[1][:, observed[1]])  # observed cells kept
    assert not np.allclose(p_ref[1], nearest_fill(layers, observed)[1])  # the correction is not zero


def test_patch_decoder_and_expected_decoding_take_the_reference_path(model_path):
    fm = FastMap(model_path, threads=1, decode='expected')
    layers, observed = _windows(2)
    assert fm.fused_decode(torch.from_numpy(layers), torch.from_numpy(observed), torch.tensor([3, -1])) is None
    fm = FastMap(model_path, threads=1, use_context=False)
    assert fm.fused_decode(torch.from_numpy(layers), torch.from_numpy(observed), torch.tensor([3, -1])) is None


def test_nearest_fill_into_a_buffer_equals_its_own_arrays():
    layers, observed = _windows(3)
    near, dist = nearest_fill(layers, observed, return_distance=True)
    buf = np.full((3, 18, 224, 224), 7.0, np.float32)
    nearest_fill(layers, observed, return_distance=True, out=buf[:, :16], dist_out=buf[:, 17])
    assert np.array_equal(buf[:, :16], near) and np.array_equal(buf[:, 17], dist)
    assert (buf[:, 16] == 7.0).all()  # nothing else written
    with pytest.raises(ValueError, match='contiguous'):
        nearest_fill(layers, observed, out=np.zeros((3, 224, 224, 16), np.float32).transpose(0, 3, 1, 2))


# torch-bf16 against torch fp32 on the shipped model: 0.986 where bfloat16 is emulated (AVX2 only);
# bfloat16 keeps 8 bits of mantissa, so near-ties flip; a wrong conversion is far below this
BF16_MIN_AGREEMENT = 0.95


def test_bf16_token_step_agrees_and_is_batch_invariant(model_path):
    fm = FastMap(threads=1, backend='torch-bf16')  # the shipped model: its logits separate
    assert fm.backend == 'torch-bf16' and isinstance(fm._runner, backends.Bf16Runner)
    layers, observed, goals = backends.gate_inputs()
    ref = backends.TorchRunner(fm)(layers, observed, goals, True, fm.min_observed)
    tokens, masked, probs = fm._runner(layers, observed, goals, True, fm.min_observed)
    # the encoder stays float32: the same torch code on the same batch
    assert torch.equal(tokens, ref[0]) and torch.equal(masked, ref[1])
    assert backends.agreement(ref[2], probs, masked) >= BF16_MIN_AGREEMENT
    assert (probs - ref[2]).abs().max() < 0.05  # bfloat16 rounding, not another distribution
    # one window per transformer call: window 2's result is the transformer on window 2 alone
    with torch.no_grad():
        alone = fm._runner.transformer(tokens[2:3], torch.as_tensor(goals[2:3]))
    assert torch.equal(torch.softmax(alone.float(), -1)[0], probs[2])
    # a model's complete_windows on it: observed cells kept; a window alone as in a batch (to float
    # rounding: the encoder's and decoder's convolutions are float32 kernels chosen by batch size)
    fm = FastMap(model_path, threads=1, backend='torch-bf16')
    p, _ = fm.complete_windows(layers[:3], observed[:3], goals[:3])
    assert np.array_equal(p[0][:, observed[0]], layers[0][:, observed[0]])
    alone = fm.complete_windows(layers[1:2], observed[1:2], goals[1:2])[0][0]
    assert np.mean(np.abs(alone - p[1]) < 2e-4) >= 0.999


def test_auto_considers_bf16(model_path, monkeypatch, tmp_path):
    seen = {}

    def fake_measure(runners, **kw):
        seen.update(runners)
        return {k: {'agreement': 1.0, 'ms': 2.0 if k == 'torch-bf16' else 5.0} for k in runners}

    monkeypatch.setattr(backends, 'measure', fake_measure)
    monkeypatch.setattr(backends, 'load_runner', lambda *a, **k: (_ for _ in ()).throw(RuntimeError('no ORT here')))
    path = tmp_path / 'copy.safetensors'
    path.write_bytes(open(model_path, 'rb').read())
    fm = FastMap(str(path), threads=1, backend='auto')
    assert 'torch-bf16' in seen and fm.backend == 'torch-bf16'

"""The VQ-VAE tokenizer of the FastMap-VQVAE comparison: shapes, the table, code restarts, training."""
import logging

import numpy as np
import pytest
import torch

from fastmap_ros.model.checkpoint import build_tokenizer, load_model
from fastmap_ros.runtime.inference import FastMap
from fastmap_ros.training.train import main as train_main
from fastmap_ros.model.vq_tokenizer import VectorQuantizer, VQVAE
from test_train_cli import _write_floors


def test_encode_picks_the_nearest_code_and_the_table_is_the_decoder():
    torch.manual_seed(0)
    vq = VQVAE(num_bits=4, code_dim=3, enc_width=8, dec_width=8).eval()
    maps = (torch.rand(2, 16, 32, 48) > 0.8).float()
    tokens = vq.encode(maps)
    assert tokens.shape == (2, 6) and tokens.dtype == torch.int64 and tokens.max() < vq.vocab_size == 16
    z = vq.features(maps)
    dist = torch.cdist(z, vq.quantizer.codebook.weight)
    assert torch.equal(tokens.flatten(), dist.argmin(1))
    table = vq.patch_table()
    assert table.shape == (16, 16, 16, 16)
    # the reconstruction is the table row of each patch's token
    recon = torch.sigmoid(vq(maps))
    first = recon[0, :, :16, :16]
    assert torch.allclose(first, table[tokens[0, 0]], atol=1e-6)


def test_quantizer_gradient_passes_straight_through_and_unused_codes_restart():
    q = VectorQuantizer(8, 2)
    z = torch.randn(32, 2, requires_grad=True)
    out, loss, index = q(z)
    out.sum().backward()
    assert torch.allclose(z.grad, torch.ones_like(z))
    assert loss > 0 and index.shape == (32,)
    used = set(index.tolist())
    restarted = q.restart_unused(z.detach())
    assert restarted == 8 - len(used)
    rows = [c for c in range(8) if c not in used]
    # each restarted code is now one of the batch's vectors
    assert all(any(torch.equal(q.codebook.weight[c], v) for v in z.detach()) for c in rows)
    assert q.usage.sum() == 0


def test_config_kind_selects_the_tokenizer():
    cfg = {'tokenizer': {'kind': 'vq', 'num_bits': 9, 'code_dim': 16, 'enc_width': 16, 'dec_width': 16}}
    assert isinstance(build_tokenizer(cfg), VQVAE)
    cfg['tokenizer']['kind'] = 'other'
    with pytest.raises(ValueError, match='bitvae or vq'):
        build_tokenizer(cfg)


def test_train_vq_model_file_completes_maps(tmp_path, caplog):
    _write_floors(tmp_path)
    (tmp_path / 'vq.yaml').write_text('base: tiny.yaml\ntokenizer: {kind: vq, code_dim: 8}\n'
                                      'train:\n  tokenizer: {restart_every: 2}\n')
    train_main(['--config', str(tmp_path / 'vq.yaml'), '--maps', str(tmp_path / 'maps.npz'),
                '--run-dir', str(tmp_path / 'run'), '--threads', '1'])
    path = str(tmp_path / 'run' / 'fastmap_objmask.safetensors')
    cfg, tok, _, _ = load_model(path)
    assert cfg['tokenizer']['kind'] == 'vq' and isinstance(tok, VQVAE)
    fm = FastMap(path)
    layers = np.zeros((1, 16, 224, 224), np.float32)
    layers[0, 0, :, :100] = 1
    observed = np.zeros((1, 224, 224), bool)
    observed[:, :, :112] = True
    probs, gl = fm.complete_windows(layers, observed, [3])
    assert probs.shape == (1, 16, 224, 224) and gl.shape == (1, 224, 224)
    assert np.array_equal(probs[0][:, observed[0]], layers[0][:, observed[0]])
    # the ONNX Runtime backends export the BitVAE only: a VQ-VAE model stays on torch, with a warning
    with caplog.at_level(logging.WARNING):
        assert FastMap(path, backend='onnx').backend == 'torch'
    assert 'BitVAE tokenizer only' in caplog.text

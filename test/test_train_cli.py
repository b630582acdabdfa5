"""The train command end to end on generated floors with a tiny config: model file, log, resume."""
import json

import numpy as np
import pytest
import torch

from fastmap_ros.model.checkpoint import (build_tokenizer, build_transformer, load_context_decoder, load_model,
                                          save_model)
from fastmap_ros.model.config import load_config
from fastmap_ros.model.context_decoder import build_context_decoder
from fastmap_ros.worlds.synthetic_maps import synthetic_house
from fastmap_ros.training.train import main as train_main

TINY_CONFIG = """
name: tiny-train-test
tokenizer: {num_bits: 9, enc_width: 16, dec_width: 16}
transformer: {dim: 32, depth: 1, heads: 2}
train:
  val_floors: [house_3]
  checkpoint_every: 2
  tokenizer: {steps: 4, batch_windows: 2, batch_patches: 64}
  transformer: {steps: 4, batch: 4, dataset_windows: 16}
"""


def _write_floors(tmp_path):
    floors = {}
    for i in range(4):
        layers, _ = synthetic_house(i, 260, 240)
        floor = layers.astype(bool)
        floor[0] &= ~floor[1:].any(0)  # as in the Gibson maps: objects never overlap the floor layer
        floors[f'house_{i}'] = floor
    np.savez(tmp_path / 'maps.npz', **floors)
    (tmp_path / 'tiny.yaml').write_text(TINY_CONFIG)


def test_train_writes_a_loadable_model_and_resumes(tmp_path):
    _write_floors(tmp_path)
    args = ['--config', str(tmp_path / 'tiny.yaml'), '--maps', str(tmp_path / 'maps.npz'),
            '--run-dir', str(tmp_path / 'run'), '--threads', '1']
    train_main(args)
    model = tmp_path / 'run' / 'fastmap_objmask.safetensors'
    cfg, tok, tr, info = load_model(str(model))
    assert cfg['name'] == 'tiny-train-test' and info['variant'] == 'objmask'
    log = [json.loads(line) for line in open(tmp_path / 'run' / 'train_log.jsonl')]
    assert [r['step'] for r in log if r['stage'] == 'tokenizer'] == [2, 4]
    assert [r['step'] for r in log if r['stage'] == 'transformer_objmask'] == [2, 4]
    # a second run resumes from the checkpoints: nothing more to train, nothing logged again
    train_main(args + ['--variant', 'random'])
    log2 = [json.loads(line) for line in open(tmp_path / 'run' / 'train_log.jsonl')]
    assert [r['stage'] for r in log2[len(log):]] == ['transformer_random', 'transformer_random']
    assert load_model(str(tmp_path / 'run' / 'fastmap_random.safetensors'))[3]['variant'] == 'random'


def test_fine_tune_from_a_model_file_keeps_its_tokenizer_and_snapshots(tmp_path):
    """--init: the tokenizer is the model file's, the transformer starts from its weights and is
    trained further; a `base:` config adds snapshots (one model file per checkpoint)."""
    _write_floors(tmp_path)
    common = ['--maps', str(tmp_path / 'maps.npz'), '--threads', '1']
    train_main(['--config', str(tmp_path / 'tiny.yaml'), '--run-dir', str(tmp_path / 'run')] + common)
    start = tmp_path / 'run' / 'fastmap_objmask.safetensors'
    (tmp_path / 'tune.yaml').write_text('base: tiny.yaml\ntrain:\n  transformer: {steps: 4, snapshots: true}\n')
    train_main(['--config', str(tmp_path / 'tune.yaml'), '--run-dir', str(tmp_path / 'tune'),
                '--stage', 'transformer', '--init', str(start)] + common)
    _, tok0, tr0, _ = load_model(str(start))
    _, tok1, tr1, info = load_model(str(tmp_path / 'tune' / 'fastmap_objmask.safetensors'))
    assert info['fine_tuned_from'] == 'fastmap_objmask.safetensors'
    assert all(torch.equal(a, b) for a, b in zip(tok0.state_dict().values(), tok1.state_dict().values()))
    assert not all(torch.equal(a, b) for a, b in zip(tr0.state_dict().values(), tr1.state_dict().values()))
    for step in (2, 4):
        assert load_model(str(tmp_path / 'tune' / f'fastmap_objmask_step{step}.safetensors'))[3]['step'] == step
    (tmp_path / 'other.yaml').write_text('base: tiny.yaml\ntransformer: {dim: 64}\n')
    with pytest.raises(SystemExit, match='transformer'):
        train_main(['--config', str(tmp_path / 'other.yaml'), '--run-dir', str(tmp_path / 'x'),
                    '--stage', 'transformer', '--init', str(start)] + common)


def test_fine_tune_keeps_the_init_files_decoder_and_its_offsets(tmp_path):
    """--stage transformer --init MODEL with a context decoder: the new model files (snapshots and
    the last) carry that decoder and its config (calibrated offsets) unchanged, with the new
    transformer; exploration masks (train.transformer.p_explore_mask) are drawn on the way."""
    _write_floors(tmp_path)
    cfg = load_config(str(tmp_path / 'tiny.yaml'))
    cfg['context_decoder'] = {'kind': 'residual', 'width': 8, 'deep': 8, 'blocks': 1,
                              'offsets': [0.25] * 16, 'goal_offsets': [-0.5] * 16}
    torch.manual_seed(0)
    decoder = build_context_decoder(cfg['context_decoder'])
    start = tmp_path / 'start.safetensors'
    save_model(str(start), cfg, build_tokenizer(cfg), build_transformer(cfg), {'variant': 'objmask'}, context=decoder)
    (tmp_path / 'tune.yaml').write_text('base: tiny.yaml\ntrain:\n  transformer: {steps: 2, snapshots: true, '
                                        'p_explore_mask: 0.5}\n')
    train_main(['--config', str(tmp_path / 'tune.yaml'), '--run-dir', str(tmp_path / 'tune'), '--maps',
                str(tmp_path / 'maps.npz'), '--threads', '1', '--stage', 'transformer', '--init', str(start)])
    for name in ('fastmap_objmask.safetensors', 'fastmap_objmask_step2.safetensors'):
        path = str(tmp_path / 'tune' / name)
        new_cfg, _, transformer, _ = load_model(path)
        assert new_cfg['context_decoder'] == cfg['context_decoder']
        kept = load_context_decoder(path, new_cfg)
        assert all(torch.equal(a, b) for a, b in zip(decoder.state_dict().values(), kept.state_dict().values()))
        assert not all(torch.equal(a, b) for a, b in zip(load_model(str(start))[2].state_dict().values(),
                                                         transformer.state_dict().values()))

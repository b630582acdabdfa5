"""The train command end to end on generated floors with a tiny config: model file, log, resume."""
import json

import numpy as np

from fastmap_ros.checkpoint import load_model
from fastmap_ros.synthetic_maps import synthetic_house
from fastmap_ros.train import main as train_main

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


def test_train_writes_a_loadable_model_and_resumes(tmp_path):
    floors = {}
    for i in range(4):
        layers, _ = synthetic_house(i, 260, 240)
        floor = layers.astype(bool)
        floor[0] &= ~floor[1:].any(0)  # as in the Gibson maps: objects never overlap the floor layer
        floors[f'house_{i}'] = floor
    np.savez(tmp_path / 'maps.npz', **floors)
    (tmp_path / 'tiny.yaml').write_text(TINY_CONFIG)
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

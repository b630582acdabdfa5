"""`train --stage sscnav` (params/sscnav_unet.yaml): the SSCNav-style U-Net of the eval table's
comparison row, from scratch, on the data path of the residual decoder (decoder_train.py): the same
pools of masked windows of the Gibson training floors and ProcTHOR training houses (the same
windows and masks at the same seed and sizes, without the frozen model's completion), the 8
symmetries, random crops on the patch grid, masked_loss. Validation on fixed objmask50 cases of the
validation split of both datasets (seed 1) at every checkpoint, a model file per checkpoint
(RUN_DIR/sscnav_unet_step<N>.safetensors); at the end RUN_DIR/sscnav_unet.safetensors is the
checkpoint with the highest mean validation mIoU_masked over the two datasets (the rule fixed
before training; no test figures are read)."""
import json
import os
import shutil
import time

import numpy as np
import torch

from fastmap_ros.model.context_decoder import masked_loss
from fastmap_ros.model.sscnav_unet import SSCNavUNet, save_unet
from fastmap_ros.training.baselines import nearest_observed_fill
from fastmap_ros.training.data import objmask50_cases
from fastmap_ros.training.decoder_train import decoder_step, make_pools, pool_draw, random_crops, turned_windows
from fastmap_ros.training.evaluate import evaluate
from fastmap_ros.training.splits import load_splits, split_floors

SCORED = ('mIoU_masked', 'masked_F1', 'sSR', 'goal_precision_1m', 'GL@1m')


def unet_batch(pool, idx, rng, crop: int = None):
    """-> (observed layers, observed, truth, masked, goals) for pool windows idx, turned and
    cropped as the residual decoder's batches."""
    truth, obs, goals, _ = turned_windows(pool, idx, rng)
    truth, obs = torch.from_numpy(truth), torch.from_numpy(obs)
    if crop:
        truth, obs = random_crops([truth, obs], crop, rng)
    return truth * obs.unsqueeze(1), obs, truth, ~obs, goals


def picked_step(run_dir: str):
    """The logged checkpoint with the highest mean validation mIoU_masked over both datasets."""
    with open(os.path.join(run_dir, 'train_log.jsonl')) as f:
        records = [r for r in map(json.loads, f) if r.get('stage') == 'sscnav']
    return max(records, key=lambda r: r['val_mean_mIoU_masked'])['step']


def train_sscnav(cfg, run_dir, log, steps_fn, save_state, load_state):
    """Train (resumably); -> (module at its last step, path of the picked model file).
    log/steps_fn/save_state/load_state: train.py's helpers (_log, _steps, _save_state, _load_state)."""
    cc, net_cfg = cfg['train']['sscnav'], dict(cfg.get('sscnav_unet', {}))
    torch.manual_seed(cfg['train']['seed'])
    module = SSCNavUNet(**net_cfg)
    opt = torch.optim.AdamW(module.parameters(), lr=cc['lr'], weight_decay=1e-4)
    ckpt = os.path.join(run_dir, 'sscnav_state.pt')
    step, _ = load_state(ckpt, {'model': module}, opt)
    print(f'SSCNav U-Net: {module.num_params / 1e6:.2f} M parameters', flush=True)
    pools = make_pools(cc, cfg['train']['seed'], run_dir)
    splits = load_splits(cc['splits']) if cc.get('splits') else None  # default: params/splits.yaml
    val = {name: objmask50_cases(split_floors(name, 'val', splits), cc['val_cases'], seed=1)
           for name in ('gibson', 'procthor')}
    refs = {name: evaluate(nearest_observed_fill, cases)['mIoU_masked'] for name, cases in val.items()}
    print('nearest fill on validation:', json.dumps({n: round(r, 2) for n, r in refs.items()}), flush=True)
    share = float(cc.get('procthor_share', 0.0))
    rng = np.random.default_rng(cfg['train']['seed'] + 2000 + step)  # a resumed run draws fresh batches
    total = cc['steps']
    use_goal = cc.get('goal_loss', True)
    module.train()
    for step, bar in steps_fn(opt, step, total, cc['lr'], 'sscnav'):
        parts = [unet_batch(pools[name], idx, rng, cc.get('crop'))
                 for name, idx in pool_draw(pools, cc['batch'], share, rng)]
        layers, obs, truth, masked, goals = (torch.cat(x) for x in zip(*parts))
        if not use_goal:
            goals = torch.full_like(goals, -1)
        decoder_step(module, opt, bar, masked_loss(module(layers, obs), truth, masked, goals))
        if step % cc['checkpoint_every'] == 0 or step == total:
            module.eval()
            record = {'stage': 'sscnav', 'step': step, 'time': time.time()}
            for name, cases in val.items():
                r = evaluate(module.complete, cases)
                record[f'val_{name}'] = {k: r[k] for k in SCORED}
                record[f'val_{name}_ratio'] = r['mIoU_masked'] / refs[name]
            record['val_mean_mIoU_masked'] = float(np.mean([record[f'val_{n}']['mIoU_masked'] for n in val]))
            print(json.dumps({k: ({m: round(x, 2) for m, x in v.items()} if isinstance(v, dict)
                                  else round(v, 3) if isinstance(v, float) else v)
                              for k, v in record.items() if k != 'time'}), flush=True)
            log(run_dir, record)
            save_state(ckpt, step, {'model': module}, opt)
            save_unet(os.path.join(run_dir, f'sscnav_unet_step{step}.safetensors'), module, net_cfg,
                      {'step': step, 'trained_on': 'params/splits.yaml train splits (gibson, procthor)',
                       'goal_loss': bool(use_goal)})
            module.train()
    module.eval()
    best = picked_step(run_dir)
    out = os.path.join(run_dir, 'sscnav_unet.safetensors')
    shutil.copyfile(os.path.join(run_dir, f'sscnav_unet_step{best}.safetensors'), out)
    print(f'picked step {best} on validation: {out}', flush=True)
    return module, out

"""`python -m fastmap_ros train`: BitVAE tokenizer, then token dataset, then mask transformer; then
(`--stage context`, from a trained model file) the context decoder with both of them frozen;
`--stage sscnav`: the SSCNav-style U-Net of eval's comparison row, alone (training/sscnav_train.py);
`--stage prior`: the house-scale goal prior on exploration states (training/prior_train.py), written
into a copy of the --init model file; `--stage house`: the house-scale completion on noisy exploration
states (training/house_train.py), likewise.

Every stage checkpoints into the run directory and resumes from it when started again."""
import argparse
import json
import math
import os
import shutil
import time

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from fastmap_ros.runtime.nearest import nearest_fill
from fastmap_ros.model.checkpoint import (build_tokenizer, build_transformer, load_context_decoder, load_model,
                                          save_model)
from fastmap_ros.model.config import load_config
from fastmap_ros.model.context_decoder import masked_loss
from fastmap_ros.training.data import (load_floors, objmask50_cases, patch_mask_to_cells, patch_presence,
                                       training_windows)
from fastmap_ros.model.layers import LAYER_NAMES, NUM_LAYERS
from fastmap_ros.training import distributed
from fastmap_ros.training.decoder_train import decoder_setup, decoder_step, save_decoder_snapshot
from fastmap_ros.training.distributed import Ranks
from fastmap_ros.training.masking import draw_goal, make_explore_mask, make_mask, mask_ratio
from fastmap_ros.model.tokenizer import binarize, bits_to_index, code_entropy_loss, map_to_patches, reconstruction_loss
from fastmap_ros.model.vq_tokenizer import VQVAE

VARIANTS = ('objmask', 'random')


def _lr(step, total, base, warmup=100):
    if step < warmup:
        return base * (step + 1) / warmup
    return base * 0.5 * (1 + math.cos(math.pi * (step - warmup) / max(1, total - warmup)))


def _steps(opt, start: int, total: int, base_lr: float, desc: str, warmup: int = 100, show: bool = True):
    """The steps of a run from `start` (a resumed checkpoint) to `total`: each one's learning rate is
    set (warm-up, then cosine) and it is counted on a progress bar (show: False on ranks other than
    0). Yields (number of the step once done, the bar)."""
    bar = tqdm(total=total, initial=start, desc=desc, dynamic_ncols=True, mininterval=5, disable=not show)
    for step in range(start, total):
        for g in opt.param_groups:
            g['lr'] = _lr(step, total, base_lr, warmup)
        bar.update(1)
        yield step + 1, bar
    bar.close()


def _save_state(path, step, modules: dict, opt, extra=None):
    state = {'step': torch.tensor(step), 'optimizer': opt.state_dict()}
    for name, m in modules.items():
        state[name] = m.state_dict()
    state['extra'] = json.dumps(extra or {})
    torch.save(state, path + '.tmp')
    os.replace(path + '.tmp', path)


def _load_state(path, modules: dict, opt):
    if not os.path.exists(path):
        return 0, {}
    # weights_only: resume state is plain tensors and dicts, never arbitrary pickled objects
    state = torch.load(path, weights_only=True)
    for name, m in modules.items():
        m.load_state_dict(state[name])
    opt.load_state_dict(state['optimizer'])
    return int(state['step']), json.loads(state['extra'])


def _log(run_dir, record):
    with open(os.path.join(run_dir, 'train_log.jsonl'), 'a') as f:
        f.write(json.dumps(record) + '\n')


def _patch_batch(windows, rng, empty_keep, count=None):
    """Windows -> (N, C, 16, 16) float patches: every non-empty patch and a share of empty ones,
    then resampled to exactly `count` patches (fixed shapes keep oneDNN from re-planning each step)."""
    x = torch.from_numpy(np.stack(windows)).float()
    p = map_to_patches(x).reshape(-1, NUM_LAYERS, 16, 16)
    nonempty = p.flatten(1).any(1).numpy()
    keep = np.flatnonzero(nonempty | (rng.random(len(nonempty)) < empty_keep))
    if count is not None:
        keep = rng.choice(keep, size=count, replace=len(keep) < count)
    return p[torch.from_numpy(keep)]


def patch_iou(tokenizer, patches, threshold=0.5):
    """Per-layer reconstruction IoU over a set of patches: {layer_name: iou or None}."""
    with torch.no_grad():
        inter = torch.zeros(NUM_LAYERS)
        union = torch.zeros(NUM_LAYERS)
        table = tokenizer.patch_table() >= threshold  # decoding is this table, for both tokenizers
        for chunk in patches.split(2048):
            pred = table[tokenizer.encode(chunk).flatten()]
            t = chunk > 0.5
            inter += (pred & t).sum((0, 2, 3)).float()
            union += (pred | t).sum((0, 2, 3)).float()
    return {n: (float(i / u) if u > 0 else None) for n, i, u in zip(LAYER_NAMES, inter, union)}


def train_tokenizer(cfg, train_floors, val_floors, run_dir):
    tc = cfg['train']['tokenizer']
    rng = np.random.default_rng(cfg['train']['seed'])
    torch.manual_seed(cfg['train']['seed'])
    model = build_tokenizer(cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=tc['lr'], weight_decay=0.0)
    ckpt = os.path.join(run_dir, 'tokenizer_state.pt')
    step, _ = _load_state(ckpt, {'model': model}, opt)
    rng = np.random.default_rng(cfg['train']['seed'] + step)  # a resumed run draws fresh windows
    val = _patch_batch(list(training_windows(val_floors, np.random.default_rng(123), 24)),
                       np.random.default_rng(0), 0.05)
    total = tc['steps']
    model.train()
    for step, bar in _steps(opt, step, total, tc['lr'], 'tokenizer'):
        patches = _patch_batch(list(training_windows(train_floors, rng, tc['batch_windows'])), rng,
                               tc['empty_keep'], tc['batch_patches'])
        if isinstance(model, VQVAE):
            features = model.features(patches)
            codes, vq_loss, index = model.quantizer(features)
            loss, bce, iou = reconstruction_loss(model.decode_patches(codes), patches)
            loss = loss + vq_loss
        else:
            features = model.encoder(patches).reshape(-1, model.num_bits)
            loss, bce, iou = reconstruction_loss(model.decode_patches(binarize(features)), patches)
            loss = loss + tc['entropy_weight'] * code_entropy_loss(features, tc['entropy_temperature'])
            # commitment (as MaskBit's lookup-free quantizer): keeps features near +-1, where the
            # straight-through gradient is faithful
            loss = loss + tc['commitment_weight'] * (features - torch.sign(features).detach()).pow(2).mean()
            index = bits_to_index(features)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if isinstance(model, VQVAE) and step % tc.get('restart_every', 50) == 0 and step < 0.75 * total:
            model.quantizer.restart_unused(features)
        bar.set_postfix(loss=f'{loss.item():.3f}', codes=len(torch.unique(index)),
                        bce=f'{bce.item():.4f}', iou=f'{iou.item():.3f}')
        if step % cfg['train']['checkpoint_every'] == 0 or step == total:
            model.eval()
            ious = patch_iou(model, val)
            model.train()
            _log(run_dir, {'stage': 'tokenizer', 'step': step, 'loss': loss.item(), 'val_iou': ious,
                           'time': time.time()})
            _save_state(ckpt, step, {'model': model}, opt)
    model.eval()
    return model


def build_token_dataset(tokenizer, floors, count, seed, path):
    """Encode `count` random windows: tokens (N, 196) int16, presence (N, 196, C), counts (N, C)."""
    if os.path.exists(path):
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    rng = np.random.default_rng(seed)
    tokens, presence, counts = [], [], []
    batch = []

    def flush():
        x = torch.from_numpy(np.stack(batch)).float()
        with torch.no_grad():
            tokens.append(tokenizer.encode(x).numpy().astype(np.int16))
        batch.clear()

    for win in tqdm(training_windows(floors, rng, count), total=count, desc='tokens', mininterval=5):
        presence.append(patch_presence(win))
        counts.append(win.reshape(NUM_LAYERS, -1).sum(1).astype(np.int32))
        batch.append(win)
        if len(batch) == 64:
            flush()
    if batch:
        flush()
    data = {'tokens': np.concatenate(tokens), 'presence': np.stack(presence), 'counts': np.stack(counts)}
    np.savez(path + '.tmp.npz', **data)
    os.replace(path + '.tmp.npz', path)
    return data


def transformer_batch(data, idx, ratio, rng, p_object, p_uncond, mask_index, p_explore=0.0):
    """Inputs, targets and loss mask for one step; a p_explore share of the cases gets an
    exploration mask (the goal unseen) instead. Returns (tokens_in, goal, target, masked)."""
    tokens = data['tokens'][idx].astype(np.int64)
    goals = np.full(len(idx), -1, dtype=np.int64)
    masks = np.zeros(tokens.shape, dtype=bool)
    for r, i in enumerate(idx):
        goal, mask_goal = draw_goal(data['counts'][i], rng, p_object, p_uncond)
        if p_explore > 0 and rng.random() < p_explore:
            masks[r] = make_explore_mask(data['presence'][i], goal, rng)
        else:
            masks[r] = make_mask(data['presence'][i], ratio, mask_goal, rng)
        goals[r] = goal
    tokens_in = np.where(masks, mask_index, tokens)
    return (torch.from_numpy(tokens_in), torch.from_numpy(goals), torch.from_numpy(tokens),
            torch.from_numpy(masks))


def masked_accuracy(model, data, seed=0, ratio=0.5, batch=64):
    """Token accuracy on masked positions with objmask-style masks (goal given), fixed seed."""
    rng = np.random.default_rng(seed)
    right = total = 0
    with torch.no_grad():
        for s in range(0, len(data['tokens']), batch):
            idx = np.arange(s, min(s + batch, len(data['tokens'])))
            x, g, y, m = transformer_batch(data, idx, ratio, rng, 1.0, 0.0, model.mask_index)
            pred = model(x, g).argmax(-1)
            right += int((pred == y)[m].sum())
            total += int(m.sum())
    return right / max(1, total)


def train_transformer(cfg, data, val_data, run_dir, variant, init=None, tokenizer=None, ranks=None, context=None):
    """init: a transformer to start from (fine-tuning) when the run has no checkpoint yet;
    tokenizer (and context, a context decoder, with cfg['context_decoder']): saved with the
    per-checkpoint model files (train.transformer.snapshots); ranks: the
    data-parallel run (distributed.Ranks): every rank draws the same global batch and trains on its
    rows; the loss is the global batch's mean, so N ranks take the steps one process would."""
    ranks = ranks or Ranks()
    tc = cfg['train']['transformer']
    p_object, p_uncond = (tc['p_object_mask'], tc['p_unconditional']) if variant == 'objmask' else (0.0, 1.0)
    torch.manual_seed(cfg['train']['seed'])
    model = build_transformer(cfg)
    if init is not None:
        model.load_state_dict(init.state_dict())
    decay = [p for n, p in model.named_parameters() if p.dim() >= 2 and 'emb' not in n]
    no_decay = [p for n, p in model.named_parameters() if not (p.dim() >= 2 and 'emb' not in n)]
    opt = torch.optim.AdamW([{'params': decay, 'weight_decay': tc['weight_decay']},
                             {'params': no_decay, 'weight_decay': 0.0}], lr=tc['lr'], betas=(0.9, 0.98))
    ckpt = os.path.join(run_dir, f'transformer_{variant}_state.pt')
    step, _ = _load_state(ckpt, {'model': model}, opt)
    rng = np.random.default_rng(cfg['train']['seed'] + 1000 + step)
    total, n = tc['steps'], len(data['tokens'])
    trained = ranks.wrap(model)
    model.train()
    for step, bar in _steps(opt, step, total, tc['lr'], f'transformer[{variant}]', warmup=200, show=ranks.main):
        ratio = mask_ratio(step - 1, total, rng)
        idx = rng.integers(0, n, tc['batch'])
        x, goal, y, m = transformer_batch(data, idx, ratio, rng, p_object, p_uncond, model.mask_index,
                                          tc['p_explore_mask'])
        rows = ranks.shard(len(idx))
        logits = trained(x[rows], None if variant == 'random' else goal[rows])
        mine = m[rows]
        # this rank's share of the global batch's mean (DDP averages the ranks' gradients)
        loss = F.cross_entropy(logits[mine], y[rows][mine], reduction='sum') * (ranks.world / max(1, int(m.sum())))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        bar.set_postfix(loss=f'{loss.item() / ranks.world:.3f}', ratio=f'{ratio:.2f}')
        if ranks.main and (step % cfg['train']['checkpoint_every'] == 0 or step == total):
            model.eval()
            acc = masked_accuracy(model, val_data)
            model.train()
            _log(run_dir, {'stage': f'transformer_{variant}', 'step': step, 'loss': loss.item(),
                           'val_masked_acc': acc, 'time': time.time()})
            _save_state(ckpt, step, {'model': model}, opt)
            if tc.get('snapshots') and tokenizer is not None:
                # a model file per checkpoint, to pick one on the validation floors afterwards
                model.eval()
                save_model(os.path.join(run_dir, f'fastmap_{variant}_step{step}.safetensors'), cfg,
                           tokenizer, model, {'variant': variant, 'step': step}, context=context)
                model.train()
    model.eval()
    return model


def context_batch(fastmap, floors, rng, count, p_object, p_uncond, ratios=(0.2, 0.75)):
    """One step of context-decoder inputs: random windows masked as in transformer training (goal
    patches plus random ones, ratio uniform in `ratios`), completed by the frozen FastMap.
    Returns (decoder inputs tuple, truth (B, C, H, W), masked (B, H, W))."""
    windows, observed, goals = [], [], []
    for win in training_windows(floors, rng, count):
        goal, mask_goal = draw_goal(win.reshape(NUM_LAYERS, -1).sum(1), rng, p_object, p_uncond)
        mask = make_mask(patch_presence(win), rng.uniform(*ratios), mask_goal, rng)
        windows.append(win)
        observed.append(~patch_mask_to_cells(mask))
        goals.append(goal)
    truth = torch.from_numpy(np.stack(windows)).float()
    obs = torch.from_numpy(np.stack(observed))
    goals = torch.tensor(goals, dtype=torch.int64)
    layers = truth * obs.unsqueeze(1)
    decoded, likelihood = fastmap.patch_decode(layers, obs, goals)
    nearest = torch.from_numpy(nearest_fill(layers.numpy(), obs.numpy()))
    return (decoded, layers, obs, nearest, likelihood, goals), truth, ~obs


def validate_context(fastmap, module, cases):
    """objmask50 metrics of FastMap with `module` as its context decoder on fixed cases."""
    from fastmap_ros.training.evaluate import evaluate, model_predictor
    fastmap.context, fastmap.use_context = module, True
    try:
        return evaluate(model_predictor(fastmap, True), cases)
    finally:
        fastmap.context, fastmap.use_context = None, False


def train_context(cfg, init_path, train_floors, val_floors, run_dir):
    """The context decoder on the frozen tokenizer and transformer of the model file init_path;
    a model file per checkpoint (RUN_DIR/fastmap_context_step<N>.safetensors)."""
    cc = cfg['train']['context']
    torch.manual_seed(cfg['train']['seed'])
    fastmap, module, opt, ckpt, step = decoder_setup(cfg, init_path, run_dir, _load_state)
    rng = np.random.default_rng(cfg['train']['seed'] + 2000 + step)
    # tuning cases: the validation floors with seed 1 (the eval table uses seed 0)
    cases = objmask50_cases({i: f for i, f in enumerate(val_floors)}, cc['val_cases'], seed=1)
    total = cc['steps']
    module.train()
    for step, bar in _steps(opt, step, total, cc['lr'], 'context'):
        inputs, truth, masked = context_batch(fastmap, train_floors, rng, cc['batch'],
                                              cc['p_object_mask'], cc['p_unconditional'])
        loss = decoder_step(module, opt, bar, masked_loss(module(*inputs), truth, masked, inputs[-1]))
        if step % cc['checkpoint_every'] == 0 or step == total:
            module.eval()
            val = validate_context(fastmap, module, cases)
            module.train()
            _log(run_dir, {'stage': 'context', 'step': step, 'loss': loss.item(),
                           'val': {k: v for k, v in val.items() if k != 'masked_iou_per_layer'},
                           'time': time.time()})
            _save_state(ckpt, step, {'model': module}, opt)
            module.eval()
            save_decoder_snapshot(run_dir, cfg, fastmap, module, init_path, step)
            module.train()
    module.eval()
    return fastmap, module


def main(argv=None):
    ap = argparse.ArgumentParser(prog='python -m fastmap_ros train', description=__doc__)
    ap.add_argument('--config', default=os.path.join('params', 'fastmap_default.yaml'))
    ap.add_argument('--maps', default=os.path.join('..', 'shared', 'data', 'gibson', 'train_maps.npz'))
    ap.add_argument('--run-dir', default=os.path.join('runs', 'default'))
    ap.add_argument('--variant', choices=VARIANTS, default='objmask',
                    help='objmask: object-aware masking + goal token; random: random masks only, no goal')
    ap.add_argument('--stage', choices=('all', 'tokenizer', 'transformer', 'context', 'sscnav', 'prior', 'house'),
                    default='all',
                    help='context: the context decoder on the frozen model of --init; '
                         'sscnav: the SSCNav U-Net comparison model (no --init); '
                         'prior: the house-scale goal prior, added to a copy of --init; '
                         'house: the house-scale completion, likewise')
    ap.add_argument('--steps', type=int, default=None,
                    help='--stage prior, house: training steps (default: its config)')
    ap.add_argument('--fusion-width', type=int, default=0,
                    help="--stage house: train only a fusion head of this width on --init's house completion "
                         '(model/goal_prior.py); 0: the house completion itself')
    ap.add_argument('--prior-option', action='append', default=[], metavar='KEY=VALUE',
                    help='--stage prior: a PriorTrainConfig field (training/prior_train.py), e.g. window_share=0.3')
    ap.add_argument('--threads', type=int, default=None, help='torch threads (default: all cores)')
    ap.add_argument('--init', default=None,
                    help='fine-tune: take the tokenizer and the starting transformer from this model file '
                         '(its architecture must match the config)')
    ap.add_argument('--output', default=None, help='model file to write (default: RUN_DIR/fastmap_VARIANT.safetensors)')
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    # denormal floats made the context decoder's backward pass 4x slower once trained; the setting
    # is process-wide (thread state), so it is undone when training returns
    torch.set_flush_denormal(True)
    try:
        return _train(args)
    finally:
        torch.set_flush_denormal(False)
        distributed.close()


def _train(args):
    cfg = load_config(args.config)
    os.makedirs(args.run_dir, exist_ok=True)
    val_names = cfg['train']['val_floors']
    residual = args.stage == 'context' and cfg.get('context_decoder', {}).get('kind') == 'residual'
    # these take their floors and houses from params/splits.yaml
    if not residual and args.stage not in ('sscnav', 'prior', 'house'):
        train = list(load_floors(args.maps, exclude=val_names).values())
        val = list(load_floors(args.maps, names=val_names).values())
    t0 = time.time()
    tok_path = os.path.join(args.run_dir, 'tokenizer_state.pt')
    init = context = None
    ranks = Ranks()
    if ranks.world > 1 and (args.stage != 'transformer' or not os.path.exists(tok_path) and not args.init):
        raise SystemExit(f'under torchrun ({ranks.world} ranks) only --stage transformer runs data-parallel: '
                         'train the tokenizer (and the context decoder) in one process')
    if args.stage == 'sscnav':
        from fastmap_ros.training.sscnav_train import train_sscnav
        _, picked = train_sscnav(cfg, args.run_dir, _log, _steps, _save_state, _load_state)
        if args.output:
            shutil.copyfile(picked, args.output)
        print(f'wrote {args.output or picked} ({round(time.time() - t0)} s this invocation)')
        return
    if args.stage == 'prior':
        return _train_prior(args, t0)
    if args.stage == 'house':
        return _train_house(args, t0)
    if args.stage == 'context':
        if not args.init:
            raise SystemExit('--stage context needs --init MODEL (the tokenizer and transformer to keep)')
        init_cfg = load_model(args.init)[0]
        for part in ('tokenizer', 'transformer'):
            if init_cfg[part] != cfg[part]:
                raise SystemExit(f'--init {args.init}: its {part} {init_cfg[part]} differs from '
                                 f'the config\'s {cfg[part]}')
        if residual:
            from fastmap_ros.training.decoder_train import train_residual  # floors and houses from params/splits.yaml
            _, module = train_residual(cfg, args.init, args.run_dir, _log, _steps, _save_state,
                                       _load_state)
            val_names = 'params/splits.yaml'
        else:
            _, module = train_context(cfg, args.init, train, val, args.run_dir)
        out = args.output or os.path.join(args.run_dir, 'fastmap_context.safetensors')
        write_init_with(args.init, out, {'context_from': os.path.basename(args.init),
                                         'context_trained_on': f'{args.maps} minus {val_names}',
                                         'context_train_seconds_this_invocation': round(time.time() - t0)},
                        {'context_decoder': cfg['context_decoder']}, context=module)
        print(f'wrote {out}')
        return
    if args.init:
        if args.stage != 'transformer':
            raise SystemExit('--init needs --stage transformer (the tokenizer comes from the model file)')
        init_cfg, tokenizer, init, _ = load_model(args.init)
        for part in ('tokenizer', 'transformer'):
            if init_cfg[part] != cfg[part]:
                raise SystemExit(f'--init {args.init}: its {part} {init_cfg[part]} differs from '
                                 f'the config\'s {cfg[part]}')
        # the init file's context decoder (with its calibrated offsets) rides along into the new files
        context = load_context_decoder(args.init, init_cfg)
        if context is not None:
            cfg = {**cfg, 'context_decoder': init_cfg['context_decoder']}
    elif args.stage in ('all', 'tokenizer') or not os.path.exists(tok_path):
        tokenizer = train_tokenizer(cfg, train, val, args.run_dir)
    else:
        tokenizer = build_tokenizer(cfg)
        tokenizer.load_state_dict(torch.load(tok_path, weights_only=True)['model'])
        tokenizer.eval()
    if args.stage == 'tokenizer':
        return
    tc = cfg['train']['transformer']
    for builder in (True, False):  # rank 0 builds the token datasets, the other ranks then read them
        if ranks.main == builder:
            data = build_token_dataset(tokenizer, train, tc['dataset_windows'], cfg['train']['seed'] + 7,
                                       os.path.join(args.run_dir, 'tokens_train.npz'))
            val_data = build_token_dataset(tokenizer, val, 1024, 99, os.path.join(args.run_dir, 'tokens_val.npz'))
        ranks.barrier()
    model = train_transformer(cfg, data, val_data, args.run_dir, args.variant, init, tokenizer, ranks, context)
    if not ranks.main:
        return
    out = args.output or os.path.join(args.run_dir, f'fastmap_{args.variant}.safetensors')
    info = {'variant': args.variant, 'trained_on': f'{args.maps} minus {val_names}',
            **({'fine_tuned_from': os.path.basename(args.init)} if args.init else {}),
            'train_seconds_this_invocation': round(time.time() - t0), 'threads': torch.get_num_threads()}
    if args.init:  # the init file's other parts (context decoder, goal prior, house completion) ride along
        write_init_with(args.init, out, info, {}, transformer=model)
    else:
        save_model(out, cfg, tokenizer, model, info, context=context)
    print(f'wrote {out}')


def write_init_with(init: str, out: str, info: dict, cfg_update: dict, **parts):
    """Write the model file `init` to `out` with `parts` (transformer=, context=, prior=, house=
    modules) in place of its own and every other part as `init` has it; cfg_update: the replaced
    parts' config keys, info added to init's. The one way a stage writes back an --init file, so that
    no stage drops a part it did not train."""
    from fastmap_ros.model.checkpoint import load_goal_prior, load_house_completion
    cfg, tokenizer, transformer, init_info = load_model(init)
    own = {'context': load_context_decoder, 'prior': load_goal_prior, 'house': load_house_completion}
    if set(parts) - set(own) - {'transformer'}:
        raise ValueError(f'parts: one or more of transformer, {", ".join(own)}')
    modules = {name: parts[name] if name in parts else load(init, cfg) for name, load in own.items()}
    save_model(out, {**cfg, **cfg_update}, tokenizer, parts.get('transformer', transformer),
               {**init_info, **info}, **modules)


def _prior_options(options) -> dict:
    """['window_share=0.3', ...] -> {field: value}, each cast to the type of the field's default."""
    from fastmap_ros.training.prior_train import PriorTrainConfig
    defaults = PriorTrainConfig()
    out = {}
    for item in options:
        key, sep, value = item.partition('=')
        if not sep or not hasattr(defaults, key):
            raise SystemExit(f'--prior-option {item}: KEY=VALUE with KEY a PriorTrainConfig field')
        default = getattr(defaults, key)
        if isinstance(default, tuple):
            cast = type(default[0]) if default else float
            out[key] = tuple(cast(v) for v in value.split(','))
        else:
            out[key] = type(default)(value)
    return out


def _train_prior(args, t0):
    """Train (or resume) the goal prior, pick the snapshot with the best val AUC below 60% coverage
    (mean of the val sets and noise levels), and write --init's model with it as a part (the other
    parts, the house completion too, as --init has them)."""
    from fastmap_ros.model.checkpoint import load_goal_prior, read_metadata
    from fastmap_ros.training.prior_train import PriorTrainConfig, train_prior
    if not args.init:
        raise SystemExit('--stage prior needs --init MODEL (the model file the prior is added to)')
    tc = PriorTrainConfig(**({'steps': args.steps} if args.steps else {}), **_prior_options(args.prior_option))
    train_prior(args.run_dir, _log, _steps, _save_state, _load_state, tc)
    best, best_score = None, -1.0
    with open(os.path.join(args.run_dir, 'train_log.jsonl')) as f:
        for line in f:
            r = json.loads(line)
            scores = [v for k, v in r.items() if k.endswith('_auc_low') and v is not None]
            if r.get('stage') == 'prior' and scores and np.mean(scores) > best_score:
                best, best_score = r['step'], float(np.mean(scores))
    snapshot = os.path.join(args.run_dir, f'prior_step{best}.safetensors')
    prior_cfg = json.loads(read_metadata(snapshot)['config'])
    prior = load_goal_prior(snapshot, prior_cfg)
    out = args.output or os.path.join(args.run_dir, 'fastmap_prior.safetensors')
    write_init_with(args.init, out, {'prior_from': os.path.basename(snapshot), 'prior_step': best,
                                     'prior_val_auc_low': round(best_score, 4),
                                     'prior_trained_on': 'exploration states of the train splits (params/splits.yaml)'},
                    prior_cfg, prior=prior)
    print(f'wrote {out} (prior of step {best}, val AUC below 60% coverage {best_score:.3f}; '
          f'{round(time.time() - t0)} s this invocation)')


def _train_house(args, t0):
    """Train (or resume) the house-scale completion and write --init's model with its last snapshot
    as a part. The log's val figures are at threshold 0.5, where the calibrated network draws almost
    nothing: fit its thresholds with scripts/calibrate_house.py, and compare snapshots after that."""
    from fastmap_ros.model.checkpoint import load_house_completion, read_metadata
    from fastmap_ros.training.house_train import HouseTrainConfig, train_house
    if not args.init:
        raise SystemExit('--stage house needs --init MODEL (the model file the completion is added to)')
    tc = HouseTrainConfig(**({'steps': args.steps} if args.steps else {}),
                          **({'fusion_width': args.fusion_width} if args.fusion_width else {}))
    snapshot = train_house(args.run_dir, _log, _steps, _save_state, _load_state, tc, init=args.init)
    best = int(snapshot.rsplit('step', 1)[1].split('.')[0]) if snapshot else tc.steps
    snapshot = os.path.join(args.run_dir, f'house_step{best}.safetensors')
    house_cfg = json.loads(read_metadata(snapshot)['config'])
    house = load_house_completion(snapshot, house_cfg)
    out = args.output or os.path.join(args.run_dir, 'fastmap_house.safetensors')
    write_init_with(args.init, out, {'house_from': os.path.basename(snapshot), 'house_step': best,
                                     'house_trained_on': 'noisy exploration states of the train splits '
                                                         '(params/splits.yaml)'},
                    house_cfg, house=house)
    print(f'wrote {out} (house completion of step {best}; {round(time.time() - t0)} s this invocation); '
          'fit its thresholds with scripts/calibrate_house.py')

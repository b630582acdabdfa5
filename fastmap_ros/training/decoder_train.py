"""`train --stage context` for a `context_decoder: {kind: residual}` config: the ResidualDecoder on
the frozen tokenizer and transformer of the --init model file.

Training windows come from pools made once per run (RUN_DIR/pool_<dataset>.npz): random windows
of the Gibson training floors and the ProcTHOR training houses (params/splits.yaml), masked as in
transformer training and completed by the frozen model (its completed token grid and goal
likelihood are stored, the patch decode is a table lookup). Each step draws windows from the pools,
a share `procthor_share` from ProcTHOR, turns each by one of the 8 symmetries of the square, and
computes nearest fill and distance on the turned window. Validation on fixed objmask50 cases of the
validation split of both datasets (seed 1), the patch decode of each computed once. A model file
per checkpoint (RUN_DIR/fastmap_context_step<N>.safetensors), to pick one on validation."""
import json
import os
import time

import numpy as np
import torch

from fastmap_ros.runtime.nearest import nearest_fill
from fastmap_ros.model.checkpoint import save_model
from fastmap_ros.model.context_decoder import build_context_decoder, masked_loss
from fastmap_ros.training.data import objmask50_cases, patch_mask_to_cells, patch_presence, training_windows
from fastmap_ros.model.layers import GRID, NUM_LAYERS, PATCH
from fastmap_ros.training.masking import draw_goal, make_mask
from fastmap_ros.training.metrics import ObjMaskMetrics
from fastmap_ros.training.splits import load_splits, split_floors
from fastmap_ros.model.tokenizer import patches_to_map

POOL_FIELDS = ('truth', 'patch_mask', 'goals', 'tokens', 'likelihood')


def decoder_step(module, opt, bar, losses):
    """One optimizer step of a decoder on masked_loss's (total, bce, iou, goal) (gradients clipped
    at 1.0), shown on the progress bar; -> the total loss."""
    loss, bce, iou, goal_iou = losses
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(module.parameters(), 1.0)
    opt.step()
    bar.set_postfix(loss=f'{loss.item():.3f}', bce=f'{bce.item():.4f}', iou=f'{iou.item():.3f}',
                    goal=f'{goal_iou.item():.3f}')
    return loss


def decoder_setup(cfg, init_path, run_dir, load_state):
    """The frozen model of init_path (decoder off), the config's decoder (from the init file's with
    train.context.from_init), its optimizer and resumed state. -> (fastmap, module, opt, checkpoint
    path, step)."""
    from fastmap_ros.runtime.inference import FastMap
    cc = cfg['train']['context']
    fastmap = FastMap(init_path, use_context=False)
    module = build_context_decoder(cfg['context_decoder'])
    if cc.get('from_init'):  # fine-tuning: start from the init file's decoder (not its offsets)
        if fastmap.context is None:
            raise SystemExit(f'train.context.from_init: {init_path} has no context decoder')
        if type(fastmap.context) is not type(module):
            raise SystemExit(f'train.context.from_init: {init_path} has a decoder of another kind')
        module.load_state_dict(fastmap.context.state_dict())
    fastmap.context = None
    opt = torch.optim.AdamW(module.parameters(), lr=cc['lr'], weight_decay=1e-4)
    ckpt = os.path.join(run_dir, 'context_state.pt')
    step, _ = load_state(ckpt, {'model': module}, opt)
    return fastmap, module, opt, ckpt, step


def save_decoder_snapshot(run_dir, cfg, fastmap, module, init_path, step):
    """RUN_DIR/fastmap_context_step<N>.safetensors: the frozen model with this decoder."""
    save_model(os.path.join(run_dir, f'fastmap_context_step{step}.safetensors'), cfg,
               fastmap.tokenizer, fastmap.transformer,
               {**fastmap.info, 'context_from': os.path.basename(init_path), 'context_step': step},
               context=module)


def make_pool(fastmap, floors: list, count: int, seed: int, p_object, p_uncond, ratios, path, batch=16):
    """`count` masked training windows, saved at `path` (npz) and reused when it exists: truth
    (packed bits), patch_mask (N, 196), goals, and where `fastmap` (the frozen model) is given its
    completion: tokens (N, 196) and the goal likelihood (float16). fastmap None: windows and masks
    only, for a network that completes the map on its own (the SSCNav U-Net); with the same seed
    they are the same windows and masks."""
    if os.path.exists(path):
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    rng = np.random.default_rng(seed)
    out = {k: [] for k in (POOL_FIELDS if fastmap is not None else POOL_FIELDS[:3])}
    wins, masks, goals = [], [], []

    def flush():
        if fastmap is not None:
            truth = torch.from_numpy(np.stack(wins)).float()
            obs = torch.from_numpy(np.stack([patch_mask_to_cells(~m) for m in masks]))
            g = torch.tensor(goals, dtype=torch.int64)
            _, gl, tokens = fastmap.patch_decode(truth * obs.unsqueeze(1), obs, g, return_tokens=True)
            out['tokens'].append(tokens.numpy().astype(np.int16))
            out['likelihood'].append(gl.numpy().astype(np.float16))
        out['truth'].append(np.packbits(np.stack(wins), axis=-1))
        out['patch_mask'].append(np.stack(masks))
        out['goals'].append(np.array(goals, np.int16))
        wins.clear(), masks.clear(), goals.clear()

    t0 = time.time()
    for win in training_windows(floors, rng, count):
        goal, mask_goal = draw_goal(win.reshape(NUM_LAYERS, -1).sum(1), rng, p_object, p_uncond)
        masks.append(make_mask(patch_presence(win), rng.uniform(*ratios), mask_goal, rng))
        wins.append(win)
        goals.append(goal)
        if len(wins) == batch:
            flush()
    if wins:
        flush()
    pool = {k: np.concatenate(v) for k, v in out.items()}
    np.savez(path + '.tmp.npz', **pool)
    os.replace(path + '.tmp.npz', path)
    print(f'pool {path}: {count} windows in {time.time() - t0:.0f} s', flush=True)
    return pool


def make_pools(cc: dict, seed: int, run_dir: str, fastmap=None) -> dict:
    """{dataset: pool} at a decoder config's `pool` sizes, from the training split of
    params/splits.yaml (or of cc['splits']); ProcTHOR only where `procthor_share` > 0."""
    sizes = cc.get('pool', {'gibson': 6000, 'procthor': 4000})
    splits = load_splits(cc['splits']) if cc.get('splits') else None
    ratios = tuple(cc.get('mask_ratios', (0.2, 0.75)))
    pools = {}
    for i, name in enumerate(('gibson', 'procthor')):
        if sizes.get(name, 0) and (name == 'gibson' or float(cc.get('procthor_share', 0.0)) > 0):
            floors = list(split_floors(name, 'train', splits).values())
            pools[name] = make_pool(fastmap, floors, int(sizes[name]), seed + 3000 + i, cc['p_object_mask'],
                                    cc['p_unconditional'], ratios, os.path.join(run_dir, f'pool_{name}.npz'))
    return pools


def pool_draw(pools: dict, batch: int, share: float, rng):
    """Yields (dataset, pool indices) of one step's batch: binomial(batch, share) windows from
    ProcTHOR, the rest from Gibson (a generator, so each part's indices are drawn just before it
    is used, the order of random draws the residual decoder was trained with)."""
    n_pro = int(rng.binomial(batch, share)) if 'procthor' in pools else 0
    for name, n in (('gibson', batch - n_pro), ('procthor', n_pro)):
        if n:
            yield name, rng.integers(0, len(pools[name]['goals']), n)


def _turn(x: np.ndarray, k: int, flip: bool) -> np.ndarray:
    """One of the 8 symmetries of the square on the last two axes (numpy views, then a copy)."""
    x = np.rot90(x, k, (-2, -1))
    return np.ascontiguousarray(x[..., ::-1] if flip else x)


class TurnedTables:
    """The patch table under each of the 8 symmetries: a turned window's patch decode is the
    turned token grid looked up in the turned table, without turning full-resolution maps."""

    def __init__(self, table: torch.Tensor):
        t = table.view(-1, NUM_LAYERS, PATCH, PATCH).numpy()
        self.tables = {(k, f): torch.from_numpy(_turn(t, k, f)).reshape(len(t), -1)
                       for k in range(4) for f in (False, True)}

    def decode(self, tokens: np.ndarray, k: int, flip: bool) -> torch.Tensor:
        """tokens (196,) of the unturned window -> (C, H, W) patch decode of the turned window."""
        grid = _turn(tokens.reshape(GRID, GRID), k, flip).reshape(-1).astype(np.int64)
        return patches_to_map(self.tables[(k, flip)][torch.from_numpy(grid)].view(
            1, GRID, GRID, NUM_LAYERS, PATCH, PATCH))[0]


def turned_windows(pool, idx, rng):
    """Pool windows idx, each turned by a random symmetry of the square. -> (truth float32
    (B, C, H, W), observed (B, H, W) bool, goals (B,) int64 tensor, the (k, flip) of each)."""
    truth, obs, turns = [], [], []
    for i in idx:
        k, flip = int(rng.integers(4)), bool(rng.integers(2))
        truth.append(_turn(np.unpackbits(pool['truth'][i], axis=-1), k, flip))
        obs.append(patch_mask_to_cells(~_turn(pool['patch_mask'][i].reshape(GRID, GRID), k, flip).reshape(-1)))
        turns.append((k, flip))
    goals = torch.from_numpy(pool['goals'][idx].astype(np.int64))
    return np.stack(truth).astype(np.float32), np.stack(obs), goals, turns


def random_crops(tensors: list, crop: int, rng, keep=()) -> list:
    """Every tensor of a batch cut to one random crop x crop part per row, on the patch grid (the
    same part for all tensors); those at the positions in `keep` (per-row values) pass unchanged."""
    starts = rng.integers(0, (tensors[0].shape[-1] - crop) // PATCH + 1, (len(tensors[0]), 2)) * PATCH

    def cut(x):
        return torch.stack([x[b, ..., y:y + crop, z:z + crop] for b, (y, z) in enumerate(starts)])
    return [x if j in keep else cut(x) for j, x in enumerate(tensors)]


def pool_batch(tables: TurnedTables, pool, idx, rng, crop: int = None):
    """Decoder inputs for pool windows idx, each turned by a random symmetry of the square, and
    with `crop` cut to a random crop x crop part on the patch grid (nearest fill and distance are
    computed on the whole window first, as at inference; the decoder is convolutional).
    -> (inputs tuple as the decoder takes them, truth (B, C, H, W), masked (B, H, W))."""
    truth, obs, goals, turns = turned_windows(pool, idx, rng)
    decoded = [tables.decode(pool['tokens'][i], k, flip) for i, (k, flip) in zip(idx, turns)]
    gl = [_turn(pool['likelihood'][i], k, flip) for i, (k, flip) in zip(idx, turns)]
    layers = truth * obs[:, None]
    nearest, dist = nearest_fill(layers, obs, return_distance=True)
    inputs = [torch.stack(decoded), torch.from_numpy(layers), torch.from_numpy(obs), torch.from_numpy(nearest),
              torch.from_numpy(np.stack(gl).astype(np.float32)), goals, torch.from_numpy(dist)]
    truth = torch.from_numpy(truth)
    if crop:
        *inputs, truth = random_crops(inputs + [truth], crop, rng, keep=(5,))
    return tuple(inputs), truth, ~inputs[2]


class ValCases:
    """Fixed objmask50 cases with their patch decode computed once; scores a decoder on them."""

    def __init__(self, fastmap, floors: dict, count: int, seed: int = 1):
        self.cases = objmask50_cases(floors, count, seed)
        self.inputs = []
        for c in self.cases:
            layers = torch.from_numpy(c.layers.astype(np.float32))[None]
            obs = torch.from_numpy(c.observed)[None]
            goals = torch.tensor([c.goal])
            decoded, gl = fastmap.patch_decode(layers, obs, goals)
            nearest, dist = nearest_fill(layers.numpy(), obs.numpy(), return_distance=True)
            self.inputs.append((decoded.half(), layers, obs, torch.from_numpy(nearest), gl, goals,
                                torch.from_numpy(dist)))

    @torch.no_grad()
    def score(self, module=None) -> dict:
        """objmask50 metrics; module None: nearest fill (its goal likelihood: the goal layer)."""
        from fastmap_ros.runtime.inference import goal_output
        metrics = ObjMaskMetrics()
        for c, (decoded, layers, obs, nearest, gl, goals, dist) in zip(self.cases, self.inputs):
            if module is None:
                probs, like = nearest, nearest[:, c.goal]
            else:
                probs = torch.sigmoid(module(decoded.float(), layers, obs, nearest, gl, goals, dist))
                like = goal_output(module, probs, gl, goals)
            probs = torch.where(obs.unsqueeze(1), layers, probs)[0].numpy()
            like = torch.where(obs, layers[:, c.goal], like)[0].numpy()
            metrics.add(c.truth, c.observed, c.goal, probs, like)
        out = metrics.summary()
        out.pop('masked_iou_per_layer')
        return out


def train_residual(cfg, init_path, run_dir, log, steps_fn, save_state, load_state):
    """Train (resumably) and return (fastmap, module). log/steps_fn/save_state/load_state: train.py's
    helpers (_log, _steps, _save_state, _load_state)."""
    cc = cfg['train']['context']
    torch.manual_seed(cfg['train']['seed'])
    fastmap, module, opt, ckpt, step = decoder_setup(cfg, init_path, run_dir, load_state)
    share = float(cc.get('procthor_share', 0.0))
    splits = load_splits(cc['splits']) if cc.get('splits') else None  # default: params/splits.yaml
    pools = make_pools(cc, cfg['train']['seed'], run_dir, fastmap)
    val = {name: ValCases(fastmap, split_floors(name, 'val', splits), cc['val_cases'], seed=1)
           for name in ('gibson', 'procthor')}
    refs = {name: v.score() for name, v in val.items()}
    print('nearest fill on validation:', json.dumps({n: round(r['mIoU_masked'], 2) for n, r in refs.items()}))
    tables = TurnedTables(fastmap.table)
    rng = np.random.default_rng(cfg['train']['seed'] + 2000 + step)
    total = cc['steps']
    module.train()
    for step, bar in steps_fn(opt, step, total, cc['lr'], 'context[residual]'):
        parts = [pool_batch(tables, pools[name], idx, rng, cc.get('crop'))
                 for name, idx in pool_draw(pools, cc['batch'], share, rng)]
        inputs = tuple(torch.cat([p[0][j] for p in parts]) for j in range(7))
        truth, masked = torch.cat([p[1] for p in parts]), torch.cat([p[2] for p in parts])
        loss = decoder_step(module, opt, bar, masked_loss(module(*inputs), truth, masked, inputs[5]))
        if step % cc['checkpoint_every'] == 0 or step == total:
            module.eval()
            record = {'stage': 'context_residual', 'step': step, 'loss': loss.item(), 'time': time.time()}
            for name, v in val.items():
                r = v.score(module)
                record[f'val_{name}'] = r
                record[f'val_{name}_ratio'] = r['mIoU_masked'] / refs[name]['mIoU_masked']
            print(json.dumps({k: (round(v, 3) if isinstance(v, float) else
                                  {m: round(v[m], 2) for m in ('mIoU_masked', 'sSR', 'goal_precision_1m', 'GL@1m')}
                                  if isinstance(v, dict) else v) for k, v in record.items()}), flush=True)
            log(run_dir, record)
            save_state(ckpt, step, {'model': module}, opt)
            save_decoder_snapshot(run_dir, cfg, fastmap, module, init_path, step)
            module.train()
    module.eval()
    return fastmap, module

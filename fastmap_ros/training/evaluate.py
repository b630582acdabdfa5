"""`python -m fastmap_ros eval`: objmask50 cases from a maps file, one table of FastMap, FastMap with
the paper's patch decoder only (where the model has a context decoder), FastMap without
object-aware masking, FastMap-VQVAE, the SSCNav-style U-Net, nearest-observed fill and observed-only
on the same cases;
plus reference rows that are not methods: the decoders' ceilings, the masked patches decoded from
the ground truth's own tokens (what a transformer that predicts every token right would score)."""
import argparse
import json
import os
import time

import numpy as np
import torch

from fastmap_ros import settings
from fastmap_ros.completion.completer import windows_with_prior
from fastmap_ros.runtime.house_map import house_map_of
from fastmap_ros.runtime.house_prior import house_prior_of

from fastmap_ros.runtime.nearest import nearest_fill
from fastmap_ros.training.baselines import nearest_observed_fill, observed_only
from fastmap_ros.model.checkpoint import DEFAULT_MODEL, WEIGHTS_DIR
from fastmap_ros.training.data import load_floors, noisy_cases, objmask50_cases
from fastmap_ros.runtime.inference import DECODE_MODES, FastMap
from fastmap_ros.model.layers import GRID, NUM_LAYERS, PATCH
from fastmap_ros.model.sscnav_unet import SSCNAV_MODEL, load_unet
from fastmap_ros.model.tokenizer import patches_to_map
from fastmap_ros.training.metrics import ObjMaskMetrics
from fastmap_ros.training.splits import DATASETS, split_floors
from fastmap_ros.worlds.perception_noise import NOISE_LEVELS

# trained like the default but with random masks only and no goal token (not installed with the wheel)
ABLATION_MODEL = os.path.join(WEIGHTS_DIR, 'ablation', 'fastmap_wo_obmask.safetensors')
# the default with a 512-entry VQ-VAE tokenizer in place of the BitVAE (params/fastmap_vqvae.yaml; not installed)
VQVAE_MODEL = os.path.join(WEIGHTS_DIR, 'ablation', 'fastmap_vqvae.safetensors')
GIBSON_MAPS = os.path.join('..', 'shared', 'data', 'gibson', 'train_maps.npz')
COLUMNS = ('mIoU', 'mIoU_masked', 'precision', 'recall', 'F1', 'masked_F1', 'sSR',
           'goal_precision_1m', 'GL@1m', 'GL@1m_chance')


def model_predictor(model: FastMap, conditional: bool, likelihood: str = settings.default('goal_likelihood'),
                    house: bool = settings.default('house_completion')):
    """The model as the node completes a map: the house-scale completion blended into unseen cells
    (house, where the model has one); with a goal, the goal prior's likelihood in unobserved cells
    and the goal drawn only where it is likely (likelihood: as the goal_likelihood setting; a model
    without a prior, or no goal token: the per-window marginal)."""
    prior = house_prior_of(model) if conditional else None
    house_map = house_map_of(model) if house else None

    def run(layers, observed, goal):
        p, g = model.complete_windows(layers[None], observed[None], [goal], conditional=conditional)
        p, g = windows_with_prior(prior, likelihood, p, g, layers[None], observed[None], [goal], house_map)
        return p[0], g[0]
    return run


def token_ceiling(model: FastMap, context: bool = False):
    """Oracle reference (needs the truth): every patch's true token decoded by the patch table, then
    (context) through the context decoder with that decode's goal layer as goal likelihood;
    observed cells pasted back. The goal likelihood is the goal layer of the result."""
    @torch.no_grad()
    def run(layers, observed, goal, truth):
        tokens = model.tokenizer.encode(torch.as_tensor(truth[None].astype(np.float32)))
        decoded = patches_to_map(model.table[tokens].view(1, GRID, GRID, NUM_LAYERS, PATCH, PATCH))
        if context:
            lay, obs = torch.from_numpy(layers[None]), torch.from_numpy(observed[None])
            nearest, dist = nearest_fill(layers[None], observed[None], return_distance=True)
            extra = (torch.from_numpy(dist),) if getattr(model.context, 'needs_distance', False) else ()
            decoded = torch.sigmoid(model.context(decoded, lay, obs, torch.from_numpy(nearest),
                                                  decoded[:, goal], torch.tensor([goal]), *extra))
        probs = np.where(observed[None], layers, decoded[0].numpy())
        return probs.astype(np.float32), probs[goal]
    return run


def evaluate(predictor, cases, oracle: bool = False) -> dict:
    """oracle: the predictor also takes the case's truth (reference rows only)."""
    metrics = ObjMaskMetrics()
    elapsed = 0.0
    for c in cases:
        # a NoisyCase's input is what a noisy robot perceived; the score is against the clean truth
        noisy = getattr(c, 'input_layers', None) is not None
        layers = (c.input_layers if noisy else c.layers).astype(np.float32)
        observed = c.input_observed if noisy else c.observed
        t = time.perf_counter()
        probs, likelihood = (predictor(layers, observed, c.goal, c.truth) if oracle
                             else predictor(layers, observed, c.goal))
        elapsed += time.perf_counter() - t
        metrics.add(c.truth, c.observed, c.goal, probs, likelihood)
    out = metrics.summary()
    out['ms_per_map'] = 1000 * elapsed / max(1, len(cases))
    return out


def add_tuning_args(ap: argparse.ArgumentParser):
    """The options of the scripts that compare or fit models on tuning cases: the validation split
    of params/splits.yaml (Gibson Forkland_0; ProcTHOR's validation houses), seed 1 by default.
    The test split (Gibson Merom_0 and Onaga_0, ProcTHOR's test houses) is for reporting only."""
    ap.add_argument('--dataset', default='gibson',
                    help="validation split(s) to tune on: gibson, procthor or 'gibson,procthor'")
    ap.add_argument('--maps', default=None, help="maps file (default: the split's); one dataset only")
    ap.add_argument('--cases', type=int, default=200, help='cases per dataset')
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--threads', type=int, default=2)


def tuning_cases(args, model_path: str = None):
    """-> (the validation floors or houses, objmask50 cases from them per add_tuning_args' options).
    model_path is not read: the split lives in params/splits.yaml, not in the model file."""
    names, cases = [], []
    for dataset in args.dataset.split(','):
        floors = split_floors(dataset, 'val', maps=args.maps)
        names += sorted(floors) if dataset == 'gibson' else [f'{len(floors)} ProcTHOR val houses']
        cases += objmask50_cases(floors, args.cases, args.seed)
    return names, cases


TUNING_COLUMNS = ('mIoU_masked', 'masked_F1', 'sSR', 'goal_precision_1m', 'GL@1m')


def tuning_row(name: str, r: dict) -> str:
    """One markdown row of TUNING_COLUMNS, as the tuning scripts print them."""
    return f'| {name} | ' + ' | '.join(f'{r[k]:.2f}' for k in TUNING_COLUMNS) + ' |'


def format_table(rows: dict) -> str:
    head = ['method'] + list(COLUMNS) + ['ms/map', 'size']
    lines = ['| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]
    for name, r in rows.items():
        cells = [f'{r[k]:.2f}' for k in COLUMNS] + [f'{r["ms_per_map"]:.1f}', r.get('size', '-')]
        lines.append('| ' + ' | '.join([name] + cells) + ' |')
    return '\n'.join(lines)


def _size(model: FastMap) -> str:
    return f'{model.size_bytes / 1e6:.1f} MB / {model.num_params / 1e6:.2f} M'


def _robot(args):
    from fastmap_ros.training.robot_protocol import format_rows, run_protocol
    model = FastMap(args.model, threads=args.threads, decode=args.decode, backend=args.backend)
    print(f'robot-state protocol: {args.dataset} {args.split}, noise {args.noise}, backend {model.backend}')
    rows = run_protocol(model, args.dataset, args.split, args.states, args.noise, args.quick)
    print(format_rows(rows))
    if args.per_layer:
        print('| unseen IoU | ' + ' | '.join(model.layer_names) + ' |')
        for name, r in rows.items():
            print(f'| {name} | ' + ' | '.join('-' if v is None else f'{v:.1f}' for v in r['iou_per_layer']) + ' |')
    if args.json:
        with open(args.json, 'w') as f:
            json.dump(rows, f, indent=1)


def main(argv=None):
    ap = argparse.ArgumentParser(prog='python -m fastmap_ros eval', description=__doc__)
    ap.add_argument('--maps', default=None, help="maps file (default: --dataset's)")
    ap.add_argument('--floors', default=None,
                    help="comma-separated floors of --maps ('all' for every floor); default: --dataset's --split")
    ap.add_argument('--dataset', choices=DATASETS, default='gibson', help='params/splits.yaml dataset')
    # not guidance_val: the transformer trained on those floors (they are held out from the goal prior only)
    ap.add_argument('--split', choices=('train', 'val', 'test'), default='test',
                    help='params/splits.yaml part (test: report only; val: for tuning)')
    ap.add_argument('--cases', type=int, default=300)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--model', default=DEFAULT_MODEL)
    ap.add_argument('--ablation-model', default=ABLATION_MODEL,
                    help='FastMap trained with random masks only (row skipped if the file is missing)')
    ap.add_argument('--vqvae-model', default=VQVAE_MODEL,
                    help='FastMap-VQVAE: a VQ-VAE tokenizer in place of the BitVAE (row skipped if missing)')
    ap.add_argument('--sscnav-model', default=SSCNAV_MODEL,
                    help='SSCNav (CNN): a U-Net that completes the masked map directly (row skipped if missing)')
    ap.add_argument('--decode', choices=DECODE_MODES, default='argmax')
    settings.add_options(ap, ('threads', 'backend', 'goal_likelihood'))
    ap.add_argument('--json', default=None, help='also write the rows as JSON here')
    ap.add_argument('--quick', action='store_true',
                    help='only FastMap, its patch decoder and nearest fill (no ablation, VQ-VAE, SSCNav, ceiling rows)')
    ap.add_argument('--per-layer', action='store_true', help='also print masked IoU per layer')
    ap.add_argument('--protocol', choices=('objmask50', 'robot'), default='objmask50',
                    help="objmask50: the paper's half-masked windows; robot: a robot's exploration states, "
                         'the whole floor through the node\'s path (training/robot_protocol.py)')
    ap.add_argument('--noise', choices=NOISE_LEVELS, default='clean',
                    help='perception noise on what the robot saw (worlds/perception_noise.py): on the '
                         "observed cells of objmask50's windows, or along the robot's trajectory; scored "
                         'against the clean truth')
    ap.add_argument('--states', type=int, default=150, help='--protocol robot: states per dataset, evenly spaced')
    args = ap.parse_args(argv)
    if args.protocol == 'robot':
        return _robot(args)
    if args.floors:
        floors = load_floors(args.maps or GIBSON_MAPS, names=None if args.floors == 'all' else args.floors.split(','))
    else:
        floors = split_floors(args.dataset, args.split, maps=args.maps)
    cases = noisy_cases(objmask50_cases(floors, args.cases, args.seed), args.noise, args.seed)
    where = sorted(floors) if len(floors) <= 5 else f'{len(floors)} maps of {args.dataset} {args.split}'
    print(f'objmask50: {len(cases)} cases from {where} (seed {args.seed}), noise {args.noise}')
    rows = {}
    model = FastMap(args.model, threads=args.threads, decode=args.decode, backend=args.backend)
    source = args.goal_likelihood
    rows['FastMap'] = evaluate(model_predictor(model, True, source), cases)
    rows['FastMap']['size'] = _size(model)
    in_use = source if model.prior is not None else 'marginal'
    print(f'FastMap row: backend {model.backend}, goal likelihood {in_use} '
          '(the default path of the node and every tool)')
    if model.backend != 'torch':  # the fast path side by side with the torch fp32 reference
        reference = FastMap(args.model, threads=args.threads, decode=args.decode, backend='torch')
        name = 'FastMap, torch fp32 (reference of the row above)'
        rows[name] = evaluate(model_predictor(reference, True, source), cases)
        rows[name]['size'] = _size(reference)
    if model.context is not None:
        model.use_context = False
        rows['FastMap, patch decoder only'] = evaluate(model_predictor(model, True, source), cases)
        rows['FastMap, patch decoder only']['size'] = _size(model)
        model.use_context = True
    if args.quick:
        args.ablation_model = args.vqvae_model = args.sscnav_model = None
    if args.ablation_model and os.path.exists(args.ablation_model):
        ablation = FastMap(args.ablation_model, threads=args.threads, decode=args.decode, backend=args.backend)
        rows['FastMap w/o ObMask'] = evaluate(model_predictor(ablation, False), cases)
        rows['FastMap w/o ObMask']['size'] = _size(ablation)
    if args.vqvae_model and os.path.exists(args.vqvae_model):
        vqvae = FastMap(args.vqvae_model, threads=args.threads, decode=args.decode, backend=args.backend)
        rows['FastMap-VQVAE'] = evaluate(model_predictor(vqvae, True), cases)
        rows['FastMap-VQVAE']['size'] = _size(vqvae)
    if args.sscnav_model and os.path.exists(args.sscnav_model):
        unet = load_unet(args.sscnav_model)[0]
        rows['SSCNav (CNN)'] = evaluate(unet.complete, cases)
        mb = os.path.getsize(args.sscnav_model) / 1e6
        rows['SSCNav (CNN)']['size'] = f'{mb:.1f} MB / {unet.num_params / 1e6:.2f} M'
    rows['nearest-observed fill'] = evaluate(nearest_observed_fill, cases)
    if not args.quick:
        rows['observed-only'] = evaluate(observed_only, cases)
    print(format_table(rows) if args.quick else '', end='\n' if args.quick else '')
    if args.per_layer:
        names = model.layer_names
        print('| masked IoU | ' + ' | '.join(names) + ' |')
        for name, r in rows.items():
            cells = ('-' if v is None else f'{v:.1f}' for v in r['masked_iou_per_layer'])
            print(f'| {name} | ' + ' | '.join(cells) + ' |')
    if args.json:
        with open(args.json, 'w') as f:
            json.dump(rows, f, indent=1)
    if args.quick:
        return
    rows['(ceiling: true tokens)'] = evaluate(token_ceiling(model), cases, oracle=True)
    rows['(ceiling: true tokens)']['size'] = 'oracle'
    if model.context is not None:
        rows['(ceiling: true tokens, context decoder)'] = evaluate(token_ceiling(model, True), cases, oracle=True)
        rows['(ceiling: true tokens, context decoder)']['size'] = 'oracle'
    print(format_table(rows))
    print('(ceiling: ...) rows are not methods: the masked patches decoded from the ground '
          "truth's own tokens by the patch table (and then the context decoder), what a transformer "
          'that predicts every token right would give these decoders.')
    if args.json:
        with open(args.json, 'w') as f:
            json.dump(rows, f, indent=1)

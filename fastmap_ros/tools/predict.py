"""`python -m fastmap_ros predict --input X.npz --output Y.npz`: the predictor contract of
EVAL_PROTOCOL.md on 224 x 224 windows."""
import argparse
import os

import numpy as np

from fastmap_ros import settings
from fastmap_ros.completion.completer import windows_with_prior
from fastmap_ros.model.layers import NUM_LAYERS, WINDOW
from fastmap_ros.runtime.house_map import house_map_of
from fastmap_ros.runtime.house_prior import house_prior_of
from fastmap_ros.runtime.inference import DECODE_MODES, FastMap


def read_input(path: str) -> dict:
    with np.load(path, allow_pickle=False) as z:
        missing = {'layers', 'observed', 'goal'} - set(z.files)
        if missing:
            raise SystemExit(f'{path}: missing arrays {sorted(missing)}')
        data = {k: z[k] for k in z.files}
    N = data['layers'].shape[0]
    if data['layers'].shape != (N, NUM_LAYERS, WINDOW, WINDOW):
        raise SystemExit(f'{path}: layers has shape {data["layers"].shape}, expected (N, 16, 224, 224)')
    if data['observed'].shape != (N, WINDOW, WINDOW) or data['goal'].shape != (N,):
        raise SystemExit(f'{path}: observed must be (N, 224, 224) and goal (N,)')
    return data


def predict_arrays(model: FastMap, layers, observed, goals, conditional=True, batch=16,
                   likelihood_source: str = settings.default('goal_likelihood'),
                   house: bool = settings.default('house_completion')):
    """likelihood_source: as the node's goal_likelihood (a model without a goal prior: marginal);
    house: as the node's house_completion."""
    probs = np.empty(layers.shape, np.float16)
    likelihood = np.empty(observed.shape, np.float32)
    for s in range(0, len(goals), batch):
        p, g = model.complete_windows(layers[s:s + batch], observed[s:s + batch], goals[s:s + batch],
                                      conditional=conditional)
        probs[s:s + batch] = p
        likelihood[s:s + batch] = g
    # as MapCompleter finishes a map
    windows_with_prior(house_prior_of(model) if conditional else None, likelihood_source, probs, likelihood,
                       layers, observed, goals, house_map_of(model) if house else None)
    return probs, likelihood


def main(argv=None):
    ap = argparse.ArgumentParser(prog='python -m fastmap_ros predict', description=__doc__)
    ap.add_argument('--input', required=True)
    ap.add_argument('--output', required=True)
    ap.add_argument('--model', default=None, help='model .safetensors (default: the shipped model)')
    ap.add_argument('--unconditional', action='store_true', help='no goal token')
    ap.add_argument('--decode', choices=DECODE_MODES, default='argmax')
    ap.add_argument('--batch', type=int, default=16)
    ap.add_argument('--patch-decoder', action='store_true',
                    help="decode with the tokenizer's patch decoder only, as the paper (default: the model's "
                         'context decoder where it has one, as the node)')
    settings.add_options(ap, ('threads', 'backend', 'goal_likelihood', 'house_completion'))
    args = ap.parse_args(argv)
    settings.check_args(ap, args, ('threads', 'backend'))
    data = read_input(args.input)
    model = FastMap(args.model, threads=args.threads, decode=args.decode, backend=args.backend,
                    use_context=not args.patch_decoder)
    probs, likelihood = predict_arrays(model, data['layers'], data['observed'].astype(bool),
                                       data['goal'].astype(np.int64), not args.unconditional, args.batch,
                                       args.goal_likelihood, args.house_completion)
    out_dir = os.path.dirname(os.path.abspath(args.output))
    os.makedirs(out_dir, exist_ok=True)
    np.savez_compressed(args.output, layers=probs, goal_likelihood=likelihood)
    print(f'wrote {args.output}: {len(likelihood)} maps')

"""Model files: one safetensors file with tokenizer.* and transformer.* tensors (and context.* when
the model has a context decoder, config key `context_decoder`; prior.* when it has a house-scale
goal prior, config key `goal_prior`; house.* when it has a house-scale completion, config key
`house_completion`) and the config as JSON metadata. Nothing is loaded with pickle."""
import json
import os

from safetensors import SafetensorError, safe_open
from safetensors.torch import save_file

from fastmap_ros.model.config import build_kind, DEFAULTS, _merge
from fastmap_ros.model.context_decoder import build_context_decoder, ContextDecoder
from fastmap_ros.model.goal_prior import build_goal_prior, GoalPrior
from fastmap_ros.model.house_completion import build_house_completion
from fastmap_ros.model.layers import NUM_LAYERS
from fastmap_ros.model.tokenizer import BitVAE
from fastmap_ros.model.transformer import MaskTransformer
from fastmap_ros.model.vq_tokenizer import VQVAE

PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__))  # fastmap_ros/model
WEIGHTS_DIR = os.path.join(PACKAGE_DIR, 'weights')
DEFAULT_MODEL = os.path.join(WEIGHTS_DIR, 'fastmap_default.safetensors')


class ModelFileError(RuntimeError):
    """A model file is missing, unreadable or does not match its config."""


def build_tokenizer(cfg: dict):
    """The BitVAE, or with `tokenizer: {kind: vq}` the VQ-VAE of the FastMap-VQVAE comparison."""
    return build_kind(cfg['tokenizer'], {'bitvae': BitVAE, 'vq': VQVAE}, 'bitvae', 'tokenizer')


def build_transformer(cfg: dict) -> MaskTransformer:
    return MaskTransformer(num_bits=cfg['tokenizer']['num_bits'], **cfg['transformer'])


def save_model(path: str, cfg: dict, tokenizer, transformer: MaskTransformer, info: dict = None,
               context: ContextDecoder = None, prior: GoalPrior = None, house: GoalPrior = None):
    """context: the context decoder, saved when given (cfg must then hold `context_decoder`);
    prior: the goal prior, likewise (cfg `goal_prior`); house: the house-scale completion (cfg
    `house_completion`)."""
    parts = {'tokenizer': tokenizer, 'transformer': transformer}
    for name, module, key in (('context', context, 'context_decoder'), ('prior', prior, 'goal_prior'),
                              ('house', house, 'house_completion')):
        if module is not None:
            if key not in cfg:
                raise ValueError(f'a {name} part needs cfg["{key}"]')
            parts[name] = module
    tensors = {f'{name}.{k}': v.detach().contiguous()
               for name, module in parts.items() for k, v in module.state_dict().items()}
    write_model_file(path, tensors, 'fastmap/1', cfg, info)


def write_model_file(path: str, tensors: dict, fmt: str, cfg: dict, info: dict = None):
    """One safetensors file with its config, info and format name as metadata, written whole or not
    at all (a temporary file, then renamed)."""
    meta = {'config': json.dumps(cfg), 'info': json.dumps(info or {}), 'format': fmt}
    tmp = path + '.tmp'
    save_file(tensors, tmp, metadata=meta)
    os.replace(tmp, path)


def read_metadata(path: str) -> dict:
    with safe_open(path, framework='pt') as f:
        return f.metadata() or {}


def _load_state(module, state: dict, path: str, part: str):
    try:
        module.load_state_dict(state, strict=True)
    except RuntimeError as e:
        first = str(e).splitlines()[0]
        raise ModelFileError(f'model file {path} does not match its config ({part}): {first}') from None
    module.eval()


def _read_part(path: str, part: str) -> dict:
    """The tensors of one part of a model file (tokenizer, transformer, context), prefix removed:
    each loader reads only its own part of the file."""
    prefix = part + '.'
    with safe_open(path, framework='pt') as f:
        return {k[len(prefix):]: f.get_tensor(k) for k in f.keys() if k.startswith(prefix)}


def load_context_decoder(path: str, cfg: dict):
    """The model file's context decoder (eval mode), or None where its config has none."""
    if 'context_decoder' not in cfg:
        return None
    kw = dict(cfg['context_decoder'])
    if 'goal_bias' in kw:  # older files: one offset for every goal layer
        kw['goal_offsets'] = [float(kw.pop('goal_bias'))] * kw.get('layers', NUM_LAYERS)
    module = build_context_decoder(kw)
    _load_state(module, _read_part(path, 'context'), path, 'context')
    return module


def _load_unet(path: str, cfg: dict, key: str, part: str, build):
    """A U-Net part of a model file (eval mode) built from cfg[key], or None where cfg has no key."""
    if key not in cfg:
        return None
    module = build(cfg[key])
    _load_state(module, _read_part(path, part), path, part)
    return module


def load_goal_prior(path: str, cfg: dict):
    """The model file's goal prior (eval mode), or None where its config has none."""
    return _load_unet(path, cfg, 'goal_prior', 'prior', build_goal_prior)


def load_house_completion(path: str, cfg: dict):
    """The model file's house-scale completion (eval mode), or None where its config has none."""
    return _load_unet(path, cfg, 'house_completion', 'house', build_house_completion)


def load_model(path: str = None):
    """-> (cfg, tokenizer, transformer, info), both modules in eval mode. Raises ModelFileError."""
    path = path or DEFAULT_MODEL
    if os.path.isdir(path):
        raise ModelFileError(f'model file {path} is a directory, not a .safetensors file')
    if not os.path.isfile(path):
        raise ModelFileError(f'model file {path} does not exist')
    try:
        meta = read_metadata(path)
        parts = {part: _read_part(path, part) for part in ('tokenizer', 'transformer')}
    except (SafetensorError, OSError, ValueError) as e:
        raise ModelFileError(f'model file {path} is not a readable safetensors file: {e}') from None
    if meta.get('format') != 'fastmap/1' or 'config' not in meta:
        raise ModelFileError(f'model file {path} has no fastmap/1 metadata (config missing)')
    try:
        cfg = _merge(DEFAULTS, json.loads(meta['config']))
        info = json.loads(meta.get('info', '{}'))
    except (ValueError, TypeError, AttributeError) as e:  # not JSON, or not an object of objects
        raise ModelFileError(f'model file {path} has unreadable fastmap/1 metadata: {e}') from None
    tokenizer, transformer = build_tokenizer(cfg), build_transformer(cfg)
    for part, module in (('tokenizer', tokenizer), ('transformer', transformer)):
        _load_state(module, parts[part], path, part)
    return cfg, tokenizer, transformer, info

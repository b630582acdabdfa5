"""Model files: one safetensors file with tokenizer.* and transformer.* tensors and the config as
JSON metadata. Nothing is loaded with pickle."""
import json
import os

from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from .config import DEFAULTS, _merge
from .tokenizer import BitVAE
from .transformer import MaskTransformer

PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__))
DEFAULT_MODEL = os.path.join(PACKAGE_DIR, 'models', 'fastmap_default.safetensors')


class ModelFileError(RuntimeError):
    """A model file is missing, unreadable or does not match its config."""


def build_tokenizer(cfg: dict) -> BitVAE:
    return BitVAE(**cfg['tokenizer'])


def build_transformer(cfg: dict) -> MaskTransformer:
    return MaskTransformer(num_bits=cfg['tokenizer']['num_bits'], **cfg['transformer'])


def save_model(path: str, cfg: dict, tokenizer: BitVAE, transformer: MaskTransformer, info: dict = None):
    tensors = {f'tokenizer.{k}': v.detach().contiguous() for k, v in tokenizer.state_dict().items()}
    tensors.update({f'transformer.{k}': v.detach().contiguous() for k, v in transformer.state_dict().items()})
    meta = {'config': json.dumps(cfg), 'info': json.dumps(info or {}), 'format': 'fastmap/1'}
    tmp = path + '.tmp'
    save_file(tensors, tmp, metadata=meta)
    os.replace(tmp, path)


def read_metadata(path: str) -> dict:
    from safetensors import safe_open
    with safe_open(path, framework='pt') as f:
        return f.metadata() or {}


def load_model(path: str = None):
    """-> (cfg, tokenizer, transformer, info), both modules in eval mode. Raises ModelFileError."""
    path = path or DEFAULT_MODEL
    if not os.path.isfile(path):
        raise ModelFileError(f'model file {path} does not exist')
    try:
        meta = read_metadata(path)
        tensors = load_file(path)
    except (SafetensorError, OSError, ValueError) as e:
        raise ModelFileError(f'model file {path} is not a readable safetensors file: {e}') from None
    if meta.get('format') != 'fastmap/1' or 'config' not in meta:
        raise ModelFileError(f'model file {path} has no fastmap/1 metadata (config missing)')
    cfg = _merge(DEFAULTS, json.loads(meta['config']))
    tokenizer, transformer = build_tokenizer(cfg), build_transformer(cfg)
    for prefix, module in (('tokenizer.', tokenizer), ('transformer.', transformer)):
        state = {k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)}
        try:
            module.load_state_dict(state, strict=True)
        except RuntimeError as e:
            first = str(e).splitlines()[0]
            raise ModelFileError(f'model file {path} does not match its config ({prefix[:-1]}): {first}') from None
        module.eval()
    return cfg, tokenizer, transformer, json.loads(meta.get('info', '{}'))

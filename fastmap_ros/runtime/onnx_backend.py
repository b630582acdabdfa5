"""ONNX Runtime path of FastMap's token step: one graph from windows to token probabilities.

The graph takes layers (B, 16, 224, 224) float32, observed (B, 224, 224) float32 0/1, goal (B,) int64
and min_observed (a float32 scalar) and returns tokens (B, 196) int64 (masked patches set to the
mask index), masked (B, 196) bool and probs (B, 196, 2^b) float32: the tokenizer's encoder, the
mask transformer and the softmax. The batch axis is dynamic. The goal token is always in the graph;
a goal below 1 hides its slot from attention (the torch model's semantics for -1), so unconditional
use is every goal -1. Decoding stays outside, as the exact patch-table matmul of FastMap.

torch and onnx are imported only by export and quantization; running needs only onnxruntime.
"""
import contextlib
import logging
import os
import warnings

import numpy as np

from fastmap_ros.model.layers import GRID, NUM_LAYERS, PATCH, WINDOW

GRAPH_VERSION = '1'  # bump when ProbsGraph changes: cached exports of another version are redone
INPUTS = ('layers', 'observed', 'goal', 'min_observed')
OUTPUTS = ('tokens', 'masked', 'probs')
OPSET = 18


def _probs_graph(tokenizer, transformer):
    """nn.Module: (layers, observed, goal, min_observed) -> (tokens, masked, probs), traceable
    without data-dependent control flow (the goal slot is always present and masked by goal >= 1)."""
    import torch
    import torch.nn as nn

    from fastmap_ros.model.tokenizer import BitVAE
    if not isinstance(tokenizer, BitVAE):  # the backends fall back to torch on this
        raise ValueError('the ONNX Runtime backends support the BitVAE tokenizer only')

    class ProbsGraph(nn.Module):
        def __init__(self):
            super().__init__()
            self.encoder = tokenizer.encoder
            self.tr = transformer
            self.register_buffer('bit_weights', 2 ** torch.arange(tokenizer.num_bits), persistent=False)

        def forward(self, layers, observed, goal, min_observed):
            tr = self.tr
            # tokens in: FastMap.tokens_in (sign of the encoder features -> bits -> index)
            bits = (self.encoder(layers * observed.unsqueeze(1)) > 0).permute(0, 2, 3, 1).long()
            index = (bits * self.bit_weights).sum(-1).flatten(1)
            share = observed.view(-1, GRID, PATCH, GRID, PATCH).mean((2, 4)).flatten(1)
            masked = share < min_observed
            tokens = torch.where(masked, torch.full_like(index, tr.mask_index), index)
            # MaskTransformer.forward with the goal slot always present
            pos = (tr.row_emb + tr.col_emb).view(1, GRID * GRID, -1)
            x = tr.token_emb(tokens) + pos
            n = x.shape[1]
            g = tr.goal_emb((goal - 1).clamp_min(0)).unsqueeze(1) + tr.goal_pos
            x = torch.cat([x, g], dim=1)
            keep = torch.cat([torch.ones_like(tokens, dtype=torch.bool).view(-1, 1, 1, n),
                              (goal >= 1).view(-1, 1, 1, 1)], dim=-1)
            for blk in tr.blocks:
                x = blk(x, keep)
            logits = tr.head(tr.norm(x[:, :n]))
            return tokens, masked, torch.softmax(logits.float(), -1)

    return ProbsGraph().eval()


def example_inputs(batch: int = 2):
    import torch
    layers = torch.zeros(batch, NUM_LAYERS, WINDOW, WINDOW)
    observed = torch.ones(batch, WINDOW, WINDOW)
    observed[:, :WINDOW // 2] = 0
    goal = torch.tensor([3] + [-1] * (batch - 1), dtype=torch.int64)
    return layers, observed, goal, torch.tensor(0.5)


@contextlib.contextmanager
def quiet():
    """Silence the exporter's and the quantizer's chatter (torchvision notices, pre-processing
    advice on the root logger, deprecation warnings) for the one-time export."""
    names = ('torch.onnx', 'torch.export', 'onnxscript', 'onnx_ir')
    levels = {n: logging.getLogger(n).level for n in names}
    root, drop = logging.getLogger(), (lambda record: False)  # the quantizer logs on the root logger
    for n in names:
        logging.getLogger(n).setLevel(logging.ERROR)
    root.addFilter(drop)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter('ignore')
            yield
    finally:
        root.removeFilter(drop)
        for n, level in levels.items():
            logging.getLogger(n).setLevel(level)


@contextlib.contextmanager
def atomic_path(path: str):
    """Yield a temporary name beside path; renamed onto path on success, removed on failure, so
    that a reader (or a second process exporting at once) never sees a partial file."""
    tmp = f'{path}.tmp{os.getpid()}'
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def _set_metadata(path: str, meta: dict):
    import onnx
    model = onnx.load(path)
    old = {p.key: p for p in model.metadata_props}
    for k, v in meta.items():
        if k in old:
            old[k].value = str(v)
        else:
            model.metadata_props.add(key=k, value=str(v))
    onnx.save(model, path)


def export_onnx(tokenizer, transformer, path: str, meta: dict = None):
    """Export the fp32 graph to path (written to a temporary file, then renamed)."""
    import torch
    graph = _probs_graph(tokenizer, transformer)
    batch = torch.export.Dim('batch', min=1, max=4096)
    shapes = {'layers': {0: batch}, 'observed': {0: batch}, 'goal': {0: batch}, 'min_observed': None}
    with torch.no_grad():
        program = torch.onnx.export(graph, example_inputs(), dynamo=True, dynamic_shapes=shapes,
                                    input_names=list(INPUTS), output_names=list(OUTPUTS),
                                    opset_version=OPSET, optimize=True, verbose=False)
    program.model.metadata_props.update(
        {k: str(v) for k, v in dict(meta or {}, fastmap_graph=GRAPH_VERSION, fastmap_precision='fp32').items()})
    with atomic_path(path) as tmp:
        program.save(tmp, external_data=False)
    return path


def _head_matmul(path: str) -> list:
    """Name of the output head's MatMul (the last one with a constant weight), as a list."""
    import onnx
    graph = onnx.load(path).graph
    weights = {i.name for i in graph.initializer}
    names = [n.name for n in graph.node if n.op_type == 'MatMul' and n.input[1] in weights]
    return names[-1:]


def quantize_int8(src: str, dst: str, meta: dict = None):
    """Dynamic int8 quantization (per-channel int8 weights) of the transformer's Linear layers. The
    encoder's convolutions, the embeddings, the attention products and the output head stay fp32: the
    head is a few percent of the work and quantizing it flips the most near-tied argmaxes."""
    from onnxruntime.quantization import QuantType, quantize_dynamic
    with atomic_path(dst) as tmp:
        quantize_dynamic(src, tmp, op_types_to_quantize=['MatMul'], per_channel=True,
                         weight_type=QuantType.QInt8, nodes_to_exclude=_head_matmul(src),
                         extra_options={'MatMulConstBOnly': True})
        _set_metadata(tmp, dict(meta or {}, fastmap_graph=GRAPH_VERSION, fastmap_precision='int8'))
    return dst


def session_options(threads: int):
    import onnxruntime as ort
    so = ort.SessionOptions()
    so.intra_op_num_threads = int(threads)
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.add_session_config_entry('session.intra_op.allow_spinning', '0')
    so.add_session_config_entry('session.inter_op.allow_spinning', '0')
    so.log_severity_level = 3
    return so


def open_session(path: str, threads: int, expect: dict = None):
    """-> (an ONNX Runtime CPU session on path, its custom metadata); ValueError where a metadata
    entry of expect differs (a graph of another checkpoint or version)."""
    import onnxruntime as ort
    session = ort.InferenceSession(path, session_options(threads), providers=['CPUExecutionProvider'])
    meta = dict(session.get_modelmeta().custom_metadata_map)
    for k, v in (expect or {}).items():
        if meta.get(k) != str(v):
            raise ValueError(f'{path}: metadata {k}={meta.get(k)!r}, expected {v!r}')
    return session, meta


class OrtRunner:
    """The token step on one ONNX Runtime session: __call__ takes arrays or tensors and returns torch
    tensors, as FastMap's torch path does; run() works on numpy alone."""

    def __init__(self, path: str, threads: int, expect: dict = None, per_window: bool = False):
        """per_window: one session call per window (a graph whose result depends on its batch)."""
        self.path = path
        self.per_window = per_window
        self.session, self.meta = open_session(path, threads, expect)

    def run(self, layers: np.ndarray, observed: np.ndarray, goals: np.ndarray, min_observed: float):
        if self.per_window and len(layers) > 1:
            goals = np.asarray(goals, np.int64).reshape(-1)
            parts = [self.run(layers[i:i + 1], observed[i:i + 1], goals[i:i + 1], min_observed)
                     for i in range(len(layers))]
            return tuple(np.concatenate(p) for p in zip(*parts))
        feed = {'layers': np.ascontiguousarray(layers, np.float32),
                'observed': np.ascontiguousarray(observed, np.float32),
                'goal': np.ascontiguousarray(goals, np.int64).reshape(-1),
                'min_observed': np.asarray(min_observed, np.float32)}
        return tuple(self.session.run(list(OUTPUTS), feed))

    def __call__(self, layers, observed, goals, conditional: bool, min_observed: float):
        import torch
        goals = np.asarray(goals, np.int64).reshape(-1)
        if not conditional:
            goals = np.full_like(goals, -1)
        tokens, masked, probs = self.run(np.asarray(layers), np.asarray(observed), goals, min_observed)
        return torch.from_numpy(tokens), torch.from_numpy(masked), torch.from_numpy(probs)

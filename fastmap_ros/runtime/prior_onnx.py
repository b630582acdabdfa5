"""ONNX Runtime path of the goal prior's U-Net (fastmap_ros.model.goal_prior): one fp32 graph from
the prior's input channels (1, C, h, w) to its logits (1, categories, h, w), height and width
dynamic. On a 2-core CPU it runs the 56 x 56 cells of a 224 x 224 map in about half of torch eager's
time (docs/BENCHMARKS.md), which keeps the prior inside the node's budget.

torch and onnx are imported only by the export; running needs only onnxruntime.
"""
import numpy as np

from fastmap_ros.runtime.onnx_backend import atomic_path, open_session, OPSET, quiet

PRIOR_GRAPH_VERSION = '1'  # bump when the exported graph changes: cached exports of another version are redone
MAX_CELLS = 8192  # the largest prior grid side the graph takes (1.6 km at 20 cm cells)


def export_prior(module, path: str, meta: dict = None):
    """Export the U-Net (eval mode, fp32) to path (a temporary file renamed onto it)."""
    import torch
    example = torch.zeros(1, module.input_channels, 56, 56)
    h, w = torch.export.Dim('h', min=1, max=MAX_CELLS), torch.export.Dim('w', min=1, max=MAX_CELLS)
    with quiet(), torch.no_grad():
        program = torch.onnx.export(module.eval(), (example,), dynamo=True, dynamic_shapes={'x': {2: h, 3: w}},
                                    input_names=['x'], output_names=['logits'], opset_version=OPSET,
                                    optimize=True, verbose=False)
    program.model.metadata_props.update(
        {k: str(v) for k, v in dict(meta or {}, fastmap_prior_graph=PRIOR_GRAPH_VERSION).items()})
    with atomic_path(path) as tmp:
        program.save(tmp, external_data=False)
    return path


class PriorRunner:
    """The U-Net on one ONNX Runtime session: __call__(x float32 (1, C, h, w)) -> logits (1, K, h, w)."""

    def __init__(self, path: str, threads: int, expect: dict = None):
        self.path = path
        self.session, _ = open_session(path, threads, expect)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self.session.run(['logits'], {'x': np.ascontiguousarray(x, np.float32)})[0]

"""SSCNav-style U-Net: the comparison row "SSCNav (CNN)" of the paper, a CNN that completes the
masked map directly, without tokens. Input: the 16 observed layers (times the observed mask) and
the observed mask, 17 channels at full resolution; output: 16 per-layer logits at full resolution.
SSCNav takes no goal, so there is no goal input: its goal likelihood is its own probability of the
goal layer. Trained with `train --stage sscnav` (params/sscnav_unet.yaml); the model file is one
safetensors file with the config as metadata (format sscnav_unet/1), nothing loaded with pickle."""
import json
import os

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from safetensors import safe_open

from fastmap_ros.model.checkpoint import WEIGHTS_DIR, write_model_file
from fastmap_ros.model.layers import NUM_LAYERS
from fastmap_ros.model.tokenizer import ResBlock

FORMAT = 'sscnav_unet/1'
# a comparison model, like the ablation files: in the repository, not installed with the wheel
SSCNAV_MODEL = os.path.join(WEIGHTS_DIR, 'ablation', 'sscnav_unet.safetensors')


class SSCNavUNet(nn.Module):
    """(observed layers, observed) -> (B, C, H, W) logits. An encoder at 1/2, 1/4, 1/8 of the grid
    (widths[0..2], ResBlocks), a decoder back up with skip connections, and a last 3 x 3 layer at
    full resolution over the upsampled features and the input itself, so cell-level detail (a wall's
    edge at the mask border) need not pass the coarse features. H and W multiples of 8."""

    def __init__(self, widths=(32, 64, 128), blocks: int = 1, mid_blocks: int = 2, layers: int = NUM_LAYERS):
        super().__init__()
        w1, w2, w3 = widths
        inp = layers + 1
        self.layers = layers

        def stage(cin, cout, n):  # a stride-2 convolution, then n ResBlocks
            return nn.Sequential(nn.Conv2d(cin, cout, 3, stride=2, padding=1), *[ResBlock(cout) for _ in range(n)])
        self.enc1, self.enc2, self.enc3 = stage(inp, w1, blocks), stage(w1, w2, blocks), stage(w2, w3, mid_blocks)
        self.up3, self.up2 = nn.ConvTranspose2d(w3, w2, 2, stride=2), nn.ConvTranspose2d(w2, w1, 2, stride=2)
        self.dec2 = nn.Sequential(*[ResBlock(w2) for _ in range(blocks)])
        self.dec1 = nn.Sequential(*[ResBlock(w1) for _ in range(blocks)])
        self.up1 = nn.ConvTranspose2d(w1, w1 // 2, 2, stride=2)
        self.out = nn.Sequential(nn.Conv2d(w1 // 2 + inp, w1 // 2, 3, padding=1), nn.GELU(),
                                 nn.Conv2d(w1 // 2, layers, 1))
        with torch.no_grad():  # objects are rare: start every layer near-empty, not at p = 0.5
            self.out[-1].bias.fill_(-3.0)

    def forward(self, layers: torch.Tensor, observed: torch.Tensor) -> torch.Tensor:
        """layers (B, C, H, W) in [0, 1] (zeroed where unobserved here); observed (B, H, W) bool."""
        obs = observed.unsqueeze(1).to(layers.dtype)
        x = torch.cat([layers * obs, obs], 1)
        e1 = self.enc1(x)
        e2 = self.enc2(e1)
        d2 = self.dec2(e2 + self.up3(self.enc3(e2)))
        d1 = self.dec1(e1 + self.up2(d2))
        return self.out(torch.cat([F.gelu(self.up1(F.gelu(d1))), x], 1))

    @torch.no_grad()
    def complete(self, layers: np.ndarray, observed: np.ndarray, goal: int):
        """One window, as eval's predictors: layers (C, H, W), observed (H, W) bool, goal layer ->
        (probabilities (C, H, W) float32 with the observed cells pasted back, goal likelihood (H, W):
        the probability of the goal layer)."""
        lay = torch.as_tensor(np.asarray(layers, np.float32))[None]
        obs = torch.as_tensor(np.asarray(observed, bool))[None]
        probs = torch.where(obs.unsqueeze(1), lay, torch.sigmoid(self(lay, obs)))[0].numpy()
        return probs, probs[goal].copy()

    @property
    def num_params(self) -> int:
        return sum(p.numel() for p in self.parameters())


def save_unet(path: str, module: SSCNavUNet, cfg: dict, info: dict = None):
    """cfg: the keyword arguments of SSCNavUNet (the config's `sscnav_unet`)."""
    write_model_file(path, {k: v.detach().float().contiguous() for k, v in module.state_dict().items()},
                     FORMAT, cfg, info)


def load_unet(path: str = SSCNAV_MODEL):
    """-> (SSCNavUNet in eval mode, info dict)."""
    with safe_open(path, framework='pt') as f:
        meta = f.metadata() or {}
        if meta.get('format') != FORMAT:
            raise ValueError(f'{path} is not an {FORMAT} file')
        state = {k: f.get_tensor(k) for k in f.keys()}
    module = SSCNavUNet(**json.loads(meta['config']))
    module.load_state_dict(state, strict=True)
    return module.eval(), json.loads(meta.get('info', '{}'))
